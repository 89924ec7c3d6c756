"""``trial robustness`` on a small real sweep: the theorem2 plant at h = 0.1 s with E
drawn over 4..28 (its boundary π/(2h) = 15.7 lies inside) and a pressure noise that
does not decide stability: E must rank first, with a negative ρ."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from trials.campaign.robustness import robustness
from trials.campaign.stability import verdict
from trials.campaign.sweep import open_sweep_store
from trials.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("robust") / "s"
    args = ["sweep", "theorem2", "--set", "duration_s=5"]
    args += ["--set", "plant.delay_up_s=0.1", "--set", "plant.delay_down_s=0.1"]
    args += ["--random", "controller.E=4:28", "--random", "noise.pressure_sd_bar=0:0.002"]
    args += ["--samples", "12", "--store", str(root), "--workers", "1"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.stderr
    return root


def test_the_gain_that_crosses_the_boundary_ranks_first(store: Path) -> None:
    r = robustness(open_sweep_store(store))
    rows = pq.read_table(store / "points.parquet").to_pylist()
    stable = [row for row in rows if verdict(row).settles]
    assert r.points == len(rows) == 12 and r.errors == 0
    assert r.settled == len(stable) and 0 < r.settled < 12
    assert [s.key for s in r.sensitivity] == ["controller.E", "noise.pressure_sd_bar"]
    top = r.sensitivity[0]
    assert top.rho_settled is not None and top.rho_settled < -0.5
    assert all(row["controller.E"] < math.pi / (2 * 0.1) * 1.05 for row in stable)
    times = sorted(row["settling_time_max_s"] for row in stable)
    assert r.settling_time_s.count == len(times) and r.settling_time_s.median is not None
    assert times[0] <= r.settling_time_s.median <= r.settling_time_s.p90 <= times[-1]


def test_the_command_prints_the_table_and_writes_json(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    result = runner.invoke(app, ["robustness", str(store), "--json", str(out)])
    assert result.exit_code == 0, result.stderr
    assert result.stdout.splitlines()[4].startswith("controller.E")
    doc = json.loads(out.read_text())
    assert doc["points"] == 12 and doc["sensitivity"][0]["key"] == "controller.E"
    assert doc["fraction_settled"] == doc["settled"] / 12
    again = runner.invoke(app, ["robustness", str(store), "--json", str(out)])
    assert again.exit_code == 2 and "--force" in again.stderr
    assert json.loads(out.read_text()) == doc


def test_a_folder_that_is_no_sweep_store_is_one_line_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["robustness", str(tmp_path)])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
