"""``trial emulate`` and the ``can`` target of ``trial replay``.

``recorder.can`` (python-can, cantools) is imported only when a command runs, so that
``trial --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from trials._cli_common import (
    EXIT_FAULT,
    BitrateOption,
    DurationOption,
    SetOption,
    check_bitrate,
    check_speed,
    handles_errors,
)
from trials._cli_feedback import ProgressBar, interruptible
from trials._cli_plans import complete_plan, resolve_plan
from trials.errors import BusError, TrialError
from trials.source import CanFrame
from trials.wording import count

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from pipeline.log import Series, TrialLog
    from trials._cli_view import ReplayRequest

__all__ = ["frames_from_series", "register", "replay_log_to_can"]


@handles_errors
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
    dbc: Annotated[
        Path | None, typer.Option("--dbc", help="DBC file (default: the rig's, bundled).")
    ] = None,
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
    from recorder.can import BusOpenError, emulate

    def opened() -> None:
        print(
            f"emulating {the_plan.name} ({the_plan.duration_s:g} s) on {interface} {channel}",
            file=sys.stderr,
        )

    try:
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
    except BusOpenError:
        raise  # bad input: one line, exit 2
    except BusError as exc:  # the bus failed while emulating
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAULT) from None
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


def frames_from_series(
    frames: Series, *, start_ns: int | None = None, end_ns: int | None = None
) -> Iterator[CanFrame]:
    """The ``/can/frames`` topic (as ``pipeline.loader.load_topic`` gives it) as frames,
    in log order, within [start_ns, end_ns)."""
    cols = frames.columns
    t = frames.time_ns
    for i in range(len(t)):
        time_ns = int(t[i])
        if start_ns is not None and time_ns < start_ns:
            continue
        if end_ns is not None and time_ns >= end_ns:
            break
        yield CanFrame(
            time_ns=time_ns,
            arbitration_id=int(cols["arbitration_id"][i]),
            is_extended_id=bool(cols["is_extended_id"][i]),
            is_error_frame=bool(cols["is_error_frame"][i]),
            is_remote_frame=bool(cols["is_remote_frame"][i]),
            dlc=int(cols["dlc"][i]),
            data=bytes(cols["data"][i]),
            channel=str(cols["channel"][i]),
        )


def replay_log_to_can(
    log_path: str | Path,
    *,
    interface: str,
    channel: str,
    bitrate: int = 500_000,
    speed: float = 1.0,
    start_ns: int | None = None,
    end_ns: int | None = None,
    progress: Callable[[int, int | None], None] | None = None,
) -> Any:
    """Put the log's ``/can/frames`` back on a bus with their original timing.

    ``progress`` is called with (frames sent, frames in the window). Returns
    :class:`recorder.can.ReplaySummary`. Raises ``LogFormatError`` when the log has no
    frames (a simulator log), :class:`BusError` when the bus fails.
    """
    import numpy as np

    from pipeline.loader import load_topic
    from recorder.can import replay_frames
    from trials.contract import TOPIC_CAN_FRAMES

    series = load_topic(log_path, TOPIC_CAN_FRAMES)
    t = series.time_ns
    sent = ~np.asarray(series.columns["is_error_frame"], dtype=bool)  # errors are skipped
    if start_ns is not None:
        sent &= t >= start_ns
    if end_ns is not None:
        sent &= t < end_ns
    total = int(sent.sum())
    return replay_frames(
        frames_from_series(series, start_ns=start_ns, end_ns=end_ns),
        interface=interface,
        channel=channel,
        bitrate=bitrate,
        speed=speed,
        progress=(lambda sent: progress(sent, total)) if progress is not None else None,
    )


def _replay_to_can(log: TrialLog, request: ReplayRequest) -> None:
    interface = getattr(request, "interface", None)
    channel = getattr(request, "channel", None)
    if not interface or not channel:
        raise BusError("replay --to can needs --interface and --channel (e.g. socketcan can0)")
    bitrate = int(getattr(request, "bitrate", 500_000))
    # The window comes from the state; without --from/--to every frame goes out (the
    # heartbeat before the first tick, the stop event after the last).
    times = log.state.time_ns
    whole_start = len(times) and request.start_ns <= int(times[0])
    whole_end = len(times) and request.end_ns > int(times[-1])
    try:
        with ProgressBar(f"replaying {Path(log.path).name}", unit="frames") as progress:
            summary = replay_log_to_can(
                log.path,
                interface=interface,
                channel=channel,
                bitrate=bitrate,
                speed=request.speed,
                start_ns=None if whole_start else request.start_ns,
                end_ns=None if whole_end else request.end_ns,
                progress=progress,
            )
    except BusError as exc:
        if type(exc).__name__ == "BusOpenError":
            raise
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAULT) from None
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


def register(app: typer.Typer) -> None:
    """Add ``emulate``, and the ``can`` target of ``replay`` (``--to can``)."""
    app.command("emulate")(emulate_command)
    try:
        from trials._cli_view import REPLAY_TARGETS
    except ModuleNotFoundError:  # the viewer area is not installed
        return
    REPLAY_TARGETS["can"] = _replay_to_can
