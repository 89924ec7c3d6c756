"""A big sweep sends its points to the engine a few to a task (a dask scheduler's round
trip costs about what a point does): the rows, the count of points simulated and the
progress are those of one point a task."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from trials.campaign import LocalEngine, Store
from trials.campaign._sweepwork import POINT_TASK, simulate_point
from trials.campaign.grid import Sweep, parse_grid
from trials.campaign.sweep import kind_of, run_sweep, task_size
from trials.plans import load_plan

_WHEN = ("analysed_at", "analysis_s", "simulation_s")


def test_the_task_size_grows_with_the_sweep() -> None:
    assert [task_size(n) for n in (1, 8, 127, 128, 300, 10_000, 10**6)] == [1, 1, 1, 2, 4, 16, 16]


def test_points_several_to_a_task_give_the_rows_of_one_a_task(tmp_path: Path) -> None:
    plan = load_plan("theorem2", ["duration_s=1"])
    sweep = Sweep(plan.name, plan.to_toml(), plan.seed, (parse_grid("controller.E=2:9:130"),))
    assert task_size(sweep.size()) == 2
    store = Store.open(tmp_path / "s", create=True, kind=kind_of(sweep))
    seen: list[tuple[int, int]] = []
    with store.writing():
        summary = run_sweep(
            sweep, store, LocalEngine(1, task=POINT_TASK), progress=lambda d, t: seen.append((d, t))
        )
    assert (summary.points, summary.simulated, summary.errors) == (130, 130, 0)
    assert seen[0] == (0, 130) and seen[-1] == (130, 130) and len(seen) == 66
    got = {r["point"]: r for r in pq.read_table(store.root / "points.parquet").to_pylist()}
    prov = {
        "software_version": got[next(iter(got))]["software_version"],
        "params_hash": got[next(iter(got))]["params_hash"],
        "stages": "steps,pump,settling,limit_cycle,design",
    }
    for key in list(sweep.points())[::13]:  # every 13th point, one a task
        alone = simulate_point(key, prov)
        mine = got[key.point]
        assert {k: v for k, v in mine.items() if k not in _WHEN} == {
            k: v for k, v in alone.items() if k not in _WHEN and k in mine
        }
