"""The CAN path: recording the rig from a bus, emulating the rig, replaying frames.

These are the only modules of the project that touch a bus (python-can). The protocol is
the DBC ``trials/rig.dbc`` (see ``docs/can.md``); cantools packs and unpacks it.

- :func:`open_source` — a :class:`~trials.source.Source` reading the rig from a bus
  (optionally with the emulator on python-can's virtual bus in the same process);
- :func:`emulate` — the bundled simulator played onto a bus in real time;
- :func:`replay_frames` — recorded frames back onto a bus with their original timing.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Mapping
from typing import Any

from recorder.can._bus import BusOpenError, open_bus
from recorder.can.codec import DbcError, RigCodec, default_dbc_path
from recorder.can.decoder import BusCounters, RigDecoder
from recorder.can.emulator import EmulateSummary, EmulatorThread, run_emulation
from recorder.can.replay import ReplaySummary, replay_frames, replay_onto
from recorder.can.source import BusFault, CanSource, _Reader
from trials.contract import SCHEMA_VERSION_TEXT
from trials.plans import Plan
from trials.source import Source

__all__ = [
    "BusCounters",
    "BusFault",
    "BusOpenError",
    "CanSource",
    "DbcError",
    "EmulateSummary",
    "ReplaySummary",
    "RigCodec",
    "default_dbc_path",
    "emulate",
    "open_bus",
    "open_source",
    "replay_frames",
    "replay_onto",
]


def _sim_source(plan: Plan) -> Source:
    from recorder.sim import SimSource  # the simulator only when emulating

    source: Source = SimSource(plan)
    return source


def _wait_first_frame(reader: _Reader, wait_s: float | None) -> None:
    """Until the bus gives its first frame (the idle timeout counts from it): as long as
    it takes, or ``wait_s``. Raises :class:`BusFault` (nothing was recorded) when the
    wait runs out or the adapter fails first."""
    end = None if wait_s is None else time.monotonic() + wait_s
    while not reader.queue:
        if reader.error is not None:
            err = reader.error
            msg = f"CAN adapter failed before any frame came ({type(err).__name__}: {err})"
            raise BusFault(f"{msg}: nothing was recorded")
        if end is not None and time.monotonic() >= end:
            raise BusFault(f"no frame came on the bus within {wait_s:g} s: nothing was recorded")
        time.sleep(0.01)


def _wait_announcement(reader: _Reader, decoder: RigDecoder, timeout_s: float) -> None:
    """Feed frames until the rig has sent its heartbeat and every parameter."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        while reader.queue:
            decoder.feed(reader.queue.popleft())
        if decoder.announced:
            return
        if reader.error is not None:
            return
        time.sleep(0.01)


def _metadata(
    decoder: RigDecoder,
    codec: RigCodec,
    *,
    interface: str,
    channel: str,
    bitrate: int,
    plan: Plan | None,
) -> dict[str, str]:
    rig = decoder.announced_metadata()
    return {
        "schema_version": SCHEMA_VERSION_TEXT,
        "source": "can",
        "plan": plan.name if plan is not None else "unknown",
        "plant": f"emulated-{plan.plant_model}" if plan is not None else "rig",
        **{k: v for k, v in rig.items() if k != "can_dbc_version"},
        "seed": str(plan.seed) if plan is not None else "unknown",
        "can_interface": interface,
        "can_channel": channel,
        "can_bitrate": str(bitrate),
        "can_dbc": codec.path.name,
        "can_dbc_version": rig["can_dbc_version"],
    }


def _cycle_rate_hz(codec: RigCodec) -> float:
    cycle_ms = codec.messages["ControllerStateA"].cycle_time
    return 1000.0 / cycle_ms if cycle_ms else 1000.0


def open_source(
    *,
    interface: str,
    channel: str,
    bitrate: int = 500_000,
    dbc: str | None = None,
    emulate_plan: Plan | None = None,
    idle_timeout_s: float = 5.0,
    announce_timeout_s: float = 1.5,
    wait_s: float | None = None,
    speed: float = 1.0,
    bus_options: Mapping[str, Any] | None = None,
    on_listening: Callable[[], None] | None = None,
) -> CanSource:
    """Open a bus and return a :class:`CanSource` recording the rig protocol from it.

    Waits for the first frame on the bus, as long as it takes (an operator starts the
    rig after the recorder; Ctrl-C ends the wait) or up to ``wait_s``, then up to
    ``announce_timeout_s`` for the rig's heartbeat and parameters (they fill the
    metadata; missing ones read ``nan``/``unknown``). No log exists before the first
    frame, so a recorder stopped or given up before it leaves none; ``idle_timeout_s``
    counts from the last frame, once one came. With ``emulate_plan`` the
    simulator plays that plan onto the same bus in this process (``interface="virtual"``
    and an empty ``channel`` give a private virtual channel). ``bus_options`` go to
    python-can (e.g. ``{"sleep_after_open": 0}`` for slcan). ``on_listening`` is called
    once the bus is open and its frames are being read (before the wait for the
    heartbeat), so a caller can tell the rig's operator to start. Raises
    :class:`BusOpenError` (cannot open, or a timeout that is not > 0), :class:`BusFault`
    (no frame within ``wait_s``, or the adapter failed before one), :class:`DbcError`
    (bad DBC), ``PlanError``/``SimulationError``.
    """
    codec = RigCodec(dbc)
    if idle_timeout_s <= 0:
        raise BusOpenError(f"idle timeout must be > 0 s, got {idle_timeout_s:g}")
    if wait_s is not None and not wait_s > 0:
        raise BusOpenError(f"--wait: must be > 0 s, got {wait_s:g}")
    if emulate_plan is not None and interface == "virtual" and not channel:
        channel = f"trial-emulate-{uuid.uuid4().hex[:8]}"
    options = dict(bus_options or {})
    bus = open_bus(interface=interface, channel=channel, bitrate=bitrate, **options)
    reader = _Reader(bus, channel)
    reader.start()
    decoder = RigDecoder(codec, default_rate_hz=_cycle_rate_hz(codec))
    emulator = None
    try:
        if on_listening is not None:
            on_listening()
        if emulate_plan is not None:
            sim = _sim_source(emulate_plan)
            emu_bus = open_bus(interface=interface, channel=channel, bitrate=bitrate, **options)
            emulator = EmulatorThread(sim, emu_bus, codec=codec, speed=speed)
            emulator.start()
        _wait_first_frame(reader, wait_s)
        _wait_announcement(reader, decoder, announce_timeout_s)
    except BaseException:
        reader.stop.set()
        reader.join(timeout=2.0)
        if emulator is not None:
            emulator.close()
        bus.shutdown()
        raise
    metadata = _metadata(
        decoder, codec, interface=interface, channel=channel, bitrate=bitrate, plan=emulate_plan
    )
    return CanSource(
        bus,
        codec=codec,
        metadata=metadata,
        channel=channel,
        idle_timeout_s=idle_timeout_s,
        expected_ticks=emulate_plan.ticks if emulate_plan is not None else None,
        emulator=emulator,
        reader=reader,
        decoder=decoder,
    )


def emulate(
    plan: Plan,
    *,
    interface: str,
    channel: str,
    bitrate: int = 500_000,
    speed: float = 1.0,
    dbc: str | None = None,
    bus_options: Mapping[str, Any] | None = None,
    on_open: Callable[[], None] | None = None,
    progress: Callable[[int, int | None], None] | None = None,
) -> EmulateSummary:
    """Play ``plan`` (the bundled simulator) onto a bus in real time, as the rig would.

    Blocks until the trial ends; Ctrl-C ends it early with a ``stop`` event on the bus.
    ``on_open`` is called once the DBC, the simulator and the bus are ready;
    ``progress`` after each block with (ticks sent, ticks the plan has).
    Raises :class:`BusOpenError` (exit 2) if the bus cannot be opened,
    :class:`BusError` (exit 3) if it refuses frames.
    """
    codec = RigCodec(dbc)
    source = _sim_source(plan)
    bus = open_bus(interface=interface, channel=channel, bitrate=bitrate, **dict(bus_options or {}))
    try:
        if on_open is not None:
            on_open()
        return run_emulation(source, bus, codec=codec, speed=speed, progress=progress)
    finally:
        bus.shutdown()
