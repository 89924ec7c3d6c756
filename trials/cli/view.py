"""``trial view`` and ``trial replay``: logs and their analyses in the Rerun viewer.

Both commands import the pipeline (and so ``rerun``) only when they run, so that
``trial --help`` stays fast. ``replay`` dispatches on its target (``--to viewer``, the
default, or ``--to can``), named once in :data:`REPLAY_TARGETS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Annotated, Final

import typer

from trials.cli._common import (
    VIEWER_PORT,
    AnalysisSetOption,
    ParamsFileOption,
    ViewerPortOption,
    analysis_params,
    check_bitrate,
    check_outputs,
    check_speed,
)
from trials.cli._feedback import ProgressBar, interruptible, sent_to_viewers, status, wrote
from trials.cli.can import replay_to_can
from trials.errors import TrialError
from trials.output import replacing

if TYPE_CHECKING:
    from pipeline.log import TrialLog

__all__ = ["REPLAY_TARGETS", "ReplayRequest", "replay", "view"]


@dataclass(frozen=True)
class ReplayRequest:
    """What ``trial replay`` was asked for; times in log nanoseconds, [start, end)."""

    start_ns: int
    end_ns: int
    speed: float
    rrd: Path | None = None
    connect: str | None = None
    #: The viewer to show in (started when none answers there) without --rrd/--connect.
    viewer_port: int = VIEWER_PORT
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
    from pipeline.replay import log_blocks, play
    from pipeline.viewer import LiveSink

    spawn = request.rrd is None and request.connect is None
    sink = LiveSink(
        metadata=log.metadata,
        spawn=spawn,
        connect=request.connect,
        rrd=rrd,
        viewer_port=request.viewer_port,
        origin_ns=log.start_ns,
        name=f"replay of {Path(log.path).name}",
    )
    times = log.state.time_ns
    total = int(((times >= request.start_ns) & (times < request.end_ns)).sum())
    with ProgressBar(f"replaying {Path(log.path).name}") as update:
        stats = play(
            log_blocks(log, start_ns=request.start_ns, end_ns=request.end_ns),
            sink,
            speed=request.speed,
            start_ns=request.start_ns,
            progress=lambda ticks: update(ticks, total),
        )
    how = f", stopped by {stats.stopped_by}" if stats.stopped_by else ""
    typer.echo(
        f"replayed {stats.log_s:.3f} s of log in {stats.wall_s:.3f} s "
        f"(×{request.speed:g}, at most {stats.max_late_s * 1e3:.0f} ms late{how})"
    )
    if request.rrd is not None:
        wrote(request.rrd)
    sent_to_viewers(spawn=spawn, connect=request.connect)


#: Replay targets by name: ``trial replay LOG --to NAME``. Read-only: a target is added
#: here, not by another module at import time.
REPLAY_TARGETS: Final[Mapping[str, Callable[[TrialLog, ReplayRequest], None]]] = MappingProxyType(
    {"viewer": _replay_to_viewer, "can": replay_to_can}
)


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


def _check_viewer(*, rrd: Path | None, connect: str | None, viewer_port: int) -> None:
    """Before a log is loaded: where no viewer can start (no display, no ``rerun``), say
    so at once."""
    from pipeline.viewer import check_outputs as check_viewer_outputs

    spawn = rrd is None and connect is None
    check_viewer_outputs(rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)


ConnectOption = Annotated[
    str | None,
    typer.Option(metavar="URL", help="Stream to a running viewer (rerun+http://HOST:PORT/proxy)."),
]
RrdForceOption = Annotated[bool, typer.Option("--force", help="Overwrite an existing --rrd file.")]


@interruptible
def view(
    logs: Annotated[
        list[Path], typer.Argument(help="Trial logs (.mcap); several go side by side.")
    ],
    rrd: Annotated[Path | None, typer.Option(help="Save the recording to this .rrd file.")] = None,
    connect: ConnectOption = None,
    force: RrdForceOption = False,
    viewer_port: ViewerPortOption = VIEWER_PORT,
    set_: AnalysisSetOption = None,
    params_file: ParamsFileOption = None,
) -> None:
    """Open logs with their analyses in the Rerun viewer.

    Without --rrd or --connect they go to the viewer on --viewer-port, started when
    none answers there; the command returns once it holds them. Several logs share one
    recording, one column each under runs/<file name>/, lined up on trial_time (seconds
    from each log's start), so an SMC run and a PID run of the same plan compare step
    for step. The analyses take --set and --params as `trial analyse` does.
    """
    from pipeline.analyse import analyse
    from pipeline.viewer import run_labels, show_runs

    params = analysis_params(set_, params_file)
    check_outputs([rrd], inputs=logs, force=force)
    _check_viewer(rrd=rrd, connect=connect, viewer_port=viewer_port)
    runs = []
    spawn = rrd is None and connect is None
    labels = run_labels([str(p) for p in logs])
    with status("analysing") as say:
        for n, path in enumerate(logs, 1):
            say(f"analysing {path} ({n}/{len(logs)})")
            log = _load(path)
            runs.append((log, analyse(log, params=params)))
        say("sending to Rerun")
        if rrd is None:
            show_runs(runs, labels=labels, spawn=spawn, connect=connect, viewer_port=viewer_port)
        else:
            with replacing(rrd, force=force) as tmp:
                show_runs(
                    runs, labels=labels, rrd=tmp, spawn=False, connect=connect,
                    viewer_port=viewer_port,
                )  # fmt: skip
    if rrd is not None:
        wrote(rrd)
    sent_to_viewers(spawn=spawn, connect=connect)


@interruptible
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
    connect: ConnectOption = None,
    force: RrdForceOption = False,
    interface: Annotated[
        str | None, typer.Option(help="--to can: python-can interface, e.g. socketcan.")
    ] = None,
    channel: Annotated[str | None, typer.Option(help="--to can: CAN channel, e.g. can0.")] = None,
    bitrate: Annotated[int, typer.Option(help="--to can: bit rate in bit/s.")] = 500_000,
    viewer_port: ViewerPortOption = VIEWER_PORT,
) -> None:
    """Play a log into a viewer in scaled real time, as the trial looked live.

    Without --rrd or --connect it plays into the viewer on --viewer-port, started when
    none answers there. Data go out in batches on a
    wall-clock schedule: a block of the log is sent when it is due at --speed.

    --to takes an end time or a target: viewer (the default) or can (the log's CAN
    frames back on a bus, with --interface and --channel).
    """
    from pipeline.replay import replay_window

    end_s, target = _split_to(to or [])
    _check_request(
        target, speed=speed, from_s=from_s, rrd=rrd, connect=connect, interface=interface,
        channel=channel, bitrate=bitrate,
    )  # fmt: skip
    check_outputs([rrd], inputs=[log_path], force=force)
    if target == "viewer":
        _check_viewer(rrd=rrd, connect=connect, viewer_port=viewer_port)
    log = _load(log_path)
    start_ns, end_ns = replay_window(log, from_s=from_s, to_s=end_s)
    request = ReplayRequest(
        start_ns, end_ns, speed, rrd=rrd, connect=connect, viewer_port=viewer_port,
        force=force, interface=interface, channel=channel, bitrate=bitrate,
    )  # fmt: skip
    REPLAY_TARGETS[target](log, request)
