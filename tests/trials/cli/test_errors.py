"""The CLI's one error boundary: a ``TrialError`` is its notes, one ``error:`` line and the
error's own exit code; a source's own ``OSError`` while recording is a fault (exit 3)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from pipeline.loader import load
from trials.cli import app
from trials.cli._common import handles_errors
from trials.contract import METADATA_KEYS, SCHEMA_VERSION, STATE_DTYPE
from trials.errors import OutputWriteError, RecordingFault, TrialError
from trials.source import Block

runner = CliRunner()


class _UnpluggedSource:
    """A real source whose device goes away (a bare ``OSError``) after two blocks."""

    def __init__(self) -> None:
        self.metadata = {k: "x" for k in METADATA_KEYS} | {
            "sample_rate_hz": "1000",
            "schema_version": str(SCHEMA_VERSION),
        }
        self.expected_ticks: int | None = 500

    def blocks(self) -> Iterator[Block]:
        for b in range(5):
            if b == 2:
                raise OSError(5, "Input/output error")
            state = np.zeros(100, STATE_DTYPE)
            state["tick"] = np.arange(b * 100, b * 100 + 100)
            state["time_ns"] = state["tick"] * 1_000_000
            state["pressure_bar"] = 2.0
            yield Block(state=state)


def test_a_sources_own_oserror_is_a_fault_with_what_was_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trials.cli.record import _record_to

    path = tmp_path / "unplugged.mcap"
    record = handles_errors(_record_to)
    with pytest.raises(typer.Exit) as info:
        record(_UnpluggedSource(), path, force=False, plan=None, show_progress=False)
    assert info.value.exit_code == 3
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1] == "error: OSError: [Errno 5] Input/output error"
    assert any("finished with the 200 ticks" in line for line in lines[:-1])
    assert len(load(path).state) == 200  # the file is finished and holds them


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (TrialError("bad input"), 2),
        (OutputWriteError("writing x failed (No space left on device)"), 3),
        (RecordingFault("OSError: gone"), 3),
    ],
)
def test_the_boundary_gives_each_error_its_own_code(
    error: TrialError, code: int, capsys: pytest.CaptureFixture[str]
) -> None:
    def command() -> None:
        error.add_note("a note first")
        raise error

    with pytest.raises(typer.Exit) as info:
        handles_errors(command)()
    assert info.value.exit_code == code
    assert capsys.readouterr().err.splitlines() == ["a note first", f"error: {error}"]


def test_every_command_is_behind_the_boundary() -> None:
    """Registered in one place (trials/cli/__init__.py): each callback is the boundary's
    wrapper around the command function."""
    names = [info.name for info in app.registered_commands]
    assert names and len(names) == len(set(names))
    assert {"record", "analyse", "replay", "batch", "sweep"} <= set(names)
    for info in app.registered_commands:
        assert info.callback is not None
        assert info.callback.__code__ is handles_errors(lambda: None).__code__, info.name


def test_a_bus_option_missing_is_bad_input_not_a_fault(tmp_path: Path) -> None:
    result = runner.invoke(app, ["record", "--source", "can", "-o", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2
    assert result.stderr.splitlines() == [
        "error: --source can needs --interface (and --channel), e.g. socketcan can0"
    ]


@pytest.mark.parametrize(
    "argv",
    [["info", "{missing}"], ["analyse", "{missing}"], ["compare", "{present}", "{missing}"]],
)
def test_a_missing_log_is_refused_before_the_analysis_is_imported(
    argv: list[str], tmp_path: Path
) -> None:
    """The check comes first: a typo costs a line, not the ~0.5 s of CPU of importing the
    analysis. Run in a fresh interpreter, which is the only place an import can be seen
    not to happen (the analysis no longer imports scipy: the probe looks for itself)."""
    import subprocess
    import sys

    present = tmp_path / "present.mcap"
    present.write_bytes(b"")
    missing = tmp_path / "missing.mcap"
    args = [a.format(missing=missing, present=present) for a in argv]
    probe = (
        "import sys\n"
        "from trials.cli import main\n"
        f"sys.argv = ['trial', *{args!r}]\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as stop:\n"
        "    print('exit', stop.code, 'pipeline.analyse' in sys.modules)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120
    )
    assert done.stdout.split() == ["exit", "2", "False"], done.stderr
    assert done.stderr.strip() == f"error: {missing}: no such file"
