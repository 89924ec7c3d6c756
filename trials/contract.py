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

import math
from typing import Final

import numpy as np

__all__ = [
    "CAN_FRAME_SCHEMA",
    "CDR_HEADER",
    "EVENT_KINDS",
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
    "STATE_DTYPE",
    "STATE_FIELDS",
    "TOPIC_CAN_FRAMES",
    "TOPIC_EVENTS",
    "TOPIC_NOZZLES",
    "TOPIC_PLANT",
    "TOPIC_STATE",
    "UPDATE_METADATA_NAME",
    "log_duration_s",
]

#: Bumped when a change would make an older reader misread a log. Adding a field or a
#: topic does not bump it.
SCHEMA_VERSION: Final = 1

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


def log_duration_s(first_ns: int, last_ns: int, sample_rate_hz: float | None) -> float:
    """How long a log lasts, the one definition ``trial record``, ``trial info`` and the
    report share: from its first to its last ``/sprayer/state`` stamp plus one sample
    period (each sample stands for the period it starts), so N ticks at a rate r without
    gaps last N/r s, as the plan's ``duration_s`` does. Without a usable rate (missing,
    not finite, ≤ 0) the period is taken as 0."""
    rate_ok = sample_rate_hz is not None and math.isfinite(sample_rate_hz) and sample_rate_hz > 0
    period_s = 1.0 / sample_rate_hz if rate_ok and sample_rate_hz is not None else 0.0
    return (last_ns - first_ns) * 1e-9 + period_s
