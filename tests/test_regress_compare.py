"""The golden comparison itself: tolerances, absent and added values, orphans."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.regress import compare_reports, flatten, pair_logs, run_regression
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


def test_missing_golden_is_a_regression_and_update_writes_it(tmp_path: Path) -> None:
    (tmp_path / "a.mcap").write_bytes(b"")
    result = run_regression(tmp_path, lambda _p: GOLDEN)
    assert result.regressed and result.missing_goldens == ["a.mcap"]
    result = run_regression(tmp_path, lambda _p: GOLDEN, update=True)
    assert json.loads((tmp_path / "a.golden.json").read_text()) == GOLDEN
    assert not run_regression(tmp_path, lambda _p: GOLDEN).regressed
