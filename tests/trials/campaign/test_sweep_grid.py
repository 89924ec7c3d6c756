"""The points of a sweep (``trials.campaign.grid``): the SPEC forms, joined keys, the
Latin hypercube, the size guard; and the in-memory log of a simulated trial held to the
loader (``trials.campaign._memlog``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trials.campaign.grid import (
    MAX_POINTS,
    GridError,
    Sweep,
    check_size,
    parse_grid,
    parse_random,
)


def _sweep(*grid: str, random: tuple[str, ...] = (), samples: int = 0, seeds: int = 1) -> Sweep:
    return Sweep(
        plan_name="p",
        plan_text="duration_s = 1.0\n",
        seed=3,
        grid=tuple(parse_grid(g) for g in grid),
        random=tuple(parse_random(r) for r in random),
        samples=samples,
        seeds=seeds,
    )


def test_the_three_spec_forms() -> None:
    assert parse_grid("controller.E=1,2,5").values == (1.0, 2.0, 5.0)
    assert parse_grid("plant.delay_model=backlash,pure").values == ("backlash", "pure")
    np.testing.assert_allclose(parse_grid("controller.E=1:30:59").values, np.linspace(1, 30, 59))
    logs = parse_grid("plant.delay_up_s=0.05:0.4:8:log").values
    assert len(logs) == 8 and logs[0] == 0.05 and math.isclose(logs[-1], 0.4)
    np.testing.assert_allclose(np.diff(np.log(logs)), math.log(8) / 7, rtol=1e-12)


def test_joined_keys_move_together_and_the_grid_is_a_product() -> None:
    sweep = _sweep("plant.delay_up_s,plant.delay_down_s=0.1,0.2", "controller.E=5,7,9", seeds=2)
    points = list(sweep.points())
    assert sweep.size() == len(points) == 2 * 3 * 2
    assert sweep.keys == ("plant.delay_up_s", "plant.delay_down_s", "controller.E")
    for p in points:
        values = dict(p.values)
        assert values["plant.delay_up_s"] == values["plant.delay_down_s"]
    assert [p.seed for p in points[:4]] == [3, 4, 3, 4]
    assert points[0].overrides == (
        "plant.delay_up_s=0.1",
        "plant.delay_down_s=0.1",
        "controller.E=5.0",
    )
    assert len({p.point for p in points}) == len(points)  # every point its own key


def test_the_latin_hypercube_is_seeded_and_stratified() -> None:
    first = list(_sweep(random=("plant.c0_v=0.8:1.2", "pump.x=10:20"), samples=10).points())
    again = list(_sweep(random=("plant.c0_v=0.8:1.2", "pump.x=10:20"), samples=10).points())
    assert [p.values for p in first] == [p.values for p in again]
    c0 = np.array([dict(p.values)["plant.c0_v"] for p in first])
    x = np.array([dict(p.values)["pump.x"] for p in first])
    # one sample in each tenth of each range: the Latin-hypercube property
    assert sorted(np.floor((c0 - 0.8) / 0.04).astype(int)) == list(range(10))
    assert sorted(np.floor((x - 10) / 1.0).astype(int)) == list(range(10))


def test_random_is_crossed_with_the_grid() -> None:
    sweep = _sweep("controller.E=5,7", random=("plant.c0_v=0.8:1.2",), samples=3)
    points = list(sweep.points())
    assert len(points) == 6
    c0 = [dict(p.values)["plant.c0_v"] for p in points]
    assert c0[:3] == c0[3:]


@pytest.mark.parametrize(
    ("item", "words"),
    [
        ("controller.E", "expected KEY=SPEC"),
        ("controller.E=", "no values"),
        ("controller.E=1:30:0", "empty range"),
        ("controller.E=1:x:3", "'x' is not a number"),
        ("controller.E=1:30", "a range is LOW:HIGH:COUNT"),
        ("controller.E=1:30:2.5", "not an integer"),
        ("controller.E=0:1:3:log", "log range needs LOW and HIGH above 0"),
        ("controller.E=1,,2", "an empty value"),
        ("controller.E,controller.E=1,2", "a key twice"),
        ("seed=1,2", "--seeds"),
    ],
)
def test_a_bad_grid_is_one_clear_error(item: str, words: str) -> None:
    with pytest.raises(GridError, match=words):
        parse_grid(item)


def test_the_million_point_guard() -> None:
    big = _sweep("controller.E=1:2:1001", "controller.a=1:2:1000")
    assert big.size() == 1_001_000 > MAX_POINTS
    with pytest.raises(GridError, match="give --yes"):
        check_size(big, yes=False)
    assert check_size(big, yes=True) == 1_001_000


def test_the_in_memory_log_gives_the_report_of_the_recorded_file(tmp_path: Path) -> None:
    from pipeline.analyse import analyse, analyse_file
    from recorder.record import record
    from recorder.sim import SimSource
    from trials.campaign._memlog import log_of_blocks
    from trials.plans import load_plan

    plan = load_plan("paper-fig2", ["duration_s=4", "setpoint.schedule=[[0.0, 2.0], [2.0, 3.0]]"])
    source = SimSource(plan, block_ticks=700)
    blocks = list(source.blocks())
    # recorded as `trial record` does (its ending included); the simulation is deterministic
    path = tmp_path / "t.mcap"
    record(SimSource(plan, block_ticks=700), path, plan_text=plan.to_toml())
    _log, from_file = analyse_file(path, workers=1)
    log = log_of_blocks(blocks, metadata=source.metadata, plan_text=plan.to_toml(), name="x")
    in_memory = analyse(log, workers=1)
    a, b = from_file.to_dict(), in_memory.to_dict()
    assert a["metadata"].pop("started_at")  # the writer's wall clock; a point has none
    for doc in (a, b):
        doc.pop("analysis", None)  # timings
        doc["log"].pop("path", None)
        doc["log"].pop("file_size_bytes", None)
    assert a == b
