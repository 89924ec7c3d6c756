"""The layers of the code, read from every module's imports (``ast``, imports inside
functions and ``TYPE_CHECKING`` blocks included), so that a rule that breaks fails here.

    bottom   trials.contract, errors, plans, controllers, source, wording, output
             (what a trial is: the log contract, plans, errors); they import nothing
             of ours but each other
    middle   recorder (sources, writing)  |  pipeline (reading, analysis, viewer);
             each stands on the bottom only: pipeline never imports recorder, and
             recorder never imports pipeline
    above    trials.campaign, trials.demo: work that needs both (analyse and simulate)
    top      trials.cli: the ``trial`` command; nothing imports it but the entry point
             (trials.__main__, the ``trial`` script) and the tests

One package imports ``rerun`` (the viewer: modules named ``pipeline.viewer*`` or
``pipeline._viewer*``), mcap is imported by the writer and the loader only, and only a
program's entry point catches ``TrialError`` (the CLI's one boundary, and the ``main``
of a helper process run with ``python -m``).
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("trials", "recorder", "pipeline")

#: The bottom layer: what a trial is. A new module of ``trials/`` is placed in one of
#: BOTTOM, ABOVE or the CLI (test_every_trials_module_has_a_layer).
BOTTOM = frozenset(
    {
        "trials",
        "trials._version",
        "trials.contract",
        "trials.controllers",
        "trials.errors",
        "trials.output",
        "trials.plans",
        "trials.source",
        "trials.wording",
    }
)
#: Above recorder and pipeline, beside the CLI: work that needs both.
ABOVE = ("trials.campaign", "trials.demo")
CLI = "trials.cli"
ENTRY_POINT = "trials.__main__"


def _within(name: str, *prefixes: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


@cache
def modules() -> dict[str, Path]:
    """Every module of ours by dotted name (a package by its own name)."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


@cache
def _tree(name: str) -> ast.Module:
    return ast.parse(modules()[name].read_text(encoding="utf-8"))


def _is_package(name: str) -> bool:
    return modules()[name].name == "__init__.py"


def imports_of(name: str, tree: ast.Module | None = None) -> set[str]:
    """The dotted names a module imports, anywhere in it; ``from a import b`` gives ``a``,
    and ``a.b`` too when that is a module of ours; relative imports are resolved."""
    found: set[str] = set()
    for node in ast.walk(tree or _tree(name)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name.split(".") if _is_package(name) else name.split(".")[:-1]
                anchor = package[: len(package) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules())
    return found


def ours(names: set[str]) -> set[str]:
    return {n for n in names if _within(n, *PACKAGES)}


def _layer_breaks(name: str, allowed: tuple[str, ...], tree: ast.Module | None = None) -> set[str]:
    return {m for m in ours(imports_of(name, tree)) if not _within(m, *allowed) and m not in BOTTOM}


def bottom_breaks(name: str, tree: ast.Module | None = None) -> set[str]:
    return {m for m in ours(imports_of(name, tree)) if m not in BOTTOM}


def middle_breaks(name: str, tree: ast.Module | None = None) -> set[str]:
    own = "recorder" if _within(name, "recorder") else "pipeline"
    return _layer_breaks(name, (own,), tree)


def cli_importers(tree_of: dict[str, ast.Module] | None = None) -> set[str]:
    trees = tree_of or {}
    return {
        name
        for name in modules()
        if not _within(name, CLI)
        and name != ENTRY_POINT
        and any(_within(m, CLI) for m in imports_of(name, trees.get(name)))
    }


def _importers(top: str, trees: dict[str, ast.Module] | None = None) -> set[str]:
    trees = trees or {}
    return {n for n in modules() if any(_within(m, top) for m in imports_of(n, trees.get(n)))}


def _is_viewer(name: str) -> bool:
    return name.startswith(("pipeline.viewer", "pipeline._viewer"))


def _is_mcap_module(name: str) -> bool:
    """The writer and the loader (with its own MCAP helpers, ``pipeline._mcap*``)."""
    return name in {"recorder.writer", "pipeline.loader"} or name.startswith(
        ("pipeline._mcap", "recorder._mcap", "recorder.writer.", "pipeline.loader.")
    )


def test_every_trials_module_has_a_layer() -> None:
    unplaced = [
        n
        for n in modules()
        if _within(n, "trials")
        and n not in BOTTOM
        and not _within(n, CLI, *ABOVE)
        and n != ENTRY_POINT
    ]
    assert not unplaced, f"place {unplaced} in BOTTOM or ABOVE of tests/test_layers.py"


@pytest.mark.parametrize("name", sorted(BOTTOM))
def test_the_bottom_imports_nothing_of_ours_but_itself(name: str) -> None:
    bad = bottom_breaks(name)
    assert not bad, f"{name} (the bottom layer) imports {sorted(bad)}"


def test_recorder_and_pipeline_stand_on_the_bottom_only() -> None:
    """pipeline never imports recorder (nor campaign, the demo or the CLI), and the
    recorder never imports pipeline: a live viewer is handed to it as a sink."""
    bad = {
        n: sorted(b)
        for n in modules()
        if _within(n, "recorder", "pipeline") and (b := middle_breaks(n))
    }
    assert not bad


def test_nothing_imports_the_cli() -> None:
    assert not cli_importers(), "only trials.__main__ (and the tests) may import trials.cli"


def test_the_cli_reaches_into_no_private_module_of_pipeline_or_recorder() -> None:
    """What the CLI needs of the library is public (pipeline.replay, pipeline.log, ...)."""
    bad = {
        n: sorted(p)
        for n in modules()
        if _within(n, CLI)
        and (p := {m for m in imports_of(n) if _within(m, "pipeline", "recorder") and "._" in m})
    }
    assert not bad


def test_one_package_imports_rerun() -> None:
    users = _importers("rerun")
    assert users, "the viewer imports rerun: the rule reads the imports wrongly"
    assert {n for n in users if not _is_viewer(n)} == set(), sorted(users)


def test_mcap_is_imported_by_the_writer_and_the_loader_only() -> None:
    users = _importers("mcap") | _importers("mcap_ros2")
    assert "recorder.writer" in users
    assert {n for n in users if not _is_mcap_module(n)} == set(), sorted(users)


def test_only_the_sweep_task_imports_the_simulator() -> None:
    """Above the middle, campaigns simulate through ``recorder.sim``'s public API (and
    write with ``recorder.writer``), in one module; the in-memory log (``_memlog``) takes
    the contract's blocks, not the simulator."""
    users = {}
    for name in modules():
        if _within(name, "trials.campaign"):
            found = {m for m in ours(imports_of(name)) if _within(m, "recorder")}
            if found:
                users[name] = found
    assert list(users) == ["trials.campaign._sweepwork"]
    assert users["trials.campaign._sweepwork"] <= {"recorder.sim", "recorder.writer"}


def _catches_trial_error(handler: ast.ExceptHandler) -> bool:
    types = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return any(
        (isinstance(t, ast.Name) and t.id == "TrialError")
        or (isinstance(t, ast.Attribute) and t.attr == "TrialError")
        for t in types
    )


def _is_program(tree: ast.Module) -> bool:
    """A module run as a program (``if __name__ == "__main__":``): its main may catch."""
    return any(
        isinstance(node, ast.If)
        and isinstance(node.test, ast.Compare)
        and isinstance(node.test.left, ast.Name)
        and node.test.left.id == "__name__"
        for node in tree.body
    )


def trial_error_catchers(trees: dict[str, ast.Module] | None = None) -> set[str]:
    trees = trees or {}
    found = set()
    for name in modules():
        tree = trees.get(name) or _tree(name)
        if name == "trials.cli._common" or _is_program(tree):
            continue  # the CLI's one boundary; a helper process's main
        for node in ast.walk(tree):
            if isinstance(node, ast.ExceptHandler) and node.type and _catches_trial_error(node):
                found.add(name)
    return found


def test_only_the_boundary_catches_trial_error() -> None:
    assert not trial_error_catchers()


def _exits_by_hand(tree: ast.Module) -> list[int]:
    """Lines where an ``except`` turns an error into an exit code itself (``Exit(3)``,
    ``Exit(EXIT_FAULT)``, ``sys.exit(2)``); an interrupt's 130 is no error's code."""
    lines = []
    for handler in ast.walk(tree):
        if not isinstance(handler, ast.ExceptHandler):
            continue
        for node in ast.walk(handler):
            if not (isinstance(node, ast.Call) and node.args):
                continue
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            arg = node.args[0]
            code = getattr(arg, "id", None) or getattr(arg, "value", None)
            if called in {"Exit", "SystemExit", "exit"} and code not in {"EXIT_INTERRUPTED", 130}:
                lines.append(node.lineno)
    return lines


def test_no_command_maps_an_error_to_an_exit_code_by_hand() -> None:
    """Each error carries its code (trials/errors.py); the boundary alone applies it.
    ``trials.cli`` itself (main) maps click's usage errors, which are not ours."""
    bad = {
        n: lines
        for n in modules()
        if _within(n, "trials", "recorder", "pipeline")
        and n not in {"trials.cli", "trials.cli._common"}
        and not _is_program(_tree(n))
        and (lines := _exits_by_hand(_tree(n)))
    }
    assert not bad


def test_every_trial_error_carries_its_exit_code() -> None:
    """Bad input exits 2, a fault while recording or writing 3 (README, docs/)."""
    from recorder.can import BusFault, BusOpenError, DbcError
    from trials import errors
    from trials.campaign import EngineFault, StoreError, StoreWriteError

    faults = {
        errors.OutputWriteError,
        errors.SimulationError,
        errors.RecordingFault,
        errors.BusError,
        BusFault,
        EngineFault,
        StoreWriteError,
    }
    bad_input = {
        errors.PlanError,
        errors.AnalysisParamsError,
        errors.LogFormatError,
        errors.OutputExistsError,
        errors.IdentificationError,
        BusOpenError,
        DbcError,
        StoreError,
    }
    assert {c.exit_code for c in faults} == {3}
    assert {c.exit_code for c in bad_input} == {2}
    assert errors.TrialError.exit_code == 2


# The rules above fail when broken: each is run once on a module given a forbidden import.


def _with(name: str, source: str) -> dict[str, ast.Module]:
    tree = _tree(name)
    return {name: ast.Module(body=[*tree.body, *ast.parse(source).body], type_ignores=[])}


def _inside_a_function(source: str) -> str:
    return "def _late() -> None:\n" + "".join(f"    {line}\n" for line in source.splitlines())


@pytest.mark.parametrize("wrap", [str, _inside_a_function], ids=["top", "in-function"])
def test_the_rules_fail_when_broken(wrap: object) -> None:
    def w(source: str) -> str:
        return wrap(source)  # type: ignore[operator,no-any-return]

    assert bottom_breaks(
        "trials.contract", _with("trials.contract", w("import pipeline.log"))["trials.contract"]
    )
    assert bottom_breaks(
        "trials.errors", _with("trials.errors", w("from trials import demo"))["trials.errors"]
    )
    tree = _with("pipeline.loader", w("from recorder.writer import LogWriter"))["pipeline.loader"]
    assert middle_breaks("pipeline.loader", tree) == {"recorder.writer"}
    tree = _with("recorder.record", w("import pipeline.viewer"))["recorder.record"]
    assert middle_breaks("recorder.record", tree) == {"pipeline.viewer"}
    assert cli_importers(_with("trials.demo", w("from trials.cli import app"))) == {"trials.demo"}
    assert cli_importers(_with("pipeline.replay", w("from ..trials import cli"))) == {
        "pipeline.replay"
    }
    assert _importers("rerun", _with("pipeline.report", w("import rerun as rr"))) >= {
        "pipeline.report"
    }
    assert _importers("mcap", _with("pipeline.export", w("from mcap.reader import x"))) >= {
        "pipeline.export"
    }
    catch = w("try:\n    pass\nexcept TrialError:\n    raise typer.Exit(3)")
    assert trial_error_catchers(_with("trials.cli.analyse", catch)) == {"trials.cli.analyse"}
    assert _exits_by_hand(_with("trials.cli.can", catch)["trials.cli.can"])


def test_relative_imports_are_resolved() -> None:
    tree = ast.parse("from .log import Series\nfrom . import loader\nfrom ..trials import errors")
    assert imports_of("pipeline.replay", tree) >= {
        "pipeline.log",
        "pipeline.loader",
        "trials.errors",
    }


def test_the_modules_are_found() -> None:
    assert {"trials.cli", "trials.contract", "pipeline.replay", "recorder.writer"} <= set(modules())
