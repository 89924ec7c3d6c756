"""A log's topics go to Rerun in bounded, time-sliced batches: the .rrd holds the same."""

from __future__ import annotations

import math
from pathlib import Path

import pyarrow as pa
import pytest

from pipeline.loader import load
from pipeline.viewer import _send, show_runs
from tests.support.rrd import Recording
from tests.support.simulated import record_short

#: Rerun's own per-row bookkeeping: a row id and the wall clock at rr.log (differ run to run).
BOOKKEEPING = {"rerun.controls.RowId", "log_time", "log_tick"}


def _content(rec: Recording) -> dict[str, dict[str, list[object]]]:
    """Every temporal entity's columns (times and components, in row order)."""
    out: dict[str, dict[str, list[object]]] = {}
    for entity, batches in rec.temporal.items():
        names = sorted({n for b in batches for n in b.schema.names} - BOOKKEEPING)
        out[entity] = {
            n: pa.chunked_array([b.column(n) for b in batches]).to_pylist() for n in names
        }
    return out


def test_a_log_sent_in_several_batches_reads_back_as_one_send(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = load(record_short(tmp_path / "run.mcap", duration_s=2.5))
    rows = len(log.state)
    assert rows > 2000 and log.plant is not None and len(log.plant) == rows

    monkeypatch.setattr(_send, "BATCH_ROWS", 10 * rows)  # today's single send a topic
    show_runs([(log, None)], rrd=tmp_path / "one.rrd")
    monkeypatch.setattr(_send, "BATCH_ROWS", 300)
    show_runs([(log, None)], rrd=tmp_path / "sliced.rrd")

    one, sliced = Recording(tmp_path / "one.rrd"), Recording(tmp_path / "sliced.rrd")
    for entity in ("/sprayer/state", "/sprayer/plant"):
        assert [b.num_rows for b in one.temporal[entity]] == [rows]
        sizes = [b.num_rows for b in sliced.temporal[entity]]
        assert len(sizes) == math.ceil(rows / 300) and max(sizes) == 300 and sum(sizes) == rows
    assert _content(sliced) == _content(one)
    assert len(_content(one)["/sprayer/state"]) > 4  # two times and the fields
