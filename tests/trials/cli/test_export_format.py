"""``trial export`` without ``--format``: the format follows the output's name, so that
``-o run.csv`` is a CSV file (it was Parquet under a .csv name) and ``-o -`` CSV on stdout."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.loader import load
from tests.support import simulated as C
from tests.support.cli import invoke


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return C.record_short(tmp_path_factory.mktemp("export") / "run.mcap", duration_s=3.0)


def test_a_csv_name_is_a_csv_file(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    code, _out, err = invoke("export", str(log), "-o", str(out))
    assert code == 0, err
    rows = list(csv.reader(io.StringIO(out.read_text(encoding="utf-8"))))
    assert rows[0][:3] == ["time_s", "time_ns", "tick"]
    assert len(rows) - 1 == len(load(log).state)


def test_stdout_is_csv(log: Path) -> None:
    code, out, err = invoke("export", str(log), "-o", "-", "--topics", "/sprayer/state")
    assert code == 0, err
    assert out.splitlines()[0].startswith('"time_s","time_ns","tick"')


def test_any_other_name_is_parquet_and_format_wins(log: Path, tmp_path: Path) -> None:
    code, _out, err = invoke("export", str(log), "-o", str(tmp_path / "run.table"))
    assert code == 0, err
    assert pq.read_table(tmp_path / "run.table").num_rows == len(load(log).state)
    out = tmp_path / "explicit.csv"
    code, _out, err = invoke("export", str(log), "--format", "parquet", "-o", str(out))
    assert code == 0, err
    assert pq.read_table(out).num_rows == len(load(log).state)
    code, _out, err = invoke("export", str(log), "-o", "-", "--format", "parquet")
    assert code == 2 and "stdout" in err
