"""``trial view`` and ``trial replay``: logs and their analyses in the Rerun viewer.

Both commands import the pipeline (and so ``rerun``) only when they run, so that
``trial --help`` stays fast. ``replay`` dispatches on its target (``--to viewer``, the
default); another area adds a target by putting a function in :data:`REPLAY_TARGETS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from trials._cli_common import check_bitrate, check_outputs, check_speed, handles_errors
from trials.errors import TrialError
from trials.output import replacing

if TYPE_CHECKING:
    from pipeline.log import TrialLog

__all__ = ["REPLAY_TARGETS", "ReplayRequest", "register"]


@dataclass(frozen=True)
class ReplayRequest:
    """What ``trial replay`` was asked for; times in log nanoseconds, [start, end)."""

    start_ns: int
    end_ns: int
    speed: float
    rrd: Path | None = None
    connect: str | None = None
    #: ``--force``: the .rrd may replace an existing file.
    force: bool = False
    #: For bus targets (``--to can``): the python-can interface, channel and bit rate.
    interface: str | None = None
    channel: str | None = None
    bitrate: int = 500_000


def _replay_to_viewer(log: TrialLog, request: ReplayRequest) -> None:
    if request.rrd is None:
        _play_to_viewer(log, request, rrd=None)
        return
    with replacing(request.rrd, force=request.force) as tmp:  # a whole replay or no file
        _play_to_viewer(log, request, rrd=tmp)


def _play_to_viewer(log: TrialLog, request: ReplayRequest, *, rrd: Path | None) -> None:
    from pipeline._viewer_replay import log_blocks, play
    from pipeline.viewer import LiveSink

    sink = LiveSink(
        metadata=log.metadata,
        spawn=rrd is None and request.connect is None,
        connect=request.connect,
        rrd=rrd,
        origin_ns=log.start_ns,
        name=f"replay of {Path(log.path).name}",
    )
    stats = play(
        log_blocks(log, start_ns=request.start_ns, end_ns=request.end_ns),
        sink,
        speed=request.speed,
        start_ns=request.start_ns,
    )
    typer.echo(
        f"replayed {stats.log_s:.3f} s of log in {stats.wall_s:.3f} s "
        f"(×{request.speed:g}, at most {stats.max_late_s * 1e3:.0f} ms late)"
    )


#: Replay targets by name: ``trial replay LOG --to NAME``.
REPLAY_TARGETS: dict[str, Callable[[TrialLog, ReplayRequest], None]] = {
    "viewer": _replay_to_viewer,
}


def _split_to(values: list[str]) -> tuple[float | None, str]:
    """``--to`` takes an end time in seconds or a target name: at most one of each."""
    end_s: float | None = None
    target: str | None = None
    for value in values:
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is None:
            if value not in REPLAY_TARGETS:
                names = ", ".join(sorted(REPLAY_TARGETS))
                msg = f"--to {value}: neither a time in seconds nor a replay target ({names})."
                raise TrialError(msg)
            if target is not None:
                raise TrialError(f"--to {target} and --to {value}: one replay target at a time.")
            target = value
            continue
        if not math.isfinite(number):
            raise TrialError(f"--to {value}: not a finite time in seconds.")
        if end_s is not None:
            raise TrialError(f"--to {end_s:g} and --to {value}: give one end time.")
        end_s = number
    return end_s, target or "viewer"


def _check_request(
    target: str, *, speed: float, from_s: float | None, rrd: Path | None, connect: str | None,
    interface: str | None, channel: str | None, bitrate: int,
) -> None:  # fmt: skip
    check_speed(speed)
    if from_s is not None and not math.isfinite(from_s):
        raise TrialError(f"--from {from_s}: not a finite time in seconds.")
    if target == "viewer" and (interface is not None or channel is not None):
        raise TrialError("--interface/--channel are for --to can (a bus), not the viewer.")
    if target != "viewer" and (rrd is not None or connect is not None):
        raise TrialError(f"--rrd/--connect are for the viewer, not --to {target}.")
    check_bitrate(bitrate)


def _load(path: Path) -> TrialLog:
    from pipeline.loader import load

    return load(path)


@handles_errors
def view(
    logs: Annotated[
        list[Path], typer.Argument(help="Trial logs (.mcap); several go side by side.")
    ],
    rrd: Annotated[Path | None, typer.Option(help="Save the recording to this .rrd file.")] = None,
    connect: Annotated[
        str | None, typer.Option(help="Stream to a running viewer (rerun+http://HOST:PORT/proxy).")
    ] = None,
    force: Annotated[bool, typer.Option(help="Overwrite an existing --rrd file.")] = False,
) -> None:
    """Open logs with their analyses in the Rerun viewer.

    Without --rrd or --connect a viewer is spawned. Several logs share one recording,
    one column each under runs/<file name>/, lined up on trial_time (seconds from each
    log's start), so an SMC run and a PID run of the same plan compare step for step.
    """
    from pipeline.analyse import analyse
    from pipeline.viewer import run_labels, show_runs

    check_outputs([rrd], inputs=logs, force=force)
    runs = []
    for path in logs:
        log = _load(path)
        runs.append((log, analyse(log).to_dict()))
    labels = run_labels([str(p) for p in logs])
    if rrd is None:
        show_runs(runs, labels=labels, spawn=connect is None, connect=connect)
        return
    with replacing(rrd, force=force) as tmp:
        show_runs(runs, labels=labels, rrd=tmp, spawn=False, connect=connect)
    typer.echo(f"wrote {rrd}")


@handles_errors
def replay(
    log_path: Annotated[Path, typer.Argument(metavar="LOG", help="The trial log (.mcap).")],
    speed: Annotated[float, typer.Option(help="Replay speed: 2.0 plays twice as fast.")] = 1.0,
    from_s: Annotated[
        float | None, typer.Option("--from", help="Start at this time (s from the log start).")
    ] = None,
    to: Annotated[
        list[str] | None,
        typer.Option(
            "--to",
            help="End time in s from the log start, or a target (viewer, can); may be twice.",
        ),
    ] = None,
    rrd: Annotated[Path | None, typer.Option(help="Save the replay to this .rrd file.")] = None,
    connect: Annotated[
        str | None, typer.Option(help="Stream to a running viewer (rerun+http://HOST:PORT/proxy).")
    ] = None,
    force: Annotated[bool, typer.Option(help="Overwrite an existing --rrd file.")] = False,
    interface: Annotated[
        str | None, typer.Option(help="--to can: python-can interface, e.g. socketcan.")
    ] = None,
    channel: Annotated[str | None, typer.Option(help="--to can: CAN channel, e.g. can0.")] = None,
    bitrate: Annotated[int, typer.Option(help="--to can: bit rate in bit/s.")] = 500_000,
) -> None:
    """Play a log into a viewer in scaled real time, as the trial looked live.

    Without --rrd or --connect a viewer is spawned. Data go out in batches on a
    wall-clock schedule: a block of the log is sent when it is due at --speed.

    --to takes an end time or a target: viewer (the default) or can (the log's CAN
    frames back on a bus, with --interface and --channel).
    """
    from pipeline._viewer_replay import replay_window

    end_s, target = _split_to(to or [])
    _check_request(
        target, speed=speed, from_s=from_s, rrd=rrd, connect=connect, interface=interface,
        channel=channel, bitrate=bitrate,
    )  # fmt: skip
    check_outputs([rrd], inputs=[log_path], force=force)
    log = _load(log_path)
    start_ns, end_ns = replay_window(log, from_s=from_s, to_s=end_s)
    request = ReplayRequest(
        start_ns, end_ns, speed, rrd=rrd, connect=connect, force=force, interface=interface,
        channel=channel, bitrate=bitrate,
    )  # fmt: skip
    REPLAY_TARGETS[target](log, request)


def register(app: typer.Typer) -> None:
    """Add ``view`` and ``replay`` to the ``trial`` app."""
    app.command("view")(view)
    app.command("replay")(replay)
