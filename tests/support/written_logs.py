"""Synthetic trial logs with known truth for the loader, report and CLI tests.

The pressure is a first-order-plus-dead-time response to each set-point step, from the
level before it, plus an optional pump ripple and noise. Logs are written through the
project's writer (``recorder.writer``), or with mcap's own writers where a test needs a
layout the project's writer never makes (other field order, no index, no chunks).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorder.writer import LogWriter, write_log
from trials.contract import NOZZLE_DTYPE, PLANT_DTYPE, STATE_DTYPE
from trials.source import Block, CanFrame, TrialEvent

T0_NS = 1_750_000_000_123_000_000


def meta(**over: str) -> dict[str, str]:
    m = {
        "source": "sim",
        "plan": "synthetic",
        "plant": "full",
        "controller": "smc",
        "E": "7",
        "a": "10",
        "h_hat_s": "0",
        "u_d_deg_s": "10",
        "Km_deg_per_vs": "2",
        "c0_v": "1",
        "c1_v": "2",
        "h_min_s": "0.15",
        "h_max_s": "0.2",
        "sample_rate_hz": "1000",
        "seed": "1",
    }
    m.update(over)
    return m


@dataclass(frozen=True)
class Truth:
    """What the synthetic log was made from."""

    duration_s: float = 12.0
    rate_hz: float = 1000.0
    schedule: tuple[tuple[float, float], ...] = ((0.0, 2.0), (4.0, 3.0), (8.0, 2.5))
    tau_s: float = 0.15
    dead_s: float = 0.1
    ripple_hz: float = 17.0
    ripple_bar: float = 0.03
    noise_bar: float = 0.002
    #: tick ranges [a, b) dropped from the log (gaps)
    drop: tuple[tuple[int, int], ...] = ()
    #: the pressure ignores the set point (a loop that never settles)
    stuck: bool = False
    seed: int = 3


def arrays(truth: Truth) -> tuple[np.ndarray, np.ndarray]:
    """The state and plant rows of ``truth`` (STATE_DTYPE, PLANT_DTYPE)."""
    n = round(truth.duration_s * truth.rate_hz)
    k = np.arange(n)
    t = k / truth.rate_hz
    rng = np.random.default_rng(truth.seed)
    sp = np.full(n, truth.schedule[0][1])
    for at, level in truth.schedule[1:]:
        sp[t >= at] = level
    p = np.full(n, truth.schedule[0][1])
    prev = truth.schedule[0][1]
    for at, level in truth.schedule[1:]:
        on = t >= at + truth.dead_s
        p[on] += (level - prev) * (1 - np.exp(-(t[on] - at - truth.dead_s) / truth.tau_s))
        prev = level
    if truth.stuck:
        p[:] = truth.schedule[0][1]
    p += truth.ripple_bar * np.sin(2 * np.pi * truth.ripple_hz * t)
    p += truth.noise_bar * rng.standard_normal(n)
    st = np.zeros(n, STATE_DTYPE)
    st["time_ns"] = T0_NS + np.round(t * 1e9).astype(np.int64)
    st["tick"] = k
    st["pressure_bar"] = p
    st["setpoint_bar"] = sp
    st["voltage_v"] = np.where(np.sin(2 * np.pi * 200 * t) >= 0, 1.0, -1.0)
    angle = 65 + 2 * sp + 0.5 * np.sin(2 * np.pi * 0.5 * t)
    st["angle_est_deg"] = angle
    shift = min(round(0.12 * truth.rate_hz), n)  # x1(t - h) with h = 0.12 s
    st["angle_meas_deg"] = np.concatenate([np.full(shift, angle[0]), angle[: n - shift]])
    st["sliding_deg"] = st["angle_est_deg"] - 65
    pl = np.zeros(n, PLANT_DTYPE)
    pl["time_ns"] = st["time_ns"]
    for i, f in enumerate(PLANT_DTYPE.names[1:]):
        pl[f] = np.cos(t + i)
    pl["delay_s"] = 0.12
    keep = np.ones(n, bool)
    for a, b in truth.drop:
        keep[a:b] = False
    return st[keep], pl[keep]


def blocks(
    truth: Truth, *, plant: bool = True, frames: bool = False, block: int = 100
) -> Iterator[Block]:
    st, pl = arrays(truth)
    for i in range(0, len(st), block):
        s = st[i : i + block]
        nz = np.zeros(1 if i == 0 else 0, NOZZLE_DTYPE)
        if i == 0:
            nz[0] = (s["time_ns"][0], 0b101, 3)
        events = []
        for at, level in truth.schedule[1:]:
            t_ns = T0_NS + round(at * 1e9)
            if s["time_ns"][0] <= t_ns <= s["time_ns"][-1]:
                events.append(TrialEvent(t_ns, "setpoint", f"{level} bar"))
        can = []
        if frames:
            can = [
                CanFrame(
                    int(t), 0x100 + j % 3, False, False, False, 4, bytes([j % 256] * 4), "vcan0"
                )
                for j, t in enumerate(s["time_ns"][::10].tolist())
            ]
        yield Block(
            state=s,
            plant=pl[i : i + block] if plant else np.zeros(0, PLANT_DTYPE),
            nozzles=nz,
            events=events,
            frames=can,
        )


def write(
    path: Path,
    truth: Truth = Truth(),
    *,
    plant: bool = True,
    frames: bool = False,
    metadata: dict[str, str] | None = None,
    plan_text: str | None = None,
) -> Path:
    """A finished contract log through the project's writer."""
    plan = plan_text if plan_text is not None else f"duration_s = {truth.duration_s}\n"
    return write_log(
        path,
        blocks(truth, plant=plant, frames=frames),
        metadata=metadata or meta(),
        plan_text=plan,
    )


def write_unfinished(path: Path, truth: Truth, *, keep_blocks: int) -> Path:
    """The bytes a recorder killed after ``keep_blocks`` blocks (and a flush) leaves.

    The writer is really left open while the file is copied, as after a SIGKILL; it is
    closed afterwards only to release the file handle of the test.
    """
    src = path.with_suffix(".writing.mcap")
    writer = LogWriter(
        src, metadata=meta(), plan_text=f"duration_s = {truth.duration_s}\n", force=True
    )
    try:
        for i, b in enumerate(blocks(truth)):
            if i == keep_blocks:
                break
            writer.write(b)
        writer.flush()
        path.write_bytes(src.read_bytes())
    finally:
        writer.close()
    return path


# -- logs written with mcap's own writers (layouts the project's writer never makes) --------

#: The state schema with the fields in another order and two extra fields.
REORDERED_STATE = (
    "builtin_interfaces/Time stamp\n"
    "float64 voltage_v\n"
    "float32 temperature_c  # an extra field, another type\n"
    "float64 pressure_bar\n"
    "uint64 tick\n"
    "string operator\n"
    "float64 sliding_deg\n"
    "float64 angle_meas_deg\n"
    "float64 angle_est_deg\n"
    "float64 setpoint_bar\n"
    "int32 LIMIT=3\n"
    "================================================================================\n"
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)


def write_ros2(
    path: Path,
    truth: Truth,
    *,
    schema_text: str = REORDERED_STATE,
    extra_topic: bool = True,
    metadata: dict[str, str] | None = None,
) -> np.ndarray:
    """State through mcap-ros2-support's writer (its own CDR encoder); returns the rows."""
    from mcap_ros2.writer import Writer

    st, _ = arrays(truth)
    with path.open("wb") as f:
        w = Writer(f, chunk_size=64 * 1024)
        schema = w.register_msgdef("sprayer_msgs/msg/ControllerState", schema_text)
        other = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for i, row in enumerate(st):
            t = int(row["time_ns"])
            msg = {
                "stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                "operator": "an",
                "temperature_c": 21.5,
            }
            msg.update({f"extra_{j}": (i + j) % 2 for j in range(8)})
            for name in STATE_DTYPE.names[1:]:
                msg[name] = row[name].item()
            msg = {k: v for k, v in msg.items() if f" {k}" in schema_text or k == "stamp"}
            w.write_message("/sprayer/state", schema, msg, log_time=t, publish_time=t)
            if extra_topic and i % 500 == 0:
                w.write_message("/notes", other, {"data": f"n{i}"}, log_time=t, publish_time=t)
        w.add_metadata("trial", metadata or meta())
        w.finish()
    return st


def _state_cdr(row: np.void) -> bytes:
    t = int(row["time_ns"])
    return b"\x00\x01\x00\x00" + struct.pack(
        "<iIQ6d",
        t // 10**9,
        t % 10**9,
        int(row["tick"]),
        *(float(row[n]) for n in STATE_DTYPE.names[2:]),
    )


def write_raw(path: Path, truth: Truth, **writer_options: object) -> np.ndarray:
    """State with mcap's plain Writer (options: chunking, compression, index types)."""
    from mcap.writer import Writer

    from trials.contract import MSGDEF, SCHEMA_NAME, TOPIC_STATE

    st, _ = arrays(truth)
    with path.open("wb") as f:
        w = Writer(f, **writer_options)  # type: ignore[arg-type]
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            SCHEMA_NAME[TOPIC_STATE], "ros2msg", MSGDEF[SCHEMA_NAME[TOPIC_STATE]].encode()
        )
        cid = w.register_channel(TOPIC_STATE, "cdr", sid)
        w.add_metadata("trial", meta())
        for i, row in enumerate(st):
            t = int(row["time_ns"])
            w.add_message(cid, log_time=t, publish_time=t, data=_state_cdr(row), sequence=i)
        w.finish()
    return st


def columns_equal(rows: np.ndarray, series_columns: dict, names: Sequence[str]) -> None:
    for name in names:
        np.testing.assert_array_equal(series_columns[name], rows[name], err_msg=name)
