"""``trial export`` and ``pipeline.export``: a log's time series as CSV or Parquet, values
equal to the loader's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from pipeline.export import log_table
from pipeline.loader import load
from tests.support import written_logs as L
from tests.support.cli import invoke
from trials.contract import PLANT_FIELDS, STATE_FIELDS


def _assert_equals_loader(table_cols: dict[str, np.ndarray], path: Path) -> None:
    log = load(path)
    state_rows = ~np.isnan(np.asarray(table_cols["tick"], dtype=np.float64))
    np.testing.assert_array_equal(table_cols["time_ns"][state_rows], log.state.time_ns)
    np.testing.assert_array_equal(
        table_cols["time_s"][state_rows], (log.state.time_ns - log.start_ns) * 1e-9
    )
    for name in STATE_FIELDS:
        np.testing.assert_array_equal(table_cols[name][state_rows], log.state[name])
    assert log.plant is not None
    for name in PLANT_FIELDS:
        np.testing.assert_array_equal(table_cols[f"plant.{name}"][state_rows], log.plant[name])


def test_parquet_equals_the_loader_and_keeps_the_metadata(short_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.parquet"
    code, _out, err = invoke("export", str(short_log), "--format", "parquet", "-o", str(out))
    assert code == 0, err
    assert "wrote" in err
    table = pq.read_table(out)
    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    _assert_equals_loader(cols, short_log)
    log = load(short_log)
    assert table.num_rows == len(log.state)  # state and plant share their times
    assert table.schema.field("time_ns").type == "int64"
    assert table.schema.field("tick").type == "int64"
    meta = table.schema.metadata
    assert json.loads(meta[b"trial"]) == dict(log.metadata)
    assert meta[b"trial.plan"].decode() == log.plan_text
    assert json.loads(meta[b"trial.topics"])[0] == "/sprayer/state"
    # sparse topics: each nozzle change and event sits on its own time, once
    assert log.nozzles is not None
    mask = table.column("nozzles.open_mask").drop_null().to_numpy()
    np.testing.assert_array_equal(mask, log.nozzles["open_mask"])
    kinds = table.column("events.kind").drop_null().to_pylist()
    assert kinds == [e.kind for e in log.events]


def test_csv_equals_the_loader(short_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    code, _out, err = invoke("export", str(short_log), "--format", "csv", "-o", str(out))
    assert code == 0, err
    table = pacsv.read_csv(out)
    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    _assert_equals_loader(cols, short_log)  # floats round-trip exactly through the text


def test_topics_select_and_csv_to_stdout(short_log: Path) -> None:
    code, out, err = invoke(
        "export", str(short_log), "--format", "csv", "-o", "-", "--topics", "/sprayer/state"
    )
    assert code == 0, err
    header = out.splitlines()[0].replace('"', "").split(",")
    assert header == ["time_s", "time_ns", *STATE_FIELDS]
    assert len(out.splitlines()) == 1 + len(load(short_log).state)


def test_default_output_next_to_the_log_and_no_overwrite(short_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "copy.mcap"
    log.write_bytes(short_log.read_bytes())
    assert invoke("export", str(log))[0] == 0
    target = tmp_path / "copy.parquet"
    assert target.exists()
    before = target.read_bytes()
    code, _out, err = invoke("export", str(log))
    assert code == 2 and "exists" in err and "--force" in err
    assert target.read_bytes() == before
    assert invoke("export", str(log), "--force")[0] == 0
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_unfinished_log_exports_what_it_holds(tmp_path: Path) -> None:
    path = L.write_unfinished(tmp_path / "killed.mcap", L.Truth(duration_s=5.0), keep_blocks=20)
    out = tmp_path / "killed.parquet"
    assert invoke("export", str(path), "-o", str(out))[0] == 0
    assert pq.read_table(out).num_rows == len(load(path).state)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--format", "xlsx"], "csv or parquet"),
        (["--topics", "/no/such"], "no topic /no/such"),
        (["--format", "parquet", "-o", "-"], "stdout"),
    ],
)
def test_bad_options_are_one_line(
    short_log: Path, tmp_path: Path, args: list[str], words: str
) -> None:
    extra = [] if "-o" in args else ["-o", str(tmp_path / "x.out")]
    code, _out, err = invoke("export", str(short_log), *args, *extra)
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n"])
def test_foreign_files_are_one_line(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    code, _out, err = invoke("export", str(bad), "-o", str(tmp_path / "bad.parquet"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad.parquet").exists()


def test_two_messages_at_one_time_stay_two_rows(tmp_path: Path) -> None:
    from pipeline.export import _ranks

    t = np.array([5, 3, 5, 7, 5], dtype=np.int64)
    assert _ranks(t).tolist() == [0, 0, 1, 0, 2]
    path = L.write(tmp_path / "ok.mcap", L.Truth(duration_s=1.0))
    assert log_table(path).table.num_rows == len(load(path).state)


def test_can_frames_export_with_their_bytes(tmp_path: Path) -> None:
    from pipeline.loader import load_topic

    path = L.write(tmp_path / "can.mcap", L.Truth(duration_s=1.0), frames=True)
    frames = load_topic(path, "/can/frames")
    table = log_table(path, topics=["/sprayer/state", "/can/frames"]).table
    data = [v for v in table.column("frames.data").to_pylist() if v is not None]
    assert data == list(frames["data"]) and data
    out = tmp_path / "can.csv"
    code, _out, err = invoke(
        "export", str(path), "--format", "csv", "-o", str(out), "--topics", "/can/frames"
    )
    assert code == 0, err
    text = pacsv.read_csv(out).column("frames.data").to_pylist()  # text, not numbers
    assert text == [bytes(d).hex(" ") for d in frames["data"]]
