"""The verdict of a sweep point (``trials.campaign.stability.verdict``), and the set-point
columns behind it: a run that settles beside its set point (the paper-like slow motor
stops E = 7 in the dead zone: docs/simulator.md) is ``off_setpoint``, not ``stable``; it
still settles, for the boundary and for ``trial robustness``'s fraction settled."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.analyse import analyse_file
from tests.support import simulated as C
from tests.support.cli import invoke
from trials.campaign import LocalEngine, Store, run_batch
from trials.campaign.robustness import robustness
from trials.campaign.stability import MapPoint, Verdict, _boundary, verdict
from trials.campaign.sweep import open_sweep_store

#: Two steps that the slow motor ends beside their set points (tests/pipeline/viewer).
_OFF = ["duration_s=10", "setpoint.schedule=[[0, 2.0], [1.0, 3.0], [5.5, 2.5]]"]


@pytest.fixture(scope="module")
def off_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("verdicts") / "s"
    args = ["sweep", "paper-fig2-slow-motor", *(a for s in _OFF for a in ("--set", s))]
    args += ["--random", "controller.E=5:9", "--samples", "2", "--store", str(root)]
    code, _out, err = invoke(*args, "--workers", "1")
    assert code == 0, err
    return root


def test_a_run_that_settles_beside_its_set_point_is_off_setpoint(off_sweep: Path) -> None:
    points = open_sweep_store(off_sweep).read("points").to_pylist()
    assert len(points) == 2
    for row in points:
        assert row["step_count"] == row["settled_count"] == 2 and not row["limit_cycle"]
        assert row["off_setpoint_count"] >= 1
        assert verdict(row) is Verdict.OFF_SETPOINT and verdict(row).settles
    r = robustness(open_sweep_store(off_sweep))
    assert (r.settled, r.off_setpoint, r.limit_cycles) == (2, 2, 0)
    code, out, err = invoke("robustness", str(off_sweep))
    assert code == 0, err
    assert "settled 2/2 = 100.0% (of which off a set point 2)" in out.splitlines()[0]


def test_a_run_on_its_set_points_is_stable_and_an_old_row_reads_as_before() -> None:
    row = {"status": "ok", "limit_cycle": False, "step_count": 2, "settled_count": 2}
    assert verdict({**row, "off_setpoint_count": 0}) is Verdict.STABLE
    assert verdict(row) is Verdict.STABLE  # a store written before the column
    assert verdict({**row, "off_setpoint_count": None}) is Verdict.STABLE
    assert verdict({**row, "settled_count": 1, "off_setpoint_count": 1}) is Verdict.NOT_SETTLED
    assert verdict({**row, "limit_cycle": True}) is Verdict.LIMIT_CYCLE
    assert not Verdict.LIMIT_CYCLE.settles and not Verdict.NOT_SETTLED.settles


def test_the_boundary_counts_a_point_off_its_set_point_as_settled() -> None:
    points = [
        MapPoint(0.1, 5.0, Verdict.OFF_SETPOINT, 1.0, None),
        MapPoint(0.1, 8.0, Verdict.STABLE, 1.0, None),
        MapPoint(0.1, 12.0, Verdict.LIMIT_CYCLE, None, 0.1),
    ]
    (row,) = _boundary(points)
    assert (row.y_max_stable, row.y_min_unstable) == (8.0, 12.0)
    (low,) = _boundary(points[:1])
    assert (low.y_max_stable, low.y_min_unstable) == (5.0, None)


def test_a_batch_keeps_each_steps_set_point_verdict(tmp_path: Path) -> None:
    log = tmp_path / "logs" / "slow.mcap"
    log.parent.mkdir()
    C.simulate(log, "paper-fig2-slow-motor", _OFF)
    _log, report = analyse_file(log)
    store = Store.open(tmp_path / "store", create=True)
    run_batch([log.parent], store, LocalEngine(1))
    steps = store.read("steps", ["number", "on_setpoint", "setpoint_error_bar"]).to_pylist()
    settling = report.settling or []
    assert [s["on_setpoint"] for s in steps] == [m.on_setpoint for m in settling]
    assert [s["setpoint_error_bar"] for s in steps] == [m.setpoint_error_bar for m in settling]
    (run,) = store.read("runs", ["off_setpoint_count"]).to_pylist()
    off = sum(1 for m in settling if m.settled and m.on_setpoint is False)
    assert run["off_setpoint_count"] == off >= 1
