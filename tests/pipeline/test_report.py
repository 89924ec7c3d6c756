"""The report: every stage gathered, JSON keys of the issue, checks, crashes contained."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline import analyse as analyse_mod
from pipeline.analyse import analyse, analyse_file
from pipeline.loader import load
from pipeline.report import REPORT_SCHEMA, Report, jsonable
from pipeline.stages._check import Status
from tests.support import written_logs as L
from tests.support.paths import SAMPLES

TRUTH = L.Truth(duration_s=12.0, drop=((6000, 6040),))


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Report, dict[str, Any]]:
    path = L.write(tmp_path_factory.mktemp("rep") / "run.mcap", TRUTH)
    _log, report = analyse_file(path, raise_errors=True)
    return path, report, report.to_dict()


def test_json_has_the_issue_keys(analysed: tuple[Path, Report, dict[str, Any]]) -> None:
    _path, _report, doc = analysed
    assert doc["schema"] == REPORT_SCHEMA
    assert {"duration_s", "ticks", "gaps"} <= set(doc["log"])
    step_keys = {
        "time_s",
        "from_bar",
        "to_bar",
        "reaction_time_s",
        "rise_time_s",
        "settling_time_s",
        "settled",
        "overshoot_pct",
        "steady_state_error_bar",
        "iae_bar_s",
    }
    assert all(step_keys <= set(s) for s in doc["steps"])
    assert {"loop_delay_s", "opening_s", "closing_s", "quality"} <= set(doc["delay"])
    assert {"fundamental_hz", "shaft_rpm", "ripple_pp_bar", "thd", "harmonics"} <= set(doc["pump"])
    assert {"order", "freq_hz", "amplitude_bar"} <= set(doc["pump"]["harmonics"][0])
    assert {
        "switching_hz",
        "hf_power_ratio",
        "total_variation_v_per_s",
        "visible_in_pressure",
    } <= set(doc["chattering"])
    assert {"detected", "frequency_hz", "amplitude_pp_bar"} <= set(doc["limit_cycle"])
    assert {"E", "bound_theorem1", "bound_theorem2"} <= set(doc["design"])
    assert doc["errors"] == {}
    assert {c["status"] for c in doc["checks"]} <= {"pass", "warn", "fail", "skip"}
    json.dumps(doc, allow_nan=False)  # strict JSON: no NaN or Infinity anywhere


def test_log_section_reports_the_truth(analysed: tuple[Path, Report, dict[str, Any]]) -> None:
    path, _report, doc = analysed
    log = doc["log"]
    assert log["path"] == str(path) and log["file_size_bytes"] == path.stat().st_size
    assert log["ticks"] == 12000 - 40
    # first to last stamp (11.999 s) plus one period: 12,000 ticks at 1 kHz last 12 s,
    # lost ones included, as the plan and trial record say
    assert log["duration_s"] == pytest.approx(12.0)
    assert log["gaps"] == [
        {"time_s": pytest.approx(5.999), "duration_s": pytest.approx(0.041), "missing_ticks": 40}
    ]
    assert [(s["time_s"], s["from_bar"], s["to_bar"]) for s in doc["steps"]] == [
        (pytest.approx(4.0), 2.0, 3.0),
        (pytest.approx(8.0), 3.0, 2.5),
    ]
    names = {c["name"]: c["status"] for c in doc["checks"]}
    assert names["No lost samples"] == "warn" and names["Log complete"] == "pass"
    assert isinstance(doc["analysis"]["load_seconds"], float)  # measured, not judged here
    assert set(doc["analysis"]["stage_seconds"]) == set(analyse_mod.STAGE_ORDER)


def test_dataframe_is_long_form(analysed: tuple[Path, Report, dict[str, Any]]) -> None:
    _path, report, doc = analysed
    df = report.to_dataframe()
    assert list(df.columns) == ["section", "item", "metric", "value"]
    settling = df[(df.section == "steps") & (df.metric == "settling_time_s")]
    assert settling["value"].tolist() == [s["settling_time_s"] for s in doc["steps"]]
    orders = df[(df.section == "pump.harmonics") & (df.metric == "amplitude_bar")]["item"]
    assert orders.tolist() == [h["order"] for h in doc["pump"]["harmonics"]]


def test_a_crashing_stage_becomes_a_failed_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipeline.stages.harmonics as harmonics
    import pipeline.stages.steps as steps

    log = load(L.write(tmp_path / "r.mcap", L.Truth(duration_s=6.0)))

    def boom(*_a: object, **_k: object) -> None:
        raise RuntimeError("synthetic failure")

    monkeypatch.setattr(harmonics, "pump_harmonics", boom)
    report = analyse(log)
    assert report.errors == {"pump": "RuntimeError: synthetic failure"}
    assert report.results["settling"] is not None  # runs without pump lines
    fails = [c for c in report.checks() if c.status is Status.FAIL]
    assert ("stage pump", "RuntimeError: synthetic failure") in [(c.name, c.detail) for c in fails]
    assert report.failed and report.to_dict()["pump"] is None
    with pytest.raises(RuntimeError, match="synthetic failure"):
        analyse(log, raise_errors=True)

    monkeypatch.setattr(steps, "find_steps", boom)
    report = analyse(log)
    assert report.errors["settling"] == "not run: needs steps, which failed"
    assert report.errors["limit_cycle"] == "not run: needs steps, which failed"
    assert report.to_dict()["steps"] == []


def test_jsonable_makes_numpy_and_non_finite_values_safe() -> None:
    doc = jsonable(
        {
            "a": np.float64(1.5),
            "b": math.nan,
            "c": (np.int32(2), np.bool_(True)),
            "d": np.inf,
            "e": Status.WARN,
            "f": np.arange(2),
        }
    )
    assert doc == {"a": 1.5, "b": None, "c": [2, True], "d": None, "e": "warn", "f": [0, 1]}
    json.dumps(doc, allow_nan=False)


def test_stages_side_by_side_give_the_same_report(
    analysed: tuple[Path, Report, dict[str, Any]],
) -> None:
    path, _report, doc = analysed
    serial = analyse(load(path), workers=1, raise_errors=True).to_dict()
    for d in (serial, doc):
        d.pop("analysis")
        d["log"].pop("file_size_bytes")
    assert serial == doc


def test_compare_matches_steps_by_set_points() -> None:
    from pipeline.report_table import compare_rows
    from pipeline.stages.settling import SettlingMetrics, SettlingResults

    base = Report.from_dict(json.loads((SAMPLES / "paper-fig2.golden.json").read_text()))

    def report(steps: list[tuple[float, float, float]]) -> Report:
        settling = SettlingResults(
            SettlingMetrics(n, 5.0 * n, a, b, True, settling_time_s=t)
            for n, (a, b, t) in enumerate(steps, start=1)
        )
        return dataclasses.replace(base, steps=None, settling=settling)

    smc = report([(2.0, 3.0, 1.0), (3.0, 2.0, 2.0), (2.0, 3.0, 3.0)])
    pid = report([(3.0, 2.0, 9.0)])
    rows = dict(compare_rows([smc, pid]))
    assert rows["step 2→3 bar settling s"] == [1.0, None]
    assert rows["step 3→2 bar settling s"] == [2.0, 9.0]
    assert rows["step 2→3 bar #2 settling s"] == [3.0, None]


@pytest.mark.parametrize(
    ("declared_hz", "status"),
    [("1000", "pass"), ("1005", "pass"), ("980", "warn"), ("500", "fail")],
)
def test_a_sample_rate_far_from_the_declared_one_fails_the_check(
    tmp_path: Path, declared_hz: str, status: str
) -> None:
    """Times that do not follow the declared rate (a 1 kHz log declaring 500 Hz: as a
    bus stream at ×2 stamped by arrival looked) put every derived time off by that
    factor: a failed check, not a warning; jitter-sized differences stay a warning."""
    truth = L.Truth(duration_s=3.0, schedule=((0.0, 2.0), (1.0, 3.0)))
    path = L.write(tmp_path / "rate.mcap", truth, metadata={"sample_rate_hz": declared_hz})
    _log, report = analyse_file(path, raise_errors=True)
    rate = [c for c in report.to_dict()["checks"] if c["name"] == "Sample rate"]
    assert len(rate) == 1 and rate[0]["status"] == status, rate
    if status == "fail":
        assert "every time is off by ×0.5" in rate[0]["detail"]  # each time, half its length
