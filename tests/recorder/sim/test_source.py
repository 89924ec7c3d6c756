"""The simulator behind the Source interface: metadata, blocks, determinism, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recorder.sim import ControllerKind, DelayModel, PlantParams, SimSource, simulate
from recorder.sim import _layout as K
from recorder.sim.source import controller_vector
from tests.support.sim_metrics import plan_from
from trials.contract import METADATA_KEYS, NOZZLE_DTYPE, PLANT_DTYPE, STATE_DTYPE
from trials.controllers import OpenLoopGains, PidGains, SmcGains
from trials.errors import PlanError, SimulationError
from trials.plans import bundled_plan_names, load_plan, parse_plan
from trials.source import Block

SHORT = ["duration_s=0.6", "setpoint.schedule=[[0.0, 2.0], [0.2, 3.0]]"]


def _concat(blocks: list[Block], field: str) -> np.ndarray:
    return np.concatenate([getattr(b, field) for b in blocks])


@pytest.mark.parametrize("name", ["paper-fig2", "paper-fig4", "site-specific", "theorem2"])
def test_metadata_has_every_contract_key_as_strings(name: str) -> None:
    src = SimSource(load_plan(name))
    md = src.metadata
    missing = set(METADATA_KEYS) - {"software_version", "started_at"} - set(md)
    assert not missing
    assert "software_version" not in md and "started_at" not in md
    assert all(isinstance(v, str) for v in md.values())
    assert md["source"] == "sim" and md["plan"] == name
    assert md["plant"] == load_plan(name).plant_model
    assert md["u_d_deg_s"] == "6.84" and md["Km_deg_per_vs"] == "1.71"
    assert md["c0_v"] == md["c1_v"] == "2.72"
    assert md["h_min_s"] == "0.1" and md["h_max_s"] == "0.2"
    assert md["sample_rate_hz"] == "1000"
    if md["controller"] == "smc":
        assert float(md["E"]) > 0 and md["a"] == "10" and md["h_hat_s"] == "0"
    else:
        assert md["E"] == md["a"] == md["h_hat_s"] == ""


def test_every_bundled_plan_runs_briefly() -> None:
    names = bundled_plan_names()
    for required in (
        "paper-fig2",
        "paper-fig3",
        "paper-fig4",
        "site-specific",
        "theorem2",
        "theorem2-above",
    ):
        assert required in names
    for name in names:
        plan = load_plan(name)
        assert plan.duration_s <= 60.0 and plan.description
        blk = simulate(load_plan(name, ["duration_s=0.3"]))
        assert len(blk.state) == 300
        assert np.isfinite(blk.state["pressure_bar"]).all()


@pytest.mark.parametrize("block_ticks", [1, 7, 100, 600])
def test_blocks_are_bit_identical_whatever_their_size(block_ticks: int) -> None:
    plan = load_plan("paper-fig2", SHORT)
    whole = simulate(plan)
    blocks = list(SimSource(plan, block_ticks=block_ticks).blocks())
    assert all(len(b.state) <= block_ticks for b in blocks)
    for field in ("state", "plant", "nozzles"):
        a, b = getattr(whole, field), _concat(blocks, field)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
    assert [e for b in blocks for e in b.events] == whole.events


def test_times_ticks_and_dtypes() -> None:
    blk = simulate(load_plan("paper-fig2", SHORT))
    assert blk.state.dtype == STATE_DTYPE
    assert blk.plant.dtype == PLANT_DTYPE
    assert blk.nozzles.dtype == NOZZLE_DTYPE
    k = np.arange(600)
    np.testing.assert_array_equal(blk.state["tick"], k.astype(np.uint64))
    np.testing.assert_array_equal(blk.state["time_ns"], k * 1_000_000)
    np.testing.assert_array_equal(blk.plant["time_ns"], k * 1_000_000)


def test_other_sample_rates_keep_integer_times() -> None:
    blk = simulate(load_plan("paper-fig2", [*SHORT, "sample_rate_hz=500.0"]))
    assert len(blk.state) == 300
    np.testing.assert_array_equal(blk.state["time_ns"], np.arange(300) * 2_000_000)


def test_same_seed_same_log_other_seed_other_noise() -> None:
    a = simulate(load_plan("paper-fig2", SHORT))
    b = simulate(load_plan("paper-fig2", SHORT))
    c = simulate(load_plan("paper-fig2", [*SHORT, "seed=99"]))
    assert a.state.tobytes() == b.state.tobytes()
    assert a.state.tobytes() != c.state.tobytes()
    # noise only on the sensor: the plant starts identical under another seed
    np.testing.assert_array_equal(a.plant["valve_angle_deg"][:1], c.plant["valve_angle_deg"][:1])


def test_noise_has_the_planned_size() -> None:
    quiet = simulate(load_plan("theorem2", ["duration_s=0.5"]))
    noisy = simulate(load_plan("theorem2", ["duration_s=0.5", "noise.pressure_sd_bar=0.01"]))
    diff = noisy.state["pressure_bar"][:100] - quiet.state["pressure_bar"][:100]
    # before the delayed loop reacts (0.2 s) the difference is the noise alone
    assert 0.006 < diff.std() < 0.014


def test_events_and_nozzle_rows() -> None:
    plan = load_plan("site-specific", ["duration_s=10"])
    blk = simulate(plan)
    kinds = [e.kind for e in blk.events]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    noz = [e for e in blk.events if e.kind == "nozzles"]
    assert [e.time_ns for e in noz] == [6_000_000_000, 9_000_000_000]
    assert noz[0].detail == "1111111 -> 0111111"
    np.testing.assert_array_equal(blk.nozzles["time_ns"], [0, 6_000_000_000, 9_000_000_000])
    np.testing.assert_array_equal(blk.nozzles["open_mask"], [127, 63, 127])
    assert set(blk.nozzles["sections"]) == {7}
    assert blk.events[-1].time_ns == blk.state["time_ns"][-1]

    fig2 = simulate(load_plan("paper-fig2"))
    sp = [e for e in fig2.events if e.kind == "setpoint"]
    assert [(e.time_ns, e.detail) for e in sp] == [
        (10_000_000_000, "2.000 -> 3.000 bar"),
        (20_000_000_000, "3.000 -> 2.000 bar"),
    ]


def test_pump_profile_changes_the_ripple_and_is_an_event() -> None:
    plan = load_plan(
        "paper-fig2",
        ["duration_s=4", "pump.schedule=[[0.0, 690.0], [2.0, 540.0]]", "noise.pressure_sd_bar=0"],
    )
    blk = simulate(plan)
    assert [e.detail for e in blk.events if e.kind == "pump"] == ["690 -> 540 rpm (ramp end)"]
    q = blk.plant["pump_flow_lpm"]
    # mean flow follows the shaft speed (Kp · rpm / nominal)
    assert q[3000:4000].mean() == pytest.approx(100.0 * 540 / 690, rel=0.02)
    # the first second of the linear ramp 690 → 540 rpm averages 652.5 rpm
    assert q[:1000].mean() == pytest.approx(100.0 * 652.5 / 690, rel=0.05)


def test_voltage_is_applied_value_and_angles_are_consistent() -> None:
    blk = simulate(load_plan("paper-fig2", SHORT))
    u = blk.state["voltage_v"]
    assert np.abs(u).max() <= 14.0
    s = blk.state["sliding_deg"]
    prm = PlantParams()
    xd = np.array([prm.angle_for_pressure_deg(p) for p in blk.state["setpoint_bar"]])
    np.testing.assert_allclose(s, blk.state["angle_est_deg"] - xd, atol=1e-9)
    # saturation: a big set-point jump saturates u at exactly ±u_max
    big = simulate(
        load_plan("paper-fig2", ["duration_s=0.3", "setpoint.schedule=[[0, 1], [0.1, 5]]"])
    )
    assert np.isclose(np.abs(big.state["voltage_v"]).max(), 14.0)


def test_pid_and_open_loop_mark_estimates_nan() -> None:
    pid = simulate(load_plan("paper-fig4", ["duration_s=0.2"]))
    assert np.isnan(pid.state["angle_est_deg"]).all() and np.isnan(pid.state["sliding_deg"]).all()
    assert np.isfinite(pid.state["angle_meas_deg"]).all()
    ol = simulate(
        plan_from(
            {"controller": {"kind": "open_loop", "voltage_schedule": [[0.0, 0.0], [0.1, 20.0]]}},
            ["duration_s=0.2"],
        )
    )
    np.testing.assert_array_equal(ol.state["voltage_v"][:100], 0.0)
    np.testing.assert_array_equal(ol.state["voltage_v"][100:], 14.0)  # saturated


def test_unknown_plant_key_lists_the_valid_ones() -> None:
    plan = load_plan("paper-fig2", ["plant.spring=3"])
    with pytest.raises(PlanError, match=r"unknown key plant\.spring; valid: .*plant\.delay_model"):
        SimSource(plan)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("plant.delay_model=elastic", "delay_model"),
        ("plant.Km_deg_per_vs=-1", "Km_deg_per_vs"),
        ("plant.c1_v=1.0", "c1_v"),
        ("plant.kappa=3", "kappa"),
        ("plant.delay_up_s=-0.1", "delay_up_s"),
        ("plant.substeps_per_tick=0", "substeps_per_tick"),
        ("plant.motor_integrator=euler", "motor_integrator"),
        ("plant.inertia_kg_m2='heavy'", "expected a number"),
        ("plant.substeps_per_tick=2.5", "expected an integer"),
        ("plant.accumulator_gas_l=inf", "finite"),
    ],
)
def test_out_of_range_plant_values_raise_plan_error(override: str, message: str) -> None:
    with pytest.raises(PlanError, match=message):
        SimSource(load_plan("paper-fig2", [override]))


def test_set_point_above_a_lowered_relief_valve_is_refused() -> None:
    with pytest.raises(PlanError, match="relief_bar"):
        SimSource(load_plan("paper-fig2", ["plant.relief_bar=2.5"]))


def test_block_ticks_must_be_positive() -> None:
    with pytest.raises(PlanError):
        SimSource(load_plan("paper-fig2"), block_ticks=0)


def test_divergence_is_a_simulation_error() -> None:
    # RK2 steps of 1 ms on a motor whose electrical pole is at 10⁴ 1/s are unstable
    plan = load_plan(
        "paper-fig2",
        [
            "duration_s=0.5",
            "plant.substeps_per_tick=1",
            "plant.motor_integrator=rk2",
            "plant.motor_step_max_us=1000",
        ],
    )
    with pytest.raises(SimulationError, match="diverged"):
        simulate(plan)


def test_initial_state_is_at_rest_at_the_first_set_point() -> None:
    blk = simulate(load_plan("paper-fig2", ["duration_s=1", "noise.pressure_sd_bar=0"]))
    prm = PlantParams()
    assert blk.plant["valve_angle_deg"][0] == pytest.approx(prm.angle_for_pressure_deg(2.0))
    assert blk.state["pressure_bar"][0] == pytest.approx(2.0, abs=1e-9)
    # the default play has no transport delay; the pure delay starts in the up direction
    assert math.isclose(blk.plant["delay_s"][0], prm.transport_delay_s, abs_tol=1e-4)
    pure = simulate(load_plan("paper-fig2", ["duration_s=0.1", "plant.delay_model=pure"]))
    assert math.isclose(pure.plant["delay_s"][0], prm.delay_up_s, abs_tol=1e-4)


@pytest.mark.parametrize("model", list(DelayModel))
def test_every_delay_model_goes_from_its_name_to_the_kernel_s_code(model: DelayModel) -> None:
    src = SimSource(load_plan("paper-fig2", [*SHORT, f"plant.delay_model={model.label}"]))
    assert src.params.delay_model is model
    assert src.metadata["delay_model"] == model.label
    assert src._p[K.P_DELAY_MODEL] == float(model)
    assert np.isfinite(simulate(src.plan).state["pressure_bar"]).all()


OPEN_LOOP = {"kind": "open_loop", "voltage_schedule": [[0.0, 3.0]]}
PID = {"kind": "pid", "kp_v_per_bar": 1.0, "ki_v_per_bar_s": 2.0, "inner_kp_v_per_deg": 3.0}


@pytest.mark.parametrize(
    ("table", "kind"),
    [({}, ControllerKind.SMC), (PID, ControllerKind.PID), (OPEN_LOOP, ControllerKind.OPEN_LOOP)],
)
def test_every_controller_kind_packs_its_typed_gains(table: dict, kind: ControllerKind) -> None:
    plan = parse_plan({"duration_s": 0.05, "controller": table})
    assert plan.controller_kind == kind.label
    c = controller_vector(plan.gains, PlantParams(), sample_rate_hz=plan.sample_rate_hz)
    assert c[K.C_KIND] == float(kind) and c[K.C_UMAX] == 14.0
    if kind is ControllerKind.PID:
        assert (c[K.C_KP], c[K.C_KI], c[K.C_KD], c[K.C_INNER]) == (1.0, 2.0, 0.0, 3.0)
    else:
        assert c[K.C_KP] == c[K.C_KI] == c[K.C_INNER] == 0.0
    assert np.isfinite(simulate(plan).state["voltage_v"]).all()


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: SmcGains(E=-1.0), r"controller\.E: must be >= 0"),
        (lambda: SmcGains(u_max_v=0.0), r"controller\.u_max_v: must be > 0"),
        (lambda: SmcGains(a=math.inf), r"controller\.a: must be finite"),
        (lambda: SmcGains(sign_zero="half"), r"expected 'zero' or 'one'"),
        (lambda: PidGains(kp_v_per_bar=1, ki_v_per_bar_s=-2, inner_kp_v_per_deg=1), "ki_v"),
        (lambda: OpenLoopGains(voltage_schedule=((1.0, 2.0),)), "first entry must be at time 0"),
    ],
)
def test_gains_built_by_hand_are_validated_too(build: object, message: str) -> None:
    with pytest.raises(PlanError, match=message):
        build()  # type: ignore[operator]
