"""The ros2msg parser and CDR decoder against mcap-ros2-support's encoder, on a schema
with every construct: nested messages, fixed arrays, sequences, bounded types, strings,
string arrays, arrays of messages, constants and defaults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline._ros2msg import fixed_dtype, leaf_names, parse_schema
from pipeline.loader import load_topic
from trials.errors import LogFormatError

SCHEMA = """\
# a comment line
std_msgs/Header header
uint8 LEVEL=4
int16 small -3
float32[3] xyz
float64[] values
uint8[] blob
string<=8 tag
string[] names
bool[2] flags
test_msgs/Point[] points
Point[2] corners
int64 last
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: test_msgs/Point
float64 x
int8 k
"""


def _messages() -> list[dict]:
    out = []
    for i in range(25):
        out.append(
            {
                "header": {"stamp": {"sec": i, "nanosec": 7 * i}, "frame_id": "f" * (i % 4)},
                "small": -i,
                "xyz": [i + 0.5, -1.0, 2.0],
                "values": [float(j) / 3 for j in range(i % 5)],
                "blob": bytes(range(i % 7)),
                "tag": "t" * (i % 9 if i % 9 <= 8 else 8),
                "names": ["a", "bc"][: i % 3],
                "flags": [bool(i % 2), True],
                "points": [{"x": j * 1.5, "k": -j} for j in range(i % 3)],
                "corners": [{"x": 1.0, "k": 1}, {"x": -2.0, "k": i % 100}],
                "last": 2**40 + i,
            }
        )
    return out


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mcap_ros2.writer import Writer

    path = tmp_path_factory.mktemp("schema") / "all.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("test_msgs/msg/Everything", SCHEMA)
        for i, m in enumerate(_messages()):
            w.write_message("/everything", schema, m, log_time=1000 + i, publish_time=1000 + i)
        w.finish()
    return path


@pytest.mark.parametrize("fast", [True, False])
def test_every_construct_decodes_like_the_encoder_wrote_it(log: Path, fast: bool) -> None:
    s = load_topic(log, "/everything", fast=fast)
    msgs = _messages()
    assert s.time_ns.tolist() == [1000 + i for i in range(25)]
    assert s["header.stamp.sec"].tolist() == [m["header"]["stamp"]["sec"] for m in msgs]
    assert s["header.frame_id"].tolist() == [m["header"]["frame_id"] for m in msgs]
    assert s["small"].dtype == np.int16 and s["small"].tolist() == [-i for i in range(25)]
    np.testing.assert_array_equal(s["xyz"], np.array([m["xyz"] for m in msgs], np.float32))
    for got, m in zip(s["values"], msgs, strict=True):
        np.testing.assert_array_equal(got, m["values"])
    assert list(s["blob"]) == [m["blob"] for m in msgs]
    assert list(s["tag"]) == [m["tag"] for m in msgs]
    assert [list(v) for v in s["names"]] == [m["names"] for m in msgs]
    np.testing.assert_array_equal(s["flags"], np.array([m["flags"] for m in msgs]))
    assert list(s["points"]) == [m["points"] for m in msgs]
    assert list(s["corners"]) == [m["corners"] for m in msgs]
    assert s["last"].dtype == np.int64 and s["last"].tolist() == [m["last"] for m in msgs]


def test_parser_names_leaves_and_fixed_layouts() -> None:
    msg = parse_schema("test_msgs/msg/Everything", SCHEMA)
    assert leaf_names(msg)[:3] == ["header.stamp.sec", "header.stamp.nanosec", "header.frame_id"]
    assert "LEVEL" not in leaf_names(msg)  # a constant is not on the wire
    assert fixed_dtype(msg) is None  # strings and sequences: general path
    point = parse_schema("test_msgs/Point", "float64 x\nint8 k\nuint16 m\nfloat32 f\n")
    dt = fixed_dtype(point)
    assert dt is not None
    assert [dt.fields[n][1] for n in dt.names] == [0, 8, 10, 12]  # CDR alignment
    assert dt.itemsize == 16


def test_schema_errors_are_log_format_errors() -> None:
    with pytest.raises(LogFormatError, match="has type 'Missing', not defined"):
        parse_schema("a/B", "Missing thing\n")
    with pytest.raises(LogFormatError, match="cannot read the type"):
        parse_schema("a/B", "float64[x bad\n")
