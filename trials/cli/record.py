"""``trial record``, ``trial plans`` and ``trial demo``: make trial logs.

A recording that ends on Ctrl-C or SIGTERM is a finished, valid log and exits 0 (that is
how an open-ended bus recording is stopped); one that ends on a fault of the source
(simulator divergence, bus off) keeps what was recorded and exits 3.
"""

from __future__ import annotations

import datetime as _dt
import enum
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from trials.cli._common import (
    VIEWER_PORT,
    BitrateOption,
    DbcOption,
    DurationOption,
    SetOption,
    ViewerPortOption,
    check_bitrate,
    check_log_output,
    check_outputs,
    check_speed,
)
from trials.cli._feedback import ProgressBar, interruptible, note_written, sent_to_viewers, wrote
from trials.cli._plans import complete_plan, describe_plan, resolve_plan
from trials.demo import DEMO_PLAN
from trials.errors import PlanError, RecordingFault, TrialError
from trials.plans import Plan, bundled_plan_names, load_plan

__all__ = ["demo_command", "plans_command", "record_command"]


class SourceKind(enum.StrEnum):
    SIM = "sim"
    CAN = "can"


def _default_output(stem: str) -> Path:
    """``runs/<stem>-<date>-<time to the ms>.mcap``: the name the writer starts from.
    Two runs in the same millisecond still get two files: the writer creates the name
    with O_EXCL and moves on to ``…-2.mcap`` when another process has it
    (``record(unique=True)``)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S.%f")[:-3]
    return Path("runs") / f"{stem}-{stamp}.mcap"


def _check_output(
    path: Path, *, force: bool, make_folder: bool = False, unique: bool = False
) -> None:
    """Checked before the (slow) source starts, so that a recorder never listens on a
    bus, or says so, for a file it cannot write; the writer checks again atomically.
    ``make_folder``: create the missing folder (the default ``runs/``, a demo's).
    ``unique``: the writer picks a free name, so an existing one is no error."""
    check_log_output(path)
    if make_folder and not path.parent.is_dir():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrialError(f"{path.parent}: cannot create the folder ({exc.strerror})") from None
    check_outputs([path], inputs=[], force=force or unique)


def _plan(name: str, overrides: Sequence[str], duration_s: float | None, seed: int | None) -> Plan:
    extra = list(overrides)
    if duration_s is not None:
        if not duration_s > 0:
            raise PlanError(f"--duration: must be > 0 s, got {duration_s:g}")
        extra.append(f"duration_s={duration_s!r}")
    if seed is not None:
        if seed < 0:
            raise PlanError(f"--seed: must be a non-negative integer, got {seed}")
        extra.append(f"seed={seed}")
    return resolve_plan(name, extra)


def _sim_source(plan: Plan) -> Any:
    import recorder.sim as sim  # lazily: numba loads only when a trial runs

    return sim.SimSource(plan)


def _record_to(
    source: Any,
    output: Path,
    *,
    force: bool,
    plan: Plan | None,
    sinks: Sequence[Any] = (),
    show_progress: bool,
    unique: bool = False,
) -> Any:
    from recorder.record import record

    kwargs: dict[str, Any] = {"force": force, "sinks": sinks, "unique": unique}
    if plan is not None:
        kwargs.update(plan_text=plan.to_toml(), plan_filename=f"{plan.name}.toml")
    label = f"recording {output.name}"
    try:
        if show_progress:
            with ProgressBar(label) as progress:
                summary = record(source, output, progress=progress, **kwargs)
        else:
            summary = record(source, output, **kwargs)
    except OSError as exc:
        # A full disk is the recorder's OutputWriteError (a TrialError, exit 3); any other
        # OSError is the source's own, raised after the file was finished: a fault too.
        if isinstance(exc, TrialError):
            raise
        fault = RecordingFault(f"{type(exc).__name__}: {exc}")
        for note in getattr(exc, "__notes__", ()):
            fault.add_note(note)
        raise fault from exc
    note_written(summary.path)  # its summary line names it
    for problem in summary.sink_errors:
        print(f"warning: live view dropped ({problem}); the recording went on", file=sys.stderr)
    return summary


def _open_source(
    kind: SourceKind,
    plan: Plan | None,
    *,
    interface: str | None,
    channel: str | None,
    bitrate: int,
    dbc: Path | None,
    emulate: bool,
    wait_s: float | None = None,
) -> Any:
    if kind is SourceKind.SIM:
        assert plan is not None  # checked by the caller
        return _sim_source(plan)
    if interface is None:
        raise TrialError("--source can needs --interface (and --channel), e.g. socketcan can0")
    if channel is None and not (emulate and interface == "virtual"):
        raise TrialError(f"--source can --interface {interface} needs --channel")
    import recorder.can as can

    def listening() -> None:
        if not emulate:  # an operator (or a script) may now start the rig
            print(f"listening on {interface} {channel}", file=sys.stderr, flush=True)

    return can.open_source(
        interface=interface,
        channel=channel or "",  # virtual + emulate: a private channel of its own
        bitrate=bitrate,
        dbc=str(dbc) if dbc is not None else None,
        emulate_plan=plan if emulate else None,
        wait_s=wait_s,
        on_listening=listening,
    )  # BusFault (exit 3): no frame came (--wait) or the adapter failed first: no log


def _live_sinks(src: Any, *, view: bool, connect: str | None, viewer_port: int) -> list[Any]:
    if not (view or connect):
        return []
    import pipeline.viewer as viewer  # lazily: rerun is a large import

    try:
        sink = viewer.LiveSink(
            metadata=src.metadata, spawn=view, connect=connect, viewer_port=viewer_port
        )
    except Exception as exc:  # a viewer that cannot start: say so before recording
        close = getattr(src, "close", None)
        if callable(close):
            close()
        why = str(exc) if isinstance(exc, TrialError) else f"{type(exc).__name__}: {exc}"
        raise TrialError(f"cannot start the live viewer: {why}") from None
    return [sink]


@interruptible
def record_command(
    plan: Annotated[
        str | None,
        typer.Option(
            "--plan",
            "-p",
            metavar="PLAN",
            autocompletion=complete_plan,
            help="Bundled plan name (see `trial plans`), a TOML file, or a log (its plan again).",
        ),
    ] = None,
    set_: SetOption = None,
    duration: DurationOption = None,
    output: Annotated[
        Path | None,
        typer.Option("--output", "-o", help="Log file (default: runs/<plan>-<time>.mcap)."),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing output.")] = False,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Random seed (overrides the plan).")
    ] = None,
    source: Annotated[
        SourceKind, typer.Option("--source", help="sim: the simulator; can: a CAN bus.")
    ] = SourceKind.SIM,
    interface: Annotated[
        str | None,
        typer.Option(
            "--interface", help="python-can interface (can source; with --emulate: virtual)."
        ),
    ] = None,
    channel: Annotated[
        str | None, typer.Option("--channel", help="CAN channel, e.g. can0.")
    ] = None,
    bitrate: BitrateOption = 500_000,
    dbc: DbcOption = None,
    emulate: Annotated[
        bool,
        typer.Option(
            "--emulate", help="Drive the bus with the simulated plan (can; default paper-fig2)."
        ),
    ] = False,
    view: Annotated[bool, typer.Option("--view", help="Show a live Rerun viewer.")] = False,
    connect: Annotated[
        str | None,
        typer.Option("--connect", metavar="URL", help="Stream live to a Rerun viewer at this URL."),
    ] = None,
    viewer_port: ViewerPortOption = VIEWER_PORT,
    speed: Annotated[
        float | None,
        typer.Option(
            "--speed",
            help="Pace the simulator at this multiple of real time (1 = as live); "
            "default: as fast as it runs.",
        ),
    ] = None,
    wait: Annotated[
        float | None,
        typer.Option(
            "--wait",
            help="Give up (exit 3, no log) if no frame came on the bus within this many "
            "seconds (can; default: wait until stopped).",
        ),
    ] = None,
) -> None:
    """Record a trial to an MCAP log: the simulator running a plan, or a CAN bus."""
    overrides = set_ or []
    if source is SourceKind.SIM and plan is None:
        raise PlanError(f"--plan is required with --source sim; bundled: {_names()}")
    if source is SourceKind.SIM and (interface or channel or dbc or emulate):
        raise PlanError("--interface/--channel/--dbc/--emulate need --source can")
    if source is SourceKind.CAN and plan is not None and not emulate:
        raise PlanError("--plan with --source can is the emulated rig's plan: add --emulate")
    if emulate and plan is None:
        plan = DEMO_PLAN  # as `trial emulate` does
    if emulate and interface is None:
        interface = "virtual"  # the emulated rig on a private in-process bus
    if source is SourceKind.CAN:
        check_bitrate(bitrate)
    if speed is not None:
        check_speed(speed)
    if speed is not None and source is not SourceKind.SIM:
        raise PlanError("--speed paces the simulator: a bus runs at its own pace")
    if wait is not None and source is not SourceKind.CAN:
        raise PlanError("--wait is how long a bus recorder waits for its first frame: --source can")
    if wait is not None and not wait > 0:
        raise PlanError(f"--wait: must be > 0 s, got {wait:g}")
    the_plan = _plan(plan, overrides, duration, seed) if plan is not None else None
    if the_plan is None and (overrides or duration is not None or seed is not None):
        raise PlanError("--set/--duration/--seed change a plan: give --plan too")
    out = output or _default_output(the_plan.name if the_plan is not None else "can")
    _check_output(out, force=force, make_folder=output is None, unique=output is None)
    src = _open_source(
        source, the_plan, interface=interface, channel=channel, bitrate=bitrate, dbc=dbc,
        emulate=emulate, wait_s=wait,
    )  # fmt: skip
    if speed is not None:
        from recorder.pace import PacedSource

        src = PacedSource(src, speed=speed)
    sinks = _live_sinks(src, view=view, connect=connect, viewer_port=viewer_port)
    summary = _record_to(
        src, out, force=force, plan=the_plan, sinks=sinks, show_progress=sys.stderr.isatty(),
        unique=output is None,
    )  # fmt: skip
    print(summary.line())
    if sinks and not summary.sink_errors:
        sent_to_viewers(spawn=view, connect=connect)


def _names() -> str:
    return ", ".join(bundled_plan_names())


@interruptible
def plans_command(
    name: Annotated[
        str | None,
        typer.Argument(
            metavar="PLAN",
            autocompletion=complete_plan,
            help="A plan name, TOML file or log: print its TOML and keys.",
        ),
    ] = None,
    set_: SetOption = None,
) -> None:
    """List the bundled trial plans, or print one plan: its TOML and the keys --set takes.

    The output of `trial plans PLAN` is itself a plan file (the keys are TOML comments):
    `trial plans paper-fig2 --set controller.E=30 > mine.toml` starts a new plan.
    """
    if name is not None:
        print(describe_plan(resolve_plan(name, set_ or [])))
        return
    if set_:
        raise PlanError("--set changes a plan: give its name, e.g. trial plans paper-fig2 --set …")
    names = bundled_plan_names()
    if not names:
        raise TrialError("no bundled plans found in this installation")
    plans = [load_plan(name) for name in names]
    width = max(len(n) for n in names)
    kinds = [f"{p.plant_model}/{p.controller_kind}" for p in plans]
    kind_width = max(len(k) for k in kinds)
    for name, plan, kind in zip(names, plans, kinds, strict=True):
        print(
            f"{name:<{width}}  {plan.duration_s:>6.1f} s  {kind:<{kind_width}}  {plan.description}"
        )


@interruptible
def demo_command(
    output_dir: Annotated[
        Path, typer.Option("--output-dir", "-o", help="Where the demo's files go.")
    ] = Path("trial-demo"),
    force: Annotated[
        bool, typer.Option("--force", help="Replace an earlier demo's files.")
    ] = False,
) -> None:
    """Record the paper's Fig. 2 trial (2 -> 3 -> 2 bar, SMC E = 7) and analyse it."""
    from trials.demo import analyse_demo, demo_outputs

    plan = load_plan(DEMO_PLAN)
    log_path = output_dir / f"{DEMO_PLAN}.mcap"
    _check_output(log_path, force=force, make_folder=True)
    check_outputs(demo_outputs(log_path, output_dir), inputs=[], force=force)
    src = _sim_source(plan)
    summary = _record_to(src, log_path, force=force, plan=plan, show_progress=sys.stderr.isatty())
    print(summary.line())
    analysis = analyse_demo(log_path, output_dir, force=force)
    for path in analysis.files:
        wrote(path)
    print(f"{analysis.line()} (trial analyse {log_path} shows the table)")
