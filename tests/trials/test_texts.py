"""What the commands and checks say: columns a source does not log are no warning, counts
agree with their nouns, an amount that rounds to zero is said as a bound, a delay at h_max
does not exceed it, and one log has one duration whatever command is asked."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console

from pipeline.analyse import analyse
from pipeline.loader import load
from pipeline.report import Report
from pipeline.report_table import render_compare
from pipeline.stages.design import PlantDelay, design_check
from recorder.writer import write_log
from tests.support import written_logs as L
from tests.support.cli import run_in_process
from tests.support.paths import SAMPLES
from trials.source import Block
from trials.wording import amount, count


def _trial(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """In-process: the words the commands say are the subject, not the process."""
    return run_in_process(*args, cwd=cwd)


def _checks(doc: dict[str, Any]) -> dict[str, tuple[str, str]]:
    return {c["name"]: (c["status"], c["detail"]) for c in doc["checks"]}


@pytest.fixture(scope="module")
def pid() -> dict[str, Any]:
    """The report of the PID sample log (no observer: two columns NaN throughout)."""
    return analyse(load(SAMPLES / "paper-fig4.mcap")).to_dict()


@pytest.fixture(scope="module")
def smc() -> dict[str, Any]:
    return analyse(load(SAMPLES / "paper-fig2.mcap")).to_dict()


def test_columns_a_pid_does_not_log_are_no_warning(pid: dict[str, Any]) -> None:
    log = pid["log"]
    assert log["warnings"] == []
    assert log["nan_counts"] == {}
    assert log["columns_not_logged"] == ["angle_est_deg", "sliding_deg"]
    checks = _checks(pid)
    assert "No NaN values" not in checks
    status, detail = checks["Columns not logged"]
    assert status == "pass" and detail.endswith("angle_est_deg, sliding_deg")


def test_the_reduced_plant_s_motor_current_is_not_logged() -> None:
    q = load(SAMPLES / "theorem2.mcap").quality
    assert q.not_logged == ("plant.motor_current_a",)
    assert q.nan_counts == {} and not any("NaN" in w for w in q.warnings)


def _log_with(tmp_path: Path, **nan_rows: slice) -> Path:
    """A contract log through the project's writer, with NaNs where ``nan_rows`` says."""
    st, pl = L.arrays(L.Truth(duration_s=2.0))
    for name, rows in nan_rows.items():
        st[name][rows] = np.nan
    blocks = (Block(state=st[i : i + 500], plant=pl[i : i + 500]) for i in range(0, len(st), 500))
    return write_log(tmp_path / "nan.mcap", blocks, metadata=L.meta())


def test_a_contract_column_nan_throughout_is_still_a_warning(tmp_path: Path) -> None:
    # angle_est_deg may be left out; pressure_bar may not: a dead sensor is a data problem
    log = load(_log_with(tmp_path, pressure_bar=slice(None), angle_est_deg=slice(None)))
    assert log.quality.not_logged == ("angle_est_deg",)
    assert log.quality.nan_counts == {"pressure_bar": 2000}
    assert "NaN values: pressure_bar 2000" in log.quality.warnings
    checks = _checks(analyse(log).to_dict())
    assert checks["No NaN values"] == ("warn", "pressure_bar: 2000")


def test_an_optional_column_with_some_nans_is_a_warning(tmp_path: Path) -> None:
    log = load(_log_with(tmp_path, angle_est_deg=slice(0, 10)))
    assert log.quality.not_logged == ()
    assert "NaN values: angle_est_deg 10" in log.quality.warnings


def test_counts_say_their_noun_in_the_right_number() -> None:
    assert [count(n, "step") for n in (0, 1, 2)] == ["0 steps", "1 step", "2 steps"]
    assert count(1, "step window") == "1 step window"
    assert count(3, "index", "indices") == "3 indices"


def test_an_amount_that_rounds_to_zero_is_said_as_a_bound() -> None:
    assert amount(1.5e-9 * 1000, "mdeg", 2) == "below 0.01 mdeg"
    assert amount(-2e-5, "bar", 4) == "above −0.0001 bar"
    assert amount(0.0, "bar", 4) == "0.0000 bar"  # a true zero stays one
    assert amount(0.00006, "bar", 4) == "0.0001 bar"
    assert amount(3.4, "%", 0) == "3 %"


def test_checks_of_the_sample_logs_read_well(pid: dict[str, Any], smc: dict[str, Any]) -> None:
    pid_checks, smc_checks = _checks(pid), _checks(smc)
    assert pid_checks["steps"] == ("pass", "1 set-point step")
    assert smc_checks["steps"] == ("pass", "2 set-point steps")
    assert pid_checks["No limit cycle"][1] == "no sustained oscillation in 1 step window"
    # the PID's u changes sign 0.01 times a second: not "0.0 Hz"
    assert pid_checks["No chattering in pressure"][1].startswith("u does not switch (below 0.1 Hz")
    # the ball rattles in the play by 1.5e-9°: not "0.00 mdeg p-p (≤ 0.0000 bar)"
    detail = smc_checks["No chattering in pressure"][1]
    assert "moves only below 0.01 mdeg p-p (at most below 0.0001 bar of pressure)" in detail
    every = " ".join(d for _s, d in [*pid_checks.values(), *smc_checks.values()])
    assert not re.search(r"(?<![\d.])1 \w+s\b", every), every  # "1 steps", "1 windows"
    assert not re.search(r"(?<![\d.])0\.0+ ", every), every  # a zero that is not one


def test_a_delay_at_h_max_does_not_exceed_it() -> None:
    meta = {**L.meta(), "E": "7", "h_max_s": "0.2"}
    name = "Theorem 2 with the plant's delay"
    at = design_check(meta, plant=PlantDelay(0.2000008, 0.2000008, "identified: p.toml"))
    detail = next(c.detail for c in at.checks() if c.name == name)
    assert detail.startswith("h_max = 0.200 s") and "exceeds" not in detail
    assert at.to_dict()["plant_delay_exceeds_h_max"] is False
    past = design_check(meta, plant=PlantDelay(0.2008, 0.2008, "identified: p.toml"))
    detail = next(c.detail for c in past.checks() if c.name == name)
    assert "h_max = 0.201 s" in detail and "exceeds the design's h_max = 0.2 s" in detail
    assert past.to_dict()["plant_delay_exceeds_h_max"] is True


def test_compare_shows_each_metric_with_its_own_digits() -> None:
    reports = [
        Report.from_dict(json.loads((SAMPLES / f"{n}.golden.json").read_text()))
        for n in ("paper-fig2", "paper-fig4")
    ]
    console = Console(width=200, record=True)
    console.print(render_compare(reports, ["smc", "pid"]))
    rows = {ln.split("│")[1].strip(): ln for ln in console.export_text().splitlines() if "│" in ln}
    assert re.search(r"│\s+690\s+│\s+690\s+│", rows["pump shaft speed rpm"])
    assert "30.000" in rows["duration s"] and "40.000" in rows["duration s"]
    assert "0.0000" not in console.export_text()


def test_record_and_info_say_the_same_duration(tmp_path: Path) -> None:
    rec = _trial(
        "record", "--plan", "paper-fig2", "--set", "duration_s=0.5", "-o", "r.mcap", cwd=tmp_path
    )
    assert rec.returncode == 0, rec.stderr
    assert "recorded 500 ticks (0.500 s)" in rec.stdout + rec.stderr
    info = _trial("info", "r.mcap", "--json", "-", cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["log"]["duration_s"] == pytest.approx(0.5)
    assert "duration 0.500 s, 500 ticks" in info.stderr  # the table goes to stderr with --json -


def test_regress_on_one_log_says_one_log(tmp_path: Path) -> None:
    for name in ("theorem2.mcap", "theorem2.golden.json"):
        shutil.copy(SAMPLES / name, tmp_path / name)
    res = _trial("regress", str(tmp_path), cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 log, 0 metrics moved beyond tolerance" in res.stdout
