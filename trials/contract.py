"""The log contract: topics, message schemas, units and metadata of a trial log.

This module is the single source of truth for ``docs/log-format.md``. A trial log is an
MCAP file whose schemas are ``ros2msg`` text and whose messages are CDR (little endian),
so Foxglove, Rerun and ROS 2 tools decode it without this project's code.

In memory, the fixed-layout topics travel as numpy structured arrays (one row a message)
with the dtypes below: ``time_ns`` (int64 nanoseconds; it becomes ``log_time``,
``publish_time`` and the message's ``stamp``) followed by the message fields in schema
order. Readers must find fields by name in the embedded schema, never by position, so
that new fields never break old readers.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Final, NamedTuple

import numpy as np

__all__ = [
    "CAN_END_REASON_KEY",
    "CAN_FRAME_SCHEMA",
    "CDR_HEADER",
    "END_METADATA_NAME",
    "EVENT_KINDS",
    "FIXED_DTYPES",
    "FIXED_TOPICS",
    "METADATA_KEYS",
    "METADATA_NAME",
    "MSGDEF",
    "NOT_ALWAYS_LOGGED",
    "NOZZLE_DTYPE",
    "OPTIONAL_METADATA_KEYS",
    "PLANT_DTYPE",
    "PLANT_FIELDS",
    "PLANT_METADATA_KEYS",
    "PLAN_ATTACHMENT_MEDIA_TYPE",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "SCHEMA_VERSION_TEXT",
    "STATE_DTYPE",
    "STATE_FIELDS",
    "TOPICS",
    "TOPIC_CAN_FRAMES",
    "TOPIC_EVENTS",
    "TOPIC_NOZZLES",
    "TOPIC_PLANT",
    "TOPIC_SPECS",
    "TOPIC_STATE",
    "UPDATE_METADATA_NAME",
    "EndedBy",
    "TopicSpec",
    "TrialEnd",
    "design_metadata_key",
    "designed_value",
    "log_duration_s",
]

#: Bumped when a change would make an older reader misread a log. Adding a field or a
#: topic does not bump it.
SCHEMA_VERSION: Final = 1
#: How ``schema_version`` is written in the ``trial`` metadata record (values are strings).
SCHEMA_VERSION_TEXT: Final = str(SCHEMA_VERSION)

TOPIC_STATE: Final = "/sprayer/state"
TOPIC_PLANT: Final = "/sprayer/plant"
TOPIC_NOZZLES: Final = "/sprayer/nozzles"
TOPIC_EVENTS: Final = "/sprayer/events"
TOPIC_CAN_FRAMES: Final = "/can/frames"

SCHEMA_NAME: Final = {
    TOPIC_STATE: "sprayer_msgs/msg/ControllerState",
    TOPIC_PLANT: "sprayer_msgs/msg/PlantTruth",
    TOPIC_NOZZLES: "sprayer_msgs/msg/NozzleState",
    TOPIC_EVENTS: "sprayer_msgs/msg/TrialEvent",
}
CAN_FRAME_SCHEMA: Final = "sprayer_msgs/msg/CanFrame"

_TIME_DEF = (
    "\n================================================================================\n"
    "MSG: builtin_interfaces/Time\n"
    "int32 sec\n"
    "uint32 nanosec\n"
)

#: Message definitions in the ros2msg text format (dependencies appended, as ROS 2 does).
MSGDEF: Final = {
    SCHEMA_NAME[TOPIC_STATE]: (
        "builtin_interfaces/Time stamp\n"
        "uint64 tick\n"
        "float64 pressure_bar\n"
        "float64 setpoint_bar\n"
        "float64 voltage_v\n"
        "float64 angle_est_deg\n"
        "float64 angle_meas_deg\n"
        "float64 sliding_deg\n" + _TIME_DEF
    ),
    SCHEMA_NAME[TOPIC_PLANT]: (
        "builtin_interfaces/Time stamp\n"
        "float64 valve_angle_deg\n"
        "float64 delay_s\n"
        "float64 valve_pressure_bar\n"
        "float64 motor_current_a\n"
        "float64 pump_flow_lpm\n"
        "float64 return_flow_lpm\n"
        "float64 nozzle_flow_lpm\n" + _TIME_DEF
    ),
    SCHEMA_NAME[TOPIC_NOZZLES]: (
        "builtin_interfaces/Time stamp\nuint32 open_mask\nuint8 sections\n" + _TIME_DEF
    ),
    SCHEMA_NAME[TOPIC_EVENTS]: (
        "builtin_interfaces/Time stamp\nstring kind\nstring detail\n" + _TIME_DEF
    ),
    CAN_FRAME_SCHEMA: (
        "builtin_interfaces/Time stamp\n"
        "uint32 arbitration_id\n"
        "bool is_extended_id\n"
        "bool is_error_frame\n"
        "bool is_remote_frame\n"
        "uint8 dlc\n"
        "uint8[] data\n"
        "string channel\n" + _TIME_DEF
    ),
}

#: Fields of ``/sprayer/state`` after the stamp, in schema order, each with its unit.
STATE_FIELDS: Final = (
    "tick",
    "pressure_bar",
    "setpoint_bar",
    "voltage_v",
    "angle_est_deg",
    "angle_meas_deg",
    "sliding_deg",
)
#: Fields of ``/sprayer/plant`` (simulator only) after the stamp, in schema order.
PLANT_FIELDS: Final = (
    "valve_angle_deg",
    "delay_s",
    "valve_pressure_bar",
    "motor_current_a",
    "pump_flow_lpm",
    "return_flow_lpm",
    "nozzle_flow_lpm",
)

#: Fields a source may leave NaN throughout because it lacks the part they describe: no
#: observer (PID, open loop) has no ``angle_est_deg`` or ``sliding_deg``, the reduced plant
#: no motor current. Such a column is "not logged", not a data problem; any other column
#: NaN throughout is one.
NOT_ALWAYS_LOGGED: Final = {
    TOPIC_STATE: ("angle_est_deg", "sliding_deg"),
    TOPIC_PLANT: ("motor_current_a",),
}

STATE_DTYPE: Final = np.dtype(
    [("time_ns", "<i8"), ("tick", "<u8")] + [(f, "<f8") for f in STATE_FIELDS[1:]]
)
PLANT_DTYPE: Final = np.dtype([("time_ns", "<i8")] + [(f, "<f8") for f in PLANT_FIELDS])
NOZZLE_DTYPE: Final = np.dtype([("time_ns", "<i8"), ("open_mask", "<u4"), ("sections", "u1")])


class TopicSpec(NamedTuple):
    """One topic of the contract: its ``name``, its ``schema`` name, the numpy ``dtype`` of
    its rows when its messages are fixed-size (``None``: strings or sequences, encoded one
    message at a time), the :class:`~trials.source.Block` field a source fills
    (``block_field``; :class:`pipeline.log.TrialLog` has an attribute of the same name),
    the ``required`` fields a reader needs, and whether :func:`pipeline.loader.load`
    decodes it into the log (``loaded``; the CAN frames are the raw bus, read on demand)."""

    name: str
    schema: str
    dtype: np.dtype | None
    block_field: str
    required: tuple[str, ...]
    loaded: bool = True


#: Every topic of a trial log, the one table the writer, the loader, the replay, the live
#: ring and ``trial repair`` read.
TOPICS: Final = (
    TopicSpec(TOPIC_STATE, SCHEMA_NAME[TOPIC_STATE], STATE_DTYPE, "state", STATE_FIELDS),
    TopicSpec(TOPIC_PLANT, SCHEMA_NAME[TOPIC_PLANT], PLANT_DTYPE, "plant", PLANT_FIELDS),
    TopicSpec(
        TOPIC_NOZZLES,
        SCHEMA_NAME[TOPIC_NOZZLES],
        NOZZLE_DTYPE,
        "nozzles",
        ("open_mask", "sections"),
    ),
    TopicSpec(TOPIC_EVENTS, SCHEMA_NAME[TOPIC_EVENTS], None, "events", ("kind", "detail")),
    TopicSpec(
        TOPIC_CAN_FRAMES,
        CAN_FRAME_SCHEMA,
        None,
        "frames",
        ("arbitration_id", "is_extended_id", "dlc", "data"),
        loaded=False,
    ),
)
#: The topics by name.
TOPIC_SPECS: Final = {t.name: t for t in TOPICS}
#: The fixed-size topics (a numpy structured array a block), in :data:`TOPICS` order.
FIXED_TOPICS: Final = tuple(t for t in TOPICS if t.dtype is not None)
#: The block field of each fixed-size topic → its row dtype, in :data:`TOPICS` order.
FIXED_DTYPES: Final[Mapping[str, np.dtype]] = {
    t.block_field: t.dtype for t in TOPICS if t.dtype is not None
}

#: CDR encapsulation header: representation CDR_LE, options 0.
CDR_HEADER: Final = b"\x00\x01\x00\x00"

#: The known kinds of ``/sprayer/events`` (readers must accept others).
EVENT_KINDS: Final = (
    "start",
    "stop",
    "setpoint",
    "nozzles",
    "pump",
    "annotation",
    "fault",
    "bus",
)

METADATA_NAME: Final = "trial"
#: Metadata records of keys of ``trial`` learned after the recording began (a rig that
#: announced its parameters only after the recorder started); a reader applies them over
#: ``trial`` in file order.
UPDATE_METADATA_NAME: Final = "trial_update"
#: Keys the ``trial`` metadata record always holds (all values are strings).
METADATA_KEYS: Final = (
    "schema_version",
    "source",
    "plan",
    "plant",
    "controller",
    "E",
    "a",
    "h_hat_s",
    "u_d_deg_s",
    "Km_deg_per_vs",
    "c0_v",
    "c1_v",
    "h_min_s",
    "h_max_s",
    "sample_rate_hz",
    "seed",
    "software_version",
    "started_at",
)
#: Optional keys of ``trial`` that say which plant model made a simulated log (the
#: simulator writes those of its delay model); the report shows them with the plan's
#: ``[plant]`` table.
PLANT_METADATA_KEYS: Final = (
    "delay_model",
    "delay_up_s",
    "delay_down_s",
    "backlash_deg",
    "gap_friction_v",
    "gap_damping_after_up_nms_per_rad",
    "gap_damping_after_down_nms_per_rad",
    "support_stiffness_nm_per_rad",
    "transport_delay_s",
    "transport_delay_down_extra_s",
    "substeps_per_tick",
)
#: Keys of ``trial`` the analysis reads when a log has them (a rig log may not):
#: ``pump_pistons``, the pump's number of pistons (the shaft-order lines of the pump
#: stage); ``control_rate_hz``, the rate the controller ran at (a log sampled below it
#: cannot show its switching: the chattering stage says so).
OPTIONAL_METADATA_KEYS: Final = ("pump_pistons", "control_rate_hz")
PLAN_ATTACHMENT_MEDIA_TYPE: Final = "application/toml"


def design_metadata_key(key: str) -> str:
    """The metadata key of the controller's design value of plant ``key`` (u_d, Km, c0,
    c1): a simulated SMC's log carries ``controller_design_KEY`` (the plan's
    ``controller.design_*``, else the plant's value) beside the plant's own ``KEY``."""
    return f"controller_design_{key}"


def designed_value(metadata: Mapping[str, str], key: str) -> str | None:
    """Plant ``key`` as the controller was designed with: ``controller_design_KEY``, else
    ``KEY`` (a rig's log, whose rig announces its controller's values, or an older one);
    None when neither is there."""
    return metadata.get(design_metadata_key(key), metadata.get(key))


#: The metadata record written when a recording ends (:class:`TrialEnd`).
END_METADATA_NAME: Final = "trial_end"
#: The key of ``trial_end`` in which the CAN source says why the bus recording ended.
CAN_END_REASON_KEY: Final = "can_end_reason"


class EndedBy(enum.StrEnum):
    """How a recording ended: the ``ended_by`` value of its ``trial_end`` record."""

    COMPLETE = "complete"  # the source ran to its end
    SIGINT = "SIGINT"  # Ctrl-C
    SIGTERM = "SIGTERM"
    ERROR = "error"  # the source raised; the file holds what came before
    #: rewritten by ``trial repair`` from a file that had no ``trial_end`` (its recorder
    #: was killed, or a writer that records no ending made it)
    REPAIRED = "repaired"


def _int_or_none(text: str | None) -> int | None:
    try:
        return None if text is None else int(text)
    except ValueError:
        return None


_BOOL_TEXT: Final = {"true": True, "false": False}


@dataclass(frozen=True)
class TrialEnd:
    """The ``trial_end`` metadata record: how a recording ended and what it holds.

    ``ended_by`` (``None``: the record lacks it, or holds a value this version does not
    know, kept in ``extra``); ``ticks``, ``lost_ticks``, ``messages`` the counts;
    ``finished_at`` ISO 8601 UTC; ``error`` the exception that ended it (``ERROR``);
    a file rewritten by ``trial repair`` also has ``repaired_from`` (the source's path),
    ``source_finished`` (whether the source was a finished file) and ``source_damage``
    (what the repair could not read). ``extra`` holds every other key, as written (a
    source's own, e.g. the CAN counters and :data:`CAN_END_REASON_KEY`), so
    ``from_metadata(m).to_metadata() == m`` for every record this project writes.
    """

    ended_by: EndedBy | None
    ticks: int | None = None
    lost_ticks: int | None = None
    messages: int | None = None
    finished_at: str | None = None
    error: str | None = None
    repaired_from: str | None = None
    source_finished: bool | None = None
    source_damage: str | None = None
    extra: Mapping[str, str] = field(default_factory=dict)

    def to_metadata(self) -> dict[str, str]:
        """The record's strings (keys without a value left out)."""
        out: dict[str, str] = dict(self.extra)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra" or value is None:
                continue
            out[f.name] = str(value).lower() if isinstance(value, bool) else str(value)
        return out

    @classmethod
    def from_metadata(cls, record: Mapping[str, str]) -> TrialEnd:
        """Read a ``trial_end`` record; a value that does not parse stays in ``extra``."""
        rest = dict(record)
        known = {f.name for f in fields(cls)} - {"extra"}
        raw = {k: rest.pop(k) for k in known if k in rest}
        ended_by = EndedBy(raw["ended_by"]) if raw.get("ended_by") in set(EndedBy) else None
        end = cls(
            ended_by=ended_by,
            ticks=_int_or_none(raw.get("ticks")),
            lost_ticks=_int_or_none(raw.get("lost_ticks")),
            messages=_int_or_none(raw.get("messages")),
            finished_at=raw.get("finished_at"),
            error=raw.get("error"),
            repaired_from=raw.get("repaired_from"),
            source_finished=_BOOL_TEXT.get(raw.get("source_finished", "")),
            source_damage=raw.get("source_damage"),
        )
        # what did not parse is kept as written
        rest.update({k: v for k, v in raw.items() if getattr(end, k) is None})
        return dataclasses.replace(end, extra=rest)

    @property
    def reason(self) -> str | None:
        """Why it ended, in words a user gets (the error, the bus's reason, else how)."""
        return self.error or self.extra.get(CAN_END_REASON_KEY) or self.ended_by


def log_duration_s(first_ns: int, last_ns: int, sample_rate_hz: float | None) -> float:
    """How long a log lasts, the one definition ``trial record``, ``trial info`` and the
    report share: from its first to its last ``/sprayer/state`` stamp plus one sample
    period (each sample stands for the period it starts), so N ticks at a rate r without
    gaps last N/r s, as the plan's ``duration_s`` does. Without a usable rate (missing,
    not finite, ≤ 0) the period is taken as 0."""
    rate_ok = sample_rate_hz is not None and math.isfinite(sample_rate_hz) and sample_rate_hz > 0
    period_s = 1.0 / sample_rate_hz if rate_ok and sample_rate_hz is not None else 0.0
    return (last_ns - first_ns) * 1e-9 + period_s
