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

from trials.errors import OutputExistsError, TrialError

if TYPE_CHECKING:
    from pipeline.analyse import AnalysisParams

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_CHECKS_FAILED",
    "EXIT_FAULT",
    "EXIT_OK",
    "VIEWER_PORT",
    "AnalysisSetOption",
    "BitrateOption",
    "DurationOption",
    "ForceOption",
    "ParamsFileOption",
    "SetOption",
    "ViewerPortOption",
    "analysis_params",
    "check_bitrate",
    "check_outputs",
    "check_speed",
    "handles_errors",
]

EXIT_OK = 0
#: Analysed, but a check failed and ``--strict`` was given (or a regression was found).
EXIT_CHECKS_FAILED = 1
#: Bad input: an unknown plan, a malformed file, an existing output without --force.
EXIT_BAD_INPUT = 2
#: The recording ended on a fault (bus off, adapter gone, silence); the log is finished.
EXIT_FAULT = 3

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
ForceOption = Annotated[bool, typer.Option("--force", help="Overwrite existing output files.")]
#: Rerun's own default port (as pipeline._viewer_spawn's): a plain ``rerun`` is found there.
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


def check_outputs(
    outputs: Sequence[Path | str | None], *, inputs: Sequence[Path], force: bool
) -> None:
    """Before any work is done: an output that is one of the inputs is refused even with
    ``force`` (it would destroy the log it is made from), an existing one without it,
    and one whose folder is missing or not writable. ``None`` and ``-`` (stdout) pass."""
    for out in outputs:
        if out is None or str(out) == "-":
            continue
        path = Path(out)
        for log in inputs:
            if _same_file(path, log):
                raise TrialError(f"{path}: is the log being read; give another output path.")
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
        if not path.exists() and not path.is_symlink():
            _probe(path)


def _probe(path: Path) -> None:
    """Create and remove ``path``: what a folder accepts is only known by trying (a
    read-only mount, ``/proc``, a full disk's metadata)."""
    try:
        with path.open("xb"):
            pass
    except OSError as exc:
        raise TrialError(f"{path}: cannot write it ({exc.strerror or exc}).") from None
    path.unlink(missing_ok=True)


P = ParamSpec("P")
R = TypeVar("R")


def handles_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn a :class:`TrialError` into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except TrialError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_BAD_INPUT) from None

    return wrapper
