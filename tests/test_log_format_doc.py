"""docs/log-format.md and trials/contract.py say the same thing."""

from __future__ import annotations

import dataclasses
import re

import pytest

from recorder._records import MSG_HEAD_BYTES, FixedLayout
from tests.support.paths import DOCS
from trials.contract import (
    END_METADATA_NAME,
    EVENT_KINDS,
    METADATA_KEYS,
    MSGDEF,
    NOT_ALWAYS_LOGGED,
    NOZZLE_DTYPE,
    OPTIONAL_METADATA_KEYS,
    PLAN_ATTACHMENT_MEDIA_TYPE,
    PLANT_DTYPE,
    SCHEMA_VERSION,
    STATE_DTYPE,
    TOPICS,
    EndedBy,
    TrialEnd,
)

DOC = (DOCS / "log-format.md").read_text(encoding="utf-8")
SEPARATOR = "\n" + "=" * 80 + "\n"


def blocks() -> list[str]:
    return re.findall(r"```ros2msg\n(.*?)```", DOC, flags=re.S)


def table_rows(header_start: str) -> list[list[str]]:
    """The rows of the markdown table whose header row starts with ``header_start``."""
    lines = DOC.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(header_start))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def test_title_states_the_schema_version() -> None:
    assert DOC.splitlines()[0] == f"# The trial log format (schema version {SCHEMA_VERSION})"


def test_every_message_definition_is_the_contract_s() -> None:
    own = {text.split(SEPARATOR)[0] for text in MSGDEF.values()}
    found = blocks()
    dependency = [b for b in found if b.startswith("=")]
    assert set(found) - set(dependency) == own
    (dep,) = dependency
    for text in MSGDEF.values():
        assert text.endswith("\n" + dep)


def test_topic_table_names_every_topic_and_schema() -> None:
    rows = {r[0].strip("`"): r[1].strip("`") for r in table_rows("| topic | schema")}
    assert rows == {t.name: t.schema for t in TOPICS}


def test_metadata_table_lists_every_key_in_order() -> None:
    keys = [r[0].strip("`") for r in table_rows("| key | meaning")]
    assert tuple(keys) == METADATA_KEYS
    assert f"`{PLAN_ATTACHMENT_MEDIA_TYPE}`" in DOC


def test_optional_metadata_table_lists_every_optional_key() -> None:
    keys = [r[0].strip("`") for r in table_rows("| optional key | meaning")]
    assert tuple(keys) == OPTIONAL_METADATA_KEYS


def test_end_metadata_is_documented() -> None:
    assert f"metadata record named `{END_METADATA_NAME}`" in DOC
    for key in dataclasses.fields(TrialEnd):
        if key.name != "extra":
            assert f"`{key.name}`" in DOC
    for how in EndedBy:
        assert f"`{how.value}`" in DOC


def test_event_kinds_are_listed() -> None:
    line = re.search(r"Known kinds: (.*?)\.\n", DOC, flags=re.S)
    assert line is not None
    kinds = [k.strip().strip("`") for k in line.group(1).replace("\n", " ").split(",")]
    assert tuple(kinds) == EVENT_KINDS


@pytest.mark.parametrize(
    ("message", "dtype"),
    [("ControllerState", STATE_DTYPE), ("PlantTruth", PLANT_DTYPE), ("NozzleState", NOZZLE_DTYPE)],
)
def test_byte_offsets_are_the_writer_s(message: str, dtype: object) -> None:
    rows = {r[0]: r for r in table_rows("| message | size | offsets")}
    _, size, offsets = rows[message]
    layout = FixedLayout(dtype, channel_id=1)  # type: ignore[arg-type]
    fields = layout.dtype.fields
    assert fields is not None
    assert int(size) == layout.itemsize - MSG_HEAD_BYTES
    documented = dict(item.rsplit(" ", 1) for item in offsets.split(", "))
    actual = {
        name: str(fields[name][1] - MSG_HEAD_BYTES)
        for name in layout.dtype.names or ()
        if fields[name][1] >= MSG_HEAD_BYTES + 4
    }
    assert documented == actual


def test_the_fields_not_always_logged_are_named() -> None:
    line = re.search(
        r"Not always logged \(`trials.contract.NOT_ALWAYS_LOGGED`\): (.*?)\. ", DOC, re.S
    )
    assert line is not None
    named = {
        topic: tuple(re.findall(r"`(\w+)`", part))
        for topic, part in re.findall(r"`(/sprayer/\w+)` ([^;]*)", line.group(1))
    }
    assert named == NOT_ALWAYS_LOGGED
