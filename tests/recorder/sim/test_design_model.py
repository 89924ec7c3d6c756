"""The SMC's design model apart from the plant (``controller.design_*``): the observer and
the control law use the design's Km, c0, c1 and u_d, the plant moves with its own; unset,
the design is the plant's (the log bit for bit as without the keys); the log says which
model its controller used; bad values and other controllers are refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.loader import load
from recorder.sim import PlantParams, simulate
from recorder.sim.source import SimSource
from tests.support.cli import invoke
from tests.support.sim_metrics import plan_from
from trials.controllers import DESIGN_KEYS
from trials.plans import load_plan

#: Table II, the plant's defaults (recorder/sim/params.py)
TABLE_II = {"Km_deg_per_vs": 1.71, "c0_v": 2.72, "c1_v": 2.72, "u_d_deg_s": 6.84}
#: a plant whose motor is 20 % faster than Table II's
KM_PLUS_20 = 1.71 * 1.2
#: the nominal design of the task, for that plant
NOMINAL = [f"controller.design_{k}={v!r}" for k, v in TABLE_II.items()]
SHORT = ["duration_s=3", "setpoint.schedule=[[0.0, 2.0], [1.0, 3.0]]"]


def _dead_zone(u: np.ndarray, c0: float, c1: float) -> np.ndarray:
    """f_d of eq 17."""
    return np.where(np.abs(u) < c1, 0.0, u - np.sign(u) * c0)


@pytest.mark.parametrize("fixed", [True, False], ids=["design-fixed", "design-follows-plant"])
def test_the_observer_and_control_law_use_the_design_and_the_plant_its_own(fixed: bool) -> None:
    # the reduced plant without delay: the valve moves by exactly T·Km·f_d(u) a tick, so
    # each of the four design values can be read back from the log's own columns
    plant = {"Km_deg_per_vs": KM_PLUS_20, "c0_v": 2.6, "c1_v": 2.8, "u_d_deg_s": 7.5}
    design = {"Km_deg_per_vs": 1.71, "c0_v": 2.5, "c1_v": 2.9, "u_d_deg_s": 5.0}
    controller = {"kind": "smc", "E": 7.0, "a": 10.0}
    if fixed:
        controller |= {f"design_{k}": v for k, v in design.items()}
    plan = plan_from(
        {
            "plant": {"model": "reduced", "delay_model": "none", **plant},
            "controller": controller,
            "noise": {"pressure_sd_bar": 0.0},
            "setpoint": {"schedule": [[0.0, 2.0], [0.3, 3.0]]},
        }
    )
    model = design if fixed else plant
    out = simulate(plan)
    t_s = 1.0 / plan.sample_rate_hz
    u = out.state["voltage_v"]
    xhat = out.state["angle_est_deg"]
    x1m = out.state["angle_meas_deg"]
    s = out.state["sliding_deg"]
    angle = out.plant["valve_angle_deg"]
    assert np.ptp(angle) > 1.0 and (np.abs(u) >= 2.9).any()  # it moved, beyond both c1
    # the plant: its own Km and dead zone
    moved = t_s * plant["Km_deg_per_vs"] * _dead_zone(u, plant["c0_v"], plant["c1_v"])
    np.testing.assert_allclose(np.diff(angle), moved[:-1], rtol=0, atol=1e-9)
    # the observer (eq 21, ĥ = 0): the design's Km and dead zone
    corr = x1m - xhat
    seen = t_s * (model["Km_deg_per_vs"] * _dead_zone(u, model["c0_v"], model["c1_v"]) + 7 * corr)
    np.testing.assert_allclose(np.diff(xhat), seen[:-1], rtol=0, atol=1e-9)
    # the control law (eq 39) where it does not saturate: the design's u_d and Km
    law = -(model["u_d_deg_s"] * np.sign(s) + 7.0 * corr + 10.0 * s) / model["Km_deg_per_vs"]
    free = np.abs(u) < 14.0
    assert free.sum() > 100
    np.testing.assert_allclose(u[free], law[free], rtol=1e-12, atol=1e-12)


def test_a_fixed_design_under_a_faster_plant_differs_from_a_design_that_follows_it() -> None:
    plant = [*SHORT, f"plant.Km_deg_per_vs={KM_PLUS_20!r}"]
    follows = SimSource(load_plan("paper-fig2", plant))
    fixed = SimSource(load_plan("paper-fig2", [*plant, "controller.design_Km_deg_per_vs=1.71"]))
    a, b = simulate(follows.plan), simulate(fixed.plan)
    for field in ("voltage_v", "angle_est_deg", "pressure_bar"):
        assert not np.array_equal(a.state[field], b.state[field]), field
    assert not np.array_equal(a.plant["valve_angle_deg"], b.plant["valve_angle_deg"])
    # the plant is the same one: its Km in both logs, the design's only in the second
    assert follows.metadata["Km_deg_per_vs"] == fixed.metadata["Km_deg_per_vs"] == "2.052"
    assert follows.metadata["controller_design_Km_deg_per_vs"] == "2.052"
    assert fixed.metadata["controller_design_Km_deg_per_vs"] == "1.71"


def _record(path: Path, *sets: str) -> Path:
    args = [a for s in [*SHORT, *sets] for a in ("--set", s)]
    code, _out, err = invoke("record", "--plan", "paper-fig2", *args, "-o", str(path))
    assert code == 0, err
    return path


@pytest.mark.parametrize(
    ("plant", "design"),
    [
        ([], NOMINAL),
        (
            [f"plant.Km_deg_per_vs={KM_PLUS_20!r}"],
            [f"controller.design_Km_deg_per_vs={KM_PLUS_20!r}"],
        ),
    ],
    ids=["table-II", "km+20%"],
)
def test_design_values_equal_to_the_plant_s_give_the_same_log_bit_for_bit(
    tmp_path: Path, plant: list[str], design: list[str]
) -> None:
    without = load(_record(tmp_path / "without.mcap", *plant))
    given = load(_record(tmp_path / "with.mcap", *plant, *design))
    for name in ("state", "plant", "nozzles"):
        mine, theirs = getattr(without, name), getattr(given, name)
        np.testing.assert_array_equal(mine.time_ns, theirs.time_ns)
        assert mine.columns.keys() == theirs.columns.keys()
        for field in mine.columns:
            assert mine[field].tobytes() == theirs[field].tobytes(), (name, field)
    assert without.events == given.events
    meta = {k: v for k, v in without.metadata.items() if k != "started_at"}
    assert meta == {k: v for k, v in given.metadata.items() if k != "started_at"}


def test_the_design_round_trips_through_the_log_s_metadata_and_plan(tmp_path: Path) -> None:
    sets = [f"plant.Km_deg_per_vs={KM_PLUS_20!r}", "controller.design_Km_deg_per_vs=1.71"]
    sets += ["controller.design_c0_v=2.5", "controller.design_u_d_deg_s=5.5"]
    log = load(_record(tmp_path / "fixed.mcap", *sets))
    design = {k.removeprefix("controller_"): v for k, v in log.metadata.items() if "design" in k}
    # given keys as given, the one left out (c1) the plant's
    assert design == {
        "design_Km_deg_per_vs": "1.71",
        "design_c0_v": "2.5",
        "design_c1_v": "2.72",
        "design_u_d_deg_s": "5.5",
    }
    assert set(design) == set(DESIGN_KEYS)
    assert log.metadata["Km_deg_per_vs"] == "2.052"  # the plant's own
    # the attached plan records the keys given: recording it again gives the same log
    code, _out, err = invoke("record", "--plan", str(log.path), "-o", str(tmp_path / "again.mcap"))
    assert code == 0, err
    again = load(tmp_path / "again.mcap")
    assert {k: v for k, v in again.metadata.items() if "design" in k} == {
        f"controller_{k}": v for k, v in design.items()
    }
    assert again.state["voltage_v"].tobytes() == log.state["voltage_v"].tobytes()


def test_other_controllers_write_no_design_keys() -> None:
    for plan in (load_plan("paper-fig4"), plan_from({"controller": {"kind": "open_loop"}})):
        md = SimSource(plan).metadata
        assert md["controller"] != "smc"
        assert not [k for k in md if k.startswith("controller_design_")]


@pytest.mark.parametrize(
    ("sets", "words"),
    [
        (["controller.design_Km_deg_per_vs=0"], "controller.design_Km_deg_per_vs: must be > 0"),
        (["controller.design_c0_v=-1"], "controller.design_c0_v: must be >= 0"),
        (["controller.design_u_d_deg_s=nan"], "controller.design_u_d_deg_s: must be finite"),
        (["controller.design_c1_v=fast"], "controller.design_c1_v: expected a number"),
        (
            ["controller.design_c0_v=3", "controller.design_c1_v=2"],
            "controller.design_c1_v: must be >= design_c0_v (3)",
        ),
        (["controller.design_c0_v=3"], "controller.design_c0_v = 3: must be <= plant.c1_v (2.72)"),
        (["controller.design_c1_v=2"], "controller.design_c1_v = 2: must be >= plant.c0_v (2.72)"),
    ],
)
def test_a_bad_design_value_is_one_line_exit_2(tmp_path: Path, sets: list[str], words: str) -> None:
    out = tmp_path / "bad.mcap"
    args = [a for s in sets for a in ("--set", s)]
    code, _out, err = invoke("record", "--plan", "paper-fig2", *args, "-o", str(out))
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert words in line and line.startswith("error: paper-fig2: "), line
    assert not out.exists()


@pytest.mark.parametrize("key", [*DESIGN_KEYS, "E"])
@pytest.mark.parametrize("command", ["record", "sweep"])
def test_the_pid_refuses_the_design_keys_as_it_refuses_e(
    tmp_path: Path, key: str, command: str
) -> None:
    if command == "record":
        args = ["record", "--plan", "paper-fig4", "--set", f"controller.{key}=1.7"]
        args += ["-o", str(tmp_path / "pid.mcap")]
    else:
        args = ["sweep", "paper-fig4", "--grid", f"controller.{key}=1.5,1.7"]
        args += ["--store", str(tmp_path / "s"), "--workers", "1"]
    code, _out, err = invoke(*args)
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert f"controller.{key} is not a key of a pid controller" in line, line
    assert list(tmp_path.iterdir()) == []


def test_design_keys_are_a_plant_key_each_and_table_ii_is_the_plant_s_default() -> None:
    # each design key stands for the plant key of the same name (the metadata and the
    # fallback rely on it); the nominal design above is the default plant's
    assert {k.removeprefix("design_") for k in DESIGN_KEYS} == set(TABLE_II)
    assert {k: getattr(PlantParams(), k) for k in TABLE_II} == TABLE_II
