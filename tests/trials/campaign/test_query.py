"""``trial query`` (DuckDB over the store) and ``trial campaign`` (groups, median / p90,
check counts, robust-z outliers) on a store built by ``trial batch`` from real logs."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tests.support import simulated as C
from tests.support.cli import invoke
from trials.campaign import Store
from trials.campaign._rows import LogRows
from trials.campaign.summary import summarise
from trials.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("query")
    C.campaign(root / "logs")
    code, _out, err = (
        runner.invoke(
            app, ["batch", str(root / "logs"), "--store", str(root / "store"), "--workers", "1"]
        ).exit_code,
        "",
        "",
    )
    assert code == 0, err
    return root / "store"


def test_the_store_is_plain_parquet(store: Path) -> None:
    runs = pd.read_parquet(store / "runs.parquet")
    assert len(runs) == 6
    con = duckdb.connect()
    ((n,),) = con.execute(f"SELECT count(*) FROM '{store / 'steps.parquet'}'").fetchall()
    assert n == int(runs["step_count"].sum())


def test_query_prints_a_table_csv_and_json(store: Path) -> None:
    sql = "SELECT path, status, settling_time_s FROM runs ORDER BY path"
    code, out, err = invoke("query", str(store), sql)
    assert code == 0, err
    assert "e7.mcap" in out and "6 rows" in out
    code, out, _err = invoke("query", str(store), sql, "--json")
    records = json.loads(out)
    expected = pq.read_table(store / "runs.parquet").sort_by("path")
    assert [r["path"] for r in records] == expected.column("path").to_pylist()
    assert [r["settling_time_s"] for r in records] == expected.column("settling_time_s").to_pylist()
    code, out, _err = invoke("query", str(store), sql, "--csv")
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["path", "status", "settling_time_s"] and len(rows) == 7
    assert [r[1] for r in rows[1:]].count("error") == 3


def test_a_wide_query_folds_its_cells_instead_of_cutting_them(store: Path) -> None:
    """Many columns on a 160-column table: every path was cut to the same "/tmp/…";
    folded, the path column's pieces read back as the paths, in order."""
    metrics = "settling_time_s, overshoot_pct, loop_delay_s, ripple_pp_bar, checks_passed"
    sql = f"SELECT path, status, error, plan, controller, {metrics} FROM runs ORDER BY path"
    code, out, err = invoke("query", str(store), sql)
    assert code == 0, err
    assert "…" not in out
    body = [line for line in out.splitlines() if "│" in line]
    pieces = "".join(line.split("│")[0].strip() for line in body)
    paths = pq.read_table(store / "runs.parquet").sort_by("path").column("path").to_pylist()
    assert pieces == "".join(paths)
    assert out.rstrip().endswith("6 rows")
    code, out, err = invoke("query", str(store), "SELECT count(*) AS n FROM runs")
    assert code == 0 and out.rstrip().endswith("1 row"), out


def test_views_join(store: Path) -> None:
    sql = (
        "SELECT r.path, count(*) AS n FROM runs r JOIN checks c USING (path, content_hash) "
        "GROUP BY r.path ORDER BY r.path"
    )
    code, out, _err = invoke("query", str(store), sql, "--json")
    assert code == 0
    runs = {r["path"]: r for r in pq.read_table(store / "runs.parquet").to_pylist()}
    for rec in json.loads(out):
        r = runs[rec["path"]]
        assert (
            rec["n"]
            == r["checks_passed"] + r["checks_warned"] + r["checks_failed"] + r["checks_skipped"]
        )


@pytest.mark.parametrize(
    ("sql", "words"),
    [
        ("SELEKT 1", "syntax error"),
        ("SELECT * FROM nope", "nope does not exist"),
        ("SELECT no_such_column FROM runs", "no_such_column"),
    ],
)
def test_a_bad_query_is_one_line(store: Path, sql: str, words: str) -> None:
    code, out, err = invoke("query", str(store), sql)
    assert code == 2 and out == ""
    assert words in err and len(err.strip().splitlines()) == 1


def test_query_needs_a_store(store: Path, tmp_path: Path) -> None:
    code, _out, err = invoke("query", str(tmp_path / "none"), "SELECT 1")
    assert code == 2 and "no campaign store" in err
    code, _out, err = invoke("query", str(store), "SELECT 1", "--csv", "--json")
    assert code == 2 and "not both" in err


@pytest.mark.parametrize("table", ["runs", "steps", "checks"])
def test_a_damaged_table_is_one_line(store: Path, tmp_path: Path, table: str) -> None:
    """A table cut short (a copy that stopped, a disk error): DuckDB's refusal to make
    its view was a traceback."""
    damaged = tmp_path / "store"
    shutil.copytree(store, damaged)
    data = (damaged / f"{table}.parquet").read_bytes()
    (damaged / f"{table}.parquet").write_bytes(data[: len(data) // 2])
    code, _out, err = invoke("query", str(damaged), "SELECT count(*) FROM runs")
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{table}.parquet: unreadable table" in err


def test_an_empty_store_has_empty_tables(tmp_path: Path) -> None:
    Store.open(tmp_path / "s", create=True)
    code, out, err = invoke(
        "query", str(tmp_path / "s"), "SELECT count(*) AS n FROM steps", "--json"
    )
    assert code == 0, err
    assert json.loads(out) == [{"n": 0}]
    code, out, _err = invoke("campaign", str(tmp_path / "s"), "--json")
    assert code == 0 and json.loads(out)["runs"] == 0


def test_campaign_groups_and_statistics(store: Path) -> None:
    code, out, err = invoke("campaign", str(store), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc == json.loads(json.dumps(summarise(Store.open(store)).to_dict()))
    assert doc["runs"] == 6 and doc["errors"] == 3
    runs = pq.read_table(store / "runs.parquet").to_pandas()
    ok = runs[runs["status"] == "ok"]
    by_key = {(g["key"]["plan"], g["key"]["pump_rpm"]): g for g in doc["groups"]}
    fast = by_key[("paper-fig2", 690.0)]
    assert fast["runs"] == 2  # E = 5 and E = 7 (gains are not a grouping key)
    mine = ok[ok["pump_rpm"] == 690.0]
    settling = {m["metric"]: m for m in fast["metrics"]}["settling_time_s"]
    assert settling["median"] == pytest.approx(float(np.median(mine["settling_time_s"])))
    assert settling["p90"] == pytest.approx(float(np.percentile(mine["settling_time_s"], 90)))
    assert fast["checks_failed"] == int(mine["checks_failed"].sum())
    assert by_key[(None, None)]["errors"] == 3
    code, out, _err = invoke("campaign", str(store))
    assert code == 0 and "paper-fig2" in out and "no outliers" in out


def _synthetic_store(root: Path, store: Path, settling_s: list[float]) -> Path:
    """A store of len(settling_s) runs: copies of a real run row with other settling
    times (and paths)."""
    real = Store.open(store).read("runs").to_pylist()
    template = next(r for r in real if r["status"] == "ok")
    rows = []
    for i, value in enumerate(settling_s):
        run = {**template, "path": f"/field/run{i:03d}.mcap", "settling_time_s": value}
        rows.append(LogRows(run, [], []))
    out = Store.open(root / "synthetic", create=True)
    out.write_fragment(rows)
    out.compact()
    return out.root


def test_outliers_by_robust_z(store: Path, tmp_path: Path) -> None:
    values = [1.00, 1.02, 0.98, 1.01, 0.99, 1.03, 0.97, 1.00, 2.50]
    synthetic = _synthetic_store(tmp_path, store, values)
    code, out, _err = invoke("campaign", str(synthetic), "--json")
    assert code == 0
    (group,) = json.loads(out)["groups"]
    found = [(o["path"], o["metric"]) for o in group["outliers"]]
    assert found == [("/field/run008.mcap", "settling_time_s")]
    x = np.array(values)
    mad = np.median(np.abs(x - np.median(x)))
    assert group["outliers"][0]["robust_z"] == pytest.approx(0.6745 * (2.5 - 1.0) / mad)
    code, out, _err = invoke("campaign", str(synthetic))
    assert "Outliers" in out and "run008" in out


def test_no_outlier_where_the_mad_is_zero(store: Path, tmp_path: Path) -> None:
    synthetic = _synthetic_store(tmp_path, store, [1.0, 1.0, 1.0, 1.0, 5.0])
    (group,) = summarise(Store.open(synthetic)).groups
    assert group.outliers == ()
