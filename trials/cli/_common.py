"""What every ``trial`` subcommand shares: the error boundary and exit codes."""

from __future__ import annotations

import functools
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Final, ParamSpec, TypeVar

import typer

from trials.errors import EXIT_BAD_INPUT, EXIT_FAULT, OutputExistsError, TrialError
from trials.output import temporary_name

if TYPE_CHECKING:
    from pipeline.analyse import AnalysisParams

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_CHECKS_FAILED",
    "EXIT_FAULT",
    "EXIT_OK",
    "STDOUT",
    "VIEWER_PORT",
    "AnalysisSetOption",
    "BitrateOption",
    "DbcOption",
    "DurationOption",
    "ForceOption",
    "ParamsFileOption",
    "SetOption",
    "ViewerPortOption",
    "analysis_params",
    "check_bitrate",
    "check_log_output",
    "check_outputs",
    "check_speed",
    "handles_errors",
    "require_logs",
]

EXIT_OK = 0
#: Analysed, but a check failed and ``--strict`` was given (or a regression was found).
EXIT_CHECKS_FAILED = 1
# EXIT_BAD_INPUT (2) and EXIT_FAULT (3) are the errors' own (trials.errors).

#: Options that several commands share, declared once.
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a plan key, e.g. --set controller.E=30 (repeat)."),
]
#: The analysis parameters, for every command that analyses (pipeline/analysis_params.py).
AnalysisSetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="STAGE.KEY=VALUE",
        help="Override an analysis parameter, e.g. --set settling.settling_frac=0.05 "
        "(repeat; an unknown key lists the valid ones).",
    ),
]
ParamsFileOption = Annotated[
    Path | None,
    typer.Option(
        "--params",
        metavar="FILE.toml",
        # No square brackets: the help is rich markup, and "[settling]" would vanish.
        help="Analysis parameters: a TOML table per stage, e.g. settling_frac = 0.05 in the "
        "table settling; --set applies on top.",
    ),
]
DurationOption = Annotated[
    float | None, typer.Option("--duration", help="Trial length in s (overrides the plan).")
]
BitrateOption = Annotated[int, typer.Option("--bitrate", help="CAN bit rate in bit/s.")]
DbcOption = Annotated[
    Path | None, typer.Option("--dbc", help="DBC file (default: the rig's, bundled).")
]
ForceOption = Annotated[bool, typer.Option("--force", help="Overwrite existing output files.")]
#: Rerun's own default port (as pipeline.viewer._spawn's): a plain ``rerun`` is found there.
VIEWER_PORT: Final = 9876
ViewerPortOption = Annotated[
    int,
    typer.Option(
        "--viewer-port",
        min=1,
        max=65535,
        help="Port of the Rerun viewer to show in: one answering there is used, else one is "
        "started there.",
    ),
]


#: The speeds accepted for playing a trial in scaled real time: slower than 1/1000 or
#: faster than 10,000× is a typo (and due times at 1e-300× overflow the clock).
SPEED_RANGE: Final = (1e-3, 1e4)


def check_speed(speed: float) -> None:
    low, high = SPEED_RANGE
    if not (math.isfinite(speed) and low <= speed <= high):
        raise TrialError(f"--speed {speed:g}: must be between {low:g} and {high:g}.")


def require_logs(paths: Sequence[Path]) -> None:
    """Refuse a log that is not there before a command imports the analysis (scipy: about
    2 s of CPU), with the loader's own wording."""
    for path in paths:
        if not path.exists():
            raise TrialError(f"{path}: no such file")


def analysis_params(set_: Sequence[str] | None, params_file: Path | None) -> AnalysisParams:
    """The analysis parameters of ``--params`` and ``--set`` (defaults without either)."""
    from pipeline.analysis_params import load_params

    return load_params(params_file=params_file, overrides=list(set_ or ()))


def check_bitrate(bitrate: int) -> None:
    if not bitrate > 0:
        raise TrialError(f"--bitrate {bitrate}: must be a positive number of bit/s")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


#: The value of a JSON option (a ``str``) that means stdout.
STDOUT = "-"


def check_outputs(
    outputs: Sequence[Path | str | None], *, inputs: Sequence[Path], force: bool
) -> None:
    """Before any work is done: an output that is one of the inputs is refused even with
    ``force`` (it would destroy the log it is made from), two outputs on one path (one
    would silently replace the other), an existing one without ``force``, and one whose
    folder is missing or not writable. ``None`` passes, and so does ``-`` given as a
    ``str`` (a JSON option: stdout); a ``Path`` named ``-`` (``--rrd -``, ``-o -``) is
    refused, as a file called ``-`` is never what was meant."""
    seen: list[Path] = []
    for out in outputs:
        if out is None or (isinstance(out, str) and out == STDOUT):
            continue
        path = Path(out)
        if str(path) == STDOUT:
            raise TrialError("-: this output is a file and cannot go to stdout; give a file name")
        for log in inputs:
            if _same_file(path, log):
                raise TrialError(f"{path}: is the log being read; give another output path.")
        for other in seen:
            if _same_file(path, other):
                raise TrialError(f"{path}: given for two outputs; give each its own path")
        seen.append(path)
        if path.is_dir():
            raise TrialError(f"{path}: is a directory; give a file name, e.g. {path / 'out'}")
        if (path.exists() or path.is_symlink()) and not force:  # a dangling link too
            raise OutputExistsError(f"{path}: exists; pass --force to overwrite it")
        folder = path.parent
        if not folder.is_dir():
            why = "is not a folder" if folder.exists() else "does not exist"
            raise TrialError(f"{path}: cannot create it (the folder {folder} {why})")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise TrialError(f"{path}: cannot create it ({folder} is not writable)")
        _probe(path)


def check_log_output(path: Path) -> None:
    """A log being written (``record -o``, ``repair -o``) is an MCAP file named ``*.mcap``:
    it cannot go to stdout (a reader needs to seek, and a recording is read while it
    grows), and MCAP under another name (``out.txt``) is a typo more often than a wish."""
    if str(path) == STDOUT:
        raise TrialError("-o -: a log cannot go to stdout; give a file name ending in .mcap")
    if path.suffix.lower() != ".mcap" and not path.is_dir():  # a folder: check_outputs says so
        raise TrialError(f"{path}: a trial log is MCAP; give a file name ending in .mcap")


def _probe(path: Path) -> None:
    """Create and remove a file beside ``path``: what a folder accepts is only known by
    trying (a read-only mount, ``/proc``, a full disk's metadata). A name of its own, so
    that another process writing ``path`` itself is never disturbed."""
    try:
        temporary_name(path).unlink()
    except OSError as exc:
        raise TrialError(f"{path}: cannot write it ({exc.strerror or exc}).") from None


P = ParamSpec("P")
R = TypeVar("R")


def handles_errors(func: Callable[P, R]) -> Callable[P, R]:
    """The one error boundary of the CLI (``trials.cli`` puts every command behind it): a
    :class:`TrialError` is its notes (what a recording kept), one ``error:`` line on
    stderr, and the error's ``exit_code`` (2 bad input, 3 a fault while recording or
    writing)."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except TrialError as exc:
            for note in getattr(exc, "__notes__", ()):
                print(note, file=sys.stderr)
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(exc.exit_code) from None

    return wrapper
