"""The ``trial`` console script names a module that imports nothing of the CLI: a worker
that ``multiprocessing`` spawns runs the parent's main script again, and the script's
first line imports the module its entry point names (what pip writes for it)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

#: What importing the CLI loads; a worker needs none of it.
CLI_MODULES = ("trials.cli", "typer", "rich")


def _console_script() -> EntryPoint:
    (found,) = entry_points(group="console_scripts", name="trial")
    return found


def test_the_console_script_names_trials_main() -> None:
    assert _console_script().value == "trials.__main__:main"


def test_importing_the_entry_point_loads_no_cli() -> None:
    code = (
        f"import sys, {_console_script().module}; "
        f"print([m for m in {CLI_MODULES!r} if m in sys.modules])"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_a_batch_worker_spawned_under_the_console_script_loads_no_cli(tmp_path: Path) -> None:
    """A real pool of the local engine, started from a main script whose top is what pip
    writes for the ``trial`` console script."""
    script = _console_script()
    (tmp_path / "worker_probe.py").write_text(
        textwrap.dedent(
            f"""
            import sys

            def loaded(key, provenance):
                return [m for m in {CLI_MODULES!r} if m in sys.modules]

            def nothing():
                pass

            def killed(key, message, provenance):
                return message
            """
        )
    )
    main = tmp_path / "trial"
    main.write_text(
        textwrap.dedent(
            f"""
            import sys
            from {script.module} import {script.attr}
            if __name__ == "__main__":
                import worker_probe
                from trials.campaign._local import LocalEngine, Task

                task = Task(worker_probe.loaded, worker_probe.nothing, worker_probe.killed, "key")
                engine = LocalEngine(2, task=task)
                print(sorted({{m for found in engine.run([1, 2], {{}}) for m in found}}))
            """
        )
    )
    done = subprocess.run([sys.executable, str(main)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", "a spawned worker imported the CLI"
