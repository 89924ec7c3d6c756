"""The golden comparison itself: tolerances, absent and added values, orphans."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from pipeline.regress import compare_reports, flatten, pair_logs, run_regression
from pipeline.report import Report
from tests.support.paths import SAMPLES
from trials.errors import LogFormatError

GOLDEN = {
    "log": {"duration_s": 45.0, "path": "/somewhere/a.mcap"},
    "steps": [
        {"settling_time_s": 1.20, "overshoot_pct": 4.0, "settled": True},
        {"settling_time_s": 0.90, "overshoot_pct": None, "settled": True},
    ],
    "pump": {"fundamental_hz": 23.0, "ripple_pp_bar": 0.08},
}


def test_flatten_names_every_leaf() -> None:
    paths = dict(flatten(GOLDEN))
    assert paths["steps[1].settling_time_s"] == 0.90
    assert paths["pump.fundamental_hz"] == 23.0


def test_identical_reports_do_not_differ() -> None:
    assert compare_reports(GOLDEN, json.loads(json.dumps(GOLDEN))) == []


def test_path_and_small_moves_are_not_regressions() -> None:
    new = json.loads(json.dumps(GOLDEN))
    new["log"]["path"] = "/elsewhere/a.mcap"
    new["steps"][0]["settling_time_s"] = 1.21  # within 0.02 s + 5 %
    new["pump"]["fundamental_hz"] = 23.01
    assert compare_reports(GOLDEN, new) == []


@pytest.mark.parametrize(
    ("path", "value"),
    [
        ("settling_time_s", 1.6),
        ("overshoot_pct", 9.0),
        ("settled", False),
    ],
)
def test_moves_beyond_tolerance_are_reported(path: str, value: object) -> None:
    new = json.loads(json.dumps(GOLDEN))
    new["steps"][0][path] = value
    diffs = compare_reports(GOLDEN, new)
    assert [d.path for d in diffs] == [f"steps[0].{path}"]


def test_null_becoming_a_number_and_vanished_steps_are_reported() -> None:
    new = json.loads(json.dumps(GOLDEN))
    new["steps"][1]["overshoot_pct"] = 3.0
    del new["steps"][0]
    paths = {d.path for d in compare_reports(GOLDEN, new)}
    assert "steps[1].overshoot_pct" in paths or "steps[0].overshoot_pct" in paths
    assert "steps[1].settled" in paths  # the second step is gone


def test_orphans_are_errors(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_bytes(b"")
    (tmp_path / "b.golden.json").write_text("{}")
    with pytest.raises(LogFormatError, match=r"b\.golden\.json"):
        pair_logs(tmp_path)


#: A real report (the Fig. 2 sample's golden, read back) for run_regression to "analyse".
REPORT = Report.from_dict(json.loads((SAMPLES / "paper-fig2.golden.json").read_text()))


def test_missing_golden_is_a_regression_and_update_writes_it(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_bytes(b"")
    result = run_regression(tmp_path, lambda _p: REPORT)
    assert result.regressed and result.missing_goldens == ["a.mcap"]
    result = run_regression(tmp_path, lambda _p: REPORT, update=True)
    assert json.loads((tmp_path / "a.golden.json").read_text()) == REPORT.to_dict()
    assert not run_regression(tmp_path, lambda _p: REPORT).regressed


def test_update_is_all_or_nothing_and_leaves_unmoved_goldens_alone(tmp_path: Path) -> None:
    for name in ("a", "b"):
        (tmp_path / f"{name}.mcap").write_bytes(b"")
    run_regression(tmp_path, lambda _p: REPORT, update=True)

    def files() -> dict[str, tuple[bytes, int]]:
        return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in tmp_path.glob("*.json")}

    before = files()
    assert REPORT.pump is not None
    moved = dataclasses.replace(REPORT, pump=dataclasses.replace(REPORT.pump, fundamental_hz=30.0))

    def b_is_broken(path: Path) -> Report:
        if path.name == "b.mcap":
            raise LogFormatError("b.mcap: broken")
        return moved

    with pytest.raises(LogFormatError, match="broken"):
        run_regression(tmp_path, b_is_broken, update=True)
    assert files() == before  # a's golden was not rewritten either
    result = run_regression(tmp_path, lambda _p: REPORT, update=True)
    assert result.updated == [] and files() == before  # nothing moved: nothing written
    result = run_regression(tmp_path, lambda _p: moved, update=True)
    assert result.updated == ["a.golden.json", "b.golden.json"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[1, 2, 3]", "not a trial-report/1 report"),
        ("{}", "not a trial-report/1 report"),
        ('{"schema": "other/9"}', "not a trial-report/1 report"),
        ('{"schema": "trial-report/2"}', "not a trial-report/1 report (found 'trial-report/2')"),
        ('{"schema": "trial-report/1"}', "a.golden.json: a trial-report/1 report that this"),
    ],
)
def test_a_golden_that_is_not_a_report_is_bad_input(
    tmp_path: Path, text: str, message: str
) -> None:
    (tmp_path / "a.mcap").write_bytes(b"")
    (tmp_path / "a.golden.json").write_text(text)
    with pytest.raises(LogFormatError, match=re.escape(message)):
        run_regression(tmp_path, lambda _p: REPORT)
