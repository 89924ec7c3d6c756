"""``trial sweep`` and ``trial stability`` end to end on the real simulator: the same rows
from one worker, two workers and a LocalCluster; resume after an interrupt; error rows;
the bad-input cases (one line, exit 2, the store unchanged); the Theorem 2 boundary on a
coarse grid of two delays."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.support.cli import invoke
from tests.support.simulated import SMALL_SWEEP

#: When and how long: the only columns that differ between two runs of one sweep.
_WHEN = ("analysed_at", "analysis_s", "simulation_s")
_SMALL = list(SMALL_SWEEP)


def rows(store: Path) -> list[dict[str, object]]:
    table = pq.read_table(store / "points.parquet")
    return table.drop_columns(list(_WHEN)).to_pylist()


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = tmp_path_factory.mktemp("sweep") / "one"
    code, _out, err = invoke("sweep", *_SMALL, "--store", str(store), "--workers", "1")
    assert code == 0, err
    assert "4 points, 4 simulated, 0 unchanged, 0 errors" in err
    return store


def test_points_have_a_column_per_swept_key_and_the_runs_metrics(one_worker: Path) -> None:
    table = pq.read_table(one_worker / "points.parquet")
    names = table.column_names
    for column in ("point", "plant.delay_up_s", "plant.delay_down_s", "controller.E", "seed"):
        assert column in names
    for column in ("status", "settling_time_s", "overshoot_pct", "limit_cycle", "checks_failed"):
        assert column in names
    got = table.select(["plant.delay_up_s", "plant.delay_down_s", "controller.E"]).to_pylist()
    assert [tuple(r.values()) for r in got] == [
        (0.1, 0.1, 6.0),
        (0.1, 0.1, 17.5),
        (0.2, 0.2, 6.0),
        (0.2, 0.2, 17.5),
    ]
    assert set(table.column("status").to_pylist()) == {"ok"}
    assert table.column("E").to_pylist() == [6.0, 17.5, 6.0, 17.5]  # the metadata's gain
    manifest = json.loads((one_worker / "store.json").read_text())
    assert manifest["format"] == "trial-sweep-store"
    assert manifest["plan"] == "theorem2"


def test_two_workers_give_the_rows_of_one(one_worker: Path, tmp_path: Path) -> None:
    code, _out, err = invoke("sweep", *_SMALL, "--store", str(tmp_path / "two"), "--workers", "2")
    assert code == 0, err
    assert rows(tmp_path / "two") == rows(one_worker)


def test_a_local_cluster_gives_the_rows_of_one_worker(one_worker: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", host="127.0.0.1"
    ) as cluster:
        code, _out, err = invoke(
            "sweep", *_SMALL, "--store", str(tmp_path / "dask"), "--dask", cluster.scheduler_address
        )
    assert code == 0, err
    assert rows(tmp_path / "dask") == rows(one_worker)


def test_a_grown_grid_runs_only_the_new_points(one_worker: Path, tmp_path: Path) -> None:
    store = tmp_path / "grown"
    shutil.copytree(one_worker, store)
    grown = [*_SMALL[:-1], "controller.E=6,9,17.5"]
    code, _out, err = invoke("sweep", *grown, "--store", str(store), "--workers", "1")
    assert code == 0, err
    assert "6 points, 2 simulated, 4 unchanged" in err
    assert len(rows(store)) == 6


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_keeps_what_is_done_and_the_next_sweep_resumes(
    tmp_path: Path, signum: int
) -> None:
    store = tmp_path / "store"
    grid = ["--grid", "controller.E=3,4,5,6,7,8,9,10"]
    args = ["theorem2", "--set", "duration_s=4", *grid, "--store", str(store)]
    cmd = [sys.executable, "-m", "trials", "sweep", *args, "--workers", "1", "--flush-every", "1"]
    # a child of a background shell may start with SIGINT ignored: restore the default
    proc = subprocess.Popen(
        cmd,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ.copy(),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 180
    while not list((store / "fragments").glob("*.points.parquet")) and proc.poll() is None:
        assert time.monotonic() < deadline, "no fragment written"
        time.sleep(0.02)
    proc.send_signal(signum)
    _out, err = proc.communicate(timeout=180)
    assert proc.returncode == 128 + signum, err  # 130 Ctrl-C, 143 SIGTERM
    assert "interrupted" in err and "Traceback" not in err
    done = pq.read_table(store / "points.parquet").num_rows
    assert 1 <= done < 8
    code, _out, err = invoke("sweep", *args, "--workers", "1")
    assert code == 0, err
    assert f"8 points, {8 - done} simulated, {done} unchanged" in err
    assert pq.read_table(store / "points.parquet").num_rows == 8


def test_a_point_that_fails_is_a_row_with_its_error(tmp_path: Path) -> None:
    store = tmp_path / "s"
    args = ["theorem2", "--set", "duration_s=2", "--grid", "controller.E=5,-1"]
    code, _out, err = invoke("sweep", *args, "--store", str(store), "--workers", "1")
    assert code == 0, err
    assert "1 errors" in err
    by_e = {r["controller.E"]: r for r in pq.read_table(store / "points.parquet").to_pylist()}
    assert by_e[5.0]["status"] == "ok" and by_e[5.0]["error"] is None
    assert by_e[-1.0]["status"] == "error"
    assert "controller.E" in by_e[-1.0]["error"] and by_e[-1.0]["settling_time_s"] is None


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--grid", "controller.Ex=1,2"], "controller.Ex is not a key"),
        (["--grid", "plant.c9=1,2"], "unknown key plant.c9"),
        (["--grid", "controller.E=1:30:0"], "empty range"),
        (["--grid", "controller.E=1:x:3"], "is not a number"),
        (["--grid", "controller.E=1:2:1001", "--grid", "controller.a=1:2:1000"], "give --yes"),
        (["--random", "plant.c0_v=0.8:1.2"], "--random needs --samples"),
        (["--grid", "controller.E=5", "--workers", "0"], "--workers 0"),
        (["--grid", "controller.E=5", "--stages", "delay,bogus"], "no stage 'bogus'"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_the_store_unchanged(
    one_worker: Path, tmp_path: Path, extra: list[str], words: str
) -> None:
    store = tmp_path / "s"
    shutil.copytree(one_worker, store)
    before = _snapshot(store)
    code, _out, err = invoke("sweep", "theorem2", *extra, "--store", str(store))
    assert code == 2, err
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert _snapshot(store) == before


def test_a_store_of_another_kind_is_refused_both_ways(one_worker: Path, tmp_path: Path) -> None:
    campaign = tmp_path / "campaign"
    campaign.mkdir()
    (campaign / "store.json").write_text('{"format": "trial-campaign-store", "schema_version": 1}')
    before = _snapshot(campaign)
    code, _out, err = invoke("sweep", *_SMALL, "--store", str(campaign))
    assert code == 2 and "a campaign store, not a sweep store" in err, err
    assert _snapshot(campaign) == before
    sweep_store = tmp_path / "sweep"
    shutil.copytree(one_worker, sweep_store)
    before = _snapshot(sweep_store)
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "x.mcap").write_bytes(b"")
    code, _out, err = invoke("batch", str(logs), "--store", str(sweep_store))
    assert code == 2 and "a sweep store, not a campaign store" in err, err
    code, _out, err = invoke("sweep", *_SMALL[:-2], "--store", str(sweep_store))
    assert code == 2 and "holds a sweep of axes" in err, err
    assert _snapshot(sweep_store) == before


def test_stability_finds_the_theorem2_boundary_on_a_coarse_grid(tmp_path: Path) -> None:
    store = tmp_path / "map"
    args = ["theorem2", "--set", "duration_s=20", "--store", str(store), "--workers", "2"]
    grid = ["--grid", "plant.delay_up_s,plant.delay_down_s=0.1,0.2"]
    grid += ["--grid", "controller.E=6,9,12,17.5"]
    code, _out, err = invoke("sweep", *args, *grid)
    assert code == 0, err
    out_png, out_json = tmp_path / "map.png", tmp_path / "map.json"
    code, out, err = invoke(
        "stability",
        str(store),
        "--x",
        "plant.delay_up_s",
        "--y",
        "controller.E",
        "-o",
        str(out_png),
        "--json",
        str(out_json),
    )
    assert code == 0, err
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(out_json.read_text())
    assert doc["x"] == "plant.delay_up_s" and doc["y"] == "controller.E"
    assert doc["boundary"] == [
        {"x": 0.1, "y_max_stable": 12.0, "y_min_unstable": 17.5},
        {"x": 0.2, "y_max_stable": 6.0, "y_min_unstable": 9.0},
    ]
    for row in doc["boundary"]:  # Theorem 2's bound lies inside the bracket the grid gives
        assert row["y_max_stable"] < math.pi / (2 * row["x"]) < row["y_min_unstable"]
    assert "17.5" in out and "π/(2x)" in out  # the bound applies: x is a delay, y E
    code, _out, err = invoke(
        "stability",
        str(store),
        "--x",
        "plant.delay_up_s",
        "--y",
        "controller.E",
        "-o",
        str(out_png),
    )
    assert code == 2 and "exists; give --force" in err
    code, _out, err = invoke(
        "stability", str(store), "--x", "controller.a", "--y", "controller.E", "-o", "x.png"
    )
    assert code == 2 and "not a swept key" in err and len(err.strip().splitlines()) == 1


def test_keep_logs_writes_each_point_as_trial_record_would(tmp_path: Path) -> None:
    from pipeline.analyse import analyse_file

    store = tmp_path / "s"
    args = ["theorem2", "--set", "duration_s=4", "--grid", "controller.E=5"]
    code, _out, err = invoke("sweep", *args, "--store", str(store), "--workers", "1", "--keep-logs")
    assert code == 0, err
    (row,) = pq.read_table(store / "points.parquet").to_pylist()
    (log,) = (store / "logs").glob("*.mcap")
    assert log.name == f"{row['point']}.mcap"
    _log, report = analyse_file(log, workers=1)
    doc = report.to_dict()
    assert doc["metadata"]["E"] == "5" and doc["log"]["ticks"] == row["ticks"] == 4000
    assert doc["steps"][0]["settling_time_s"] == row["settling_time_s"]
