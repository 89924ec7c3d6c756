"""``trial emulate`` and the ``can`` target of ``trial replay`` (``replay_to_can``).

``recorder.can`` (python-can, cantools) is imported only when a command runs, so that
``trial --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from trials.cli._common import (
    BitrateOption,
    DbcOption,
    DurationOption,
    SetOption,
    check_bitrate,
    check_speed,
)
from trials.cli._feedback import ProgressBar, interruptible
from trials.cli._plans import complete_plan, resolve_plan
from trials.errors import TrialError
from trials.wording import count

if TYPE_CHECKING:
    from pipeline.log import TrialLog
    from trials.cli.view import ReplayRequest

__all__ = ["emulate_command", "replay_to_can"]


@interruptible
def emulate_command(
    interface: Annotated[
        str | None, typer.Option("--interface", help="python-can interface (required).")
    ] = None,
    channel: Annotated[
        str | None, typer.Option("--channel", help="CAN channel, e.g. can0 (required).")
    ] = None,
    plan: Annotated[
        str,
        typer.Option(
            "--plan",
            "-p",
            metavar="PLAN",
            autocompletion=complete_plan,
            help="Bundled plan name, a TOML file, or a log.",
        ),
    ] = "paper-fig2",
    set_: SetOption = None,
    duration: DurationOption = None,
    bitrate: BitrateOption = 500_000,
    speed: Annotated[float, typer.Option("--speed", help="2.0 plays twice as fast.")] = 1.0,
    dbc: DbcOption = None,
) -> None:
    """Play the simulated rig onto a CAN bus in real time, as the rig's controller would.

    Ctrl-C, SIGINT or SIGTERM ends it after the last whole tick with the rig's stop event
    on the bus, so a recorder there ends normally; the summary says which signal.
    """
    if not interface or not channel:
        raise TrialError("emulate needs --interface and --channel (e.g. socketcan can0)")
    overrides = list(set_ or [])
    if duration is not None:
        overrides.append(f"duration_s={duration!r}")
    check_speed(speed)
    check_bitrate(bitrate)
    the_plan = resolve_plan(plan, overrides)
    from recorder.can import emulate

    def opened() -> None:
        print(
            f"emulating {the_plan.name} ({the_plan.duration_s:g} s) on {interface} {channel}",
            file=sys.stderr,
        )

    # A bus that cannot be opened is bad input (exit 2), one that fails while emulating
    # a fault (exit 3): BusOpenError and BusError say so themselves.
    with ProgressBar(f"emulating {the_plan.name}") as progress:
        summary = emulate(
            the_plan,
            interface=interface,
            channel=channel,
            bitrate=bitrate,
            speed=speed,
            dbc=str(dbc) if dbc is not None else None,
            on_open=opened,
            progress=progress,
        )
    how = _stopped(summary.stopped_by) if summary.stopped_early else ""
    clipped = (
        f", {count(summary.clipped_values, 'value')} clamped to the DBC range"
        if (summary.clipped_values)
        else ""
    )
    typer.echo(
        f"sent {count(summary.frames_sent, 'frame')}, {count(summary.ticks, 'tick')} in "
        f"{summary.duration_s:.2f} s "
        f"(at most {summary.max_late_s * 1e3:.1f} ms late{clipped}{how})"
    )


def _stopped(signal_name: str | None) -> str:
    """How a summary line says a run ended early (the way ``trial record`` says it)."""
    return f", stopped by {signal_name}" if signal_name else ", stopped early"


def replay_to_can(log: TrialLog, request: ReplayRequest) -> None:
    """``trial replay --to can``: the log's frames back on a bus, with their timing."""
    from pipeline.replay import can_frame_window
    from recorder.can import replay_frames

    if not request.interface or not request.channel:
        raise TrialError("replay --to can needs --interface and --channel (e.g. socketcan can0)")
    # The window comes from the state; without --from/--to every frame goes out (the
    # heartbeat before the first tick, the stop event after the last).
    times = log.state.time_ns
    whole_start = len(times) and request.start_ns <= int(times[0])
    whole_end = len(times) and request.end_ns > int(times[-1])
    frames, total = can_frame_window(
        log.path,
        start_ns=None if whole_start else request.start_ns,
        end_ns=None if whole_end else request.end_ns,
    )
    with ProgressBar(f"replaying {Path(log.path).name}", unit="frames") as progress:
        summary = replay_frames(
            frames,
            interface=request.interface,
            channel=request.channel,
            bitrate=request.bitrate,
            speed=request.speed,
            progress=lambda sent: progress(sent, total),
        )
    skipped = (
        f", {count(summary.error_frames_skipped, 'error frame')} skipped"
        if summary.error_frames_skipped
        else ""
    )
    late = f", {summary.late_frames} over 1 ms late" if summary.late_frames else ""
    how = _stopped(summary.stopped_by) if summary.stopped_by else ""
    typer.echo(
        f"replayed {count(summary.frames_sent, 'frame')} in {summary.duration_s:.2f} s "
        f"(×{request.speed:g}, at most {summary.max_late_s * 1e3:.2f} ms late{late}{skipped}{how})"
    )
