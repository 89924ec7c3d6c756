"""A ``[plant]`` key the plan's delay model (or the reduced plant) does not read is
refused, in ``trial record --set`` and ``trial sweep`` alike: a sweep that "varies" it
would vary nothing. The tables it is refused by (``DELAY_MODEL_KEYS``,
``FULL_PLANT_KEYS``) are checked against the kernel itself: a key a model is said not to
read leaves every output bit unchanged, a key it is said to read changes some."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from recorder.sim import DelayModel, PlantParams, SimSource
from recorder.sim import _layout as K
from recorder.sim.kernel import run_ticks
from recorder.sim.params import DELAY_MODEL_KEYS, FULL_PLANT_KEYS
from recorder.sim.source import controller_vector, initial_state, pack_params
from tests.support.cli import invoke
from trials.controllers import OpenLoopGains
from trials.errors import PlanError
from trials.plans import load_plan

#: A value unlike the default, for every key of the two tables.
CHANGED: dict[str, Any] = {
    "delay_up_s": 0.15,
    "delay_down_s": 0.25,
    "direction_hysteresis_deg": 10.0,  # more than the pulses move the valve one way
    "support_stiffness_nm_per_rad": 800.0,
    "support_damping_nms_per_rad": 60.0,
    "transport_delay_s": 0.05,
    "transport_delay_down_extra_s": 0.1,
    "backlash_deg": 1.5,
    "gap_friction_v": 1.5,
    "gap_damping_after_up_nms_per_rad": 50.0,
    "gap_damping_after_down_nms_per_rad": 50.0,
    "motor_inductance_h": 2e-3,
    "inertia_kg_m2": 1.0,
    "motor_step_max_us": 5.0,
    "motor_integrator": "rk2",
    "pump_phase_rad": 1.0,
    "accumulator_gas_l": 0.12,
    "accumulator_ref_bar": 3.0,
    "kappa": 1.0,
    "duct_freq_hz": 5.0,
    "duct_damping": 0.3,
    "relief_full_flow_bar": 0.6,
}
#: ``direction_hysteresis_deg`` acts under ``compliance`` only through the extra delay.
BASE: dict[DelayModel, dict[str, Any]] = {
    DelayModel.COMPLIANCE: {"transport_delay_down_extra_s": 0.05},
}


def _outputs(params: PlantParams, *, full: bool) -> np.ndarray:
    """Every kernel output of the first 10 s of the ``identify`` pulses (open loop, with
    reversals in both directions), without noise."""
    plan = load_plan("identify", ["duration_s=10", "noise.pressure_sd_bar=0"])
    rate = plan.sample_rate_hz
    p = pack_params(params, full=full, sample_rate_hz=rate)
    c = controller_vector(plan.gains, params, sample_rate_hz=rate)
    ks = initial_state(replace(plan, plant_model="full" if full else "reduced"), params, p, c)
    n = plan.ticks
    assert isinstance(plan.gains, OpenLoopGains)
    times = np.array([t for t, _ in plan.gains.voltage_schedule])
    volts = np.array([v for _, v in plan.gains.voltage_schedule])
    t_s = np.arange(n) / rate
    volt = volts[np.searchsorted(times, t_s, side="right") - 1]
    out = np.empty((n, K.N_OUT))
    bad = run_ticks(
        p, c, np.full(n, 2.5), np.ones(n), np.full(n, 690.0), volt, np.zeros(n),
        ks.st, ks.ist, ks.xbuf, ks.hbuf, out,
        np.zeros(params.substeps_per_tick, dtype=np.int64),
    )  # fmt: skip
    assert bad == 0
    return out


def _base(model: DelayModel) -> PlantParams:
    return PlantParams(delay_model=model, **BASE.get(model, {}))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


_MODEL_CASES = [
    pytest.param(key, model, id=f"{key}-{model.label}")
    for key in DELAY_MODEL_KEYS
    for model in DelayModel
]


#: The same on the reduced plant, but for the keys only the full plant reads (next test).
_REDUCED_CASES = [c for c in _MODEL_CASES if c.values[0] not in FULL_PLANT_KEYS]


@pytest.mark.parametrize(
    ("key", "model", "full"),
    [pytest.param(*c.values, True, id=f"full-{c.id}") for c in _MODEL_CASES]
    + [pytest.param(*c.values, False, id=f"reduced-{c.id}") for c in _REDUCED_CASES],
)
def test_a_delay_model_reads_exactly_the_keys_the_table_gives_it(
    key: str, model: DelayModel, full: bool
) -> None:
    base = _base(model)
    before = _outputs(base, full=full)
    after = _outputs(base.replace(**{key: CHANGED[key]}), full=full)
    assert _same(before, after) is (model not in DELAY_MODEL_KEYS[key])


@pytest.mark.parametrize("key", sorted(FULL_PLANT_KEYS))
@pytest.mark.parametrize("model", list(DelayModel), ids=lambda m: m.label)
def test_the_reduced_plant_reads_none_of_the_full_plant_keys(key: str, model: DelayModel) -> None:
    base = _base(model)
    after = base.replace(**{key: CHANGED[key]})
    assert _same(_outputs(base, full=False), _outputs(after, full=False))


@pytest.mark.parametrize(("key", "model"), _MODEL_CASES)
def test_a_key_the_delay_model_does_not_read_is_refused(key: str, model: DelayModel) -> None:
    sets = [f"plant.delay_model={model.label}", f"plant.{key}={CHANGED[key]!r}"]
    plan = load_plan("paper-fig2", sets)
    if model in DELAY_MODEL_KEYS[key]:
        SimSource(plan)
    else:
        with pytest.raises(PlanError, match=rf"plant\.{key} does nothing under .*{model.label}"):
            SimSource(plan)


def test_the_reduced_plant_refuses_a_full_plant_key_the_full_plant_takes() -> None:
    with pytest.raises(PlanError, match=r"plant\.accumulator_gas_l does nothing on the reduced"):
        SimSource(load_plan("theorem2", ["plant.accumulator_gas_l=0.12"]))
    SimSource(load_plan("paper-fig2", ["plant.accumulator_gas_l=0.12"]))


def test_record_refuses_a_delay_key_of_another_model(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    code, _, err = invoke(
        "record", "--plan", "paper-fig2", "--set", "plant.delay_up_s=0.2", "-o", str(out)
    )
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "plant.delay_up_s does nothing under plant.delay_model = 'backlash'" in err
    assert not out.exists()


@pytest.mark.parametrize("option", ["--random", "--grid"])
def test_sweep_refuses_a_delay_key_of_another_model(option: str, tmp_path: Path) -> None:
    store = tmp_path / "s"
    keys = "plant.delay_up_s,plant.delay_down_s="
    axis = (
        [option, keys + "0.1:0.3", "--samples", "2"]
        if option == "--random"
        else [option, keys + "0.1,0.3"]
    )
    code, _, err = invoke(
        "sweep", "paper-fig3", "--set", "duration_s=1", *axis, "--store", str(store),
        "--workers", "1",
    )  # fmt: skip
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "plant.delay_up_s does nothing under plant.delay_model = 'backlash'" in err
    assert not store.exists()
    # the same keys under the model that reads them: a sweep
    code, _, err = invoke(
        "sweep", "paper-fig3", "--set", "duration_s=1", "--set", "plant.delay_model=pure",
        *axis, "--store", str(store), "--workers", "1",
    )  # fmt: skip
    assert code == 0, err
    assert "2 points, 2 simulated" in err
