"""The delay models, the exact motor step and the integration accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from recorder.sim import DelayModel, PlantParams, simulate
from tests.support.sim_metrics import plan_from, ripple_free
from trials.plans import load_plan
from trials.source import Block


def _open_loop(schedule: list[list[float]], *, duration_s: float, extra=(), model="full") -> Block:
    return simulate(
        plan_from(
            {
                "duration_s": duration_s,
                "plant": {"model": model},
                "controller": {"kind": "open_loop", "voltage_schedule": schedule},
            },
            list(extra),
        )
    )


@pytest.mark.parametrize(("volts", "field"), [(8.0, "delay_up_s"), (-8.0, "delay_down_s")])
def test_pure_delay_holds_the_return_valve_for_exactly_h(volts: float, field: str) -> None:
    prm = PlantParams(delay_model=DelayModel.PURE)
    h_s = getattr(prm, field)
    pure = ["plant.delay_model=pure"]
    still = _open_loop([[0.0, 0.0]], duration_s=1.0, extra=pure)
    moved = _open_loop([[0.0, 0.0], [0.3, volts]], duration_s=1.0, extra=pure)
    # the valve itself moves at once...
    assert moved.plant["valve_angle_deg"][302] != still.plant["valve_angle_deg"][302]
    # ...the valve pressure not before the delay (plus the hysteresis travel, < 1 ms)
    dp = np.abs(moved.plant["valve_pressure_bar"] - still.plant["valve_pressure_bar"])
    first = np.flatnonzero(dp > 0)[0] / 1000.0
    assert 0.3 + h_s <= first <= 0.3 + h_s + 0.003
    # and the logged delay says which one applies
    assert moved.plant["delay_s"][-1] == pytest.approx(h_s, abs=2e-4)


def test_reduced_plant_is_eq20_of_the_delayed_angle() -> None:
    prm = PlantParams()
    blk = _open_loop(
        [[0.0, 0.0], [0.2, 6.0], [0.6, -6.0]],
        duration_s=1.5,
        model="reduced",
        extra=["plant.delay_model=pure", "plant.delay_up_s=0.2", "plant.delay_down_s=0.2"],
    )
    angle = blk.plant["valve_angle_deg"]
    y = blk.state["pressure_bar"]
    for k in (450, 700, 1000, 1400):
        expected = prm.pressure_for_angle_bar(angle[k - 200])
        assert y[k] == pytest.approx(expected, abs=2e-3), k


def test_compliance_winds_up_on_reversal_then_moves_at_km_fd() -> None:
    extra = ["plant.delay_model=compliance"]
    blk = _open_loop([[0.0, 8.0], [0.5, -8.0]], duration_s=1.5, extra=extra)
    angle = blk.plant["valve_angle_deg"]
    # after the reversal at 0.5 s the ball stands while the rubber is wound the other way
    turn = int(np.argmax(angle))
    stand = np.flatnonzero(np.abs(angle[turn:] - angle[turn]) < 1e-4)
    stand_s = (stand[-1] + turn) / 1000.0 - 0.5
    prm = PlantParams(delay_model=DelayModel.COMPLIANCE)
    # the motor turns at about Km·|u| (the wind-up torque goes from −c0 to +c1 in volts)
    expected_s = prm.support_windup_deg / (prm.Km_deg_per_vs * 8.0)
    assert stand_s == pytest.approx(expected_s, rel=0.25)
    none = _open_loop([[0.0, 8.0], [0.5, -8.0]], duration_s=1.5, extra=["plant.delay_model=none"])
    a = none.plant["valve_angle_deg"]
    assert np.argmax(a) <= 502  # without the support, the ball reverses at once


def test_exact_motor_matches_fine_rk2() -> None:
    # the exact step serves the direct drive (pure, none); the play is always RK2
    sched = [[0.0, 0.0], [0.1, 9.0], [0.4, 2.0], [0.5, -12.0], [0.8, 3.5]]
    pure = ["plant.delay_model=pure"]
    exact = _open_loop(sched, duration_s=1.0, extra=pure)
    rk2 = _open_loop(
        sched,
        duration_s=1.0,
        extra=[*pure, "plant.motor_integrator=rk2", "plant.motor_step_max_us=1"],
    )
    np.testing.assert_allclose(
        exact.plant["valve_angle_deg"], rk2.plant["valve_angle_deg"], atol=2e-5
    )
    np.testing.assert_allclose(
        exact.plant["motor_current_a"], rk2.plant["motor_current_a"], atol=2e-3
    )


def test_exact_backlash_matches_fine_rk2() -> None:
    # contact, leaving it, the play (held, breakaway, stop, contact) and sample-rate flips
    sched = [[0.0, 0.0], [0.1, 9.0], [0.4, 2.0], [0.5, -12.0], [0.8, 3.5], [1.2, -4.0]]
    sched += [[1.201, 4.0], [1.202, -4.0], [1.203, 4.0], [1.3, -5.0]]
    exact = _open_loop(sched, duration_s=2.0)
    rk2 = _open_loop(
        sched, duration_s=2.0, extra=["plant.motor_integrator=rk2", "plant.motor_step_max_us=1"]
    )
    angle = exact.plant["valve_angle_deg"]
    assert np.ptp(angle[500:590]) == 0.0  # the reversal at 0.5 s crosses the play first
    np.testing.assert_allclose(angle, rk2.plant["valve_angle_deg"], atol=1e-4)


def test_default_steps_are_within_5_mbar_of_a_1_us_reference() -> None:
    sets = ["duration_s=4", "setpoint.schedule=[[0.0, 2.0], [1.0, 3.0]]", "noise.pressure_sd_bar=0"]
    ref = simulate(load_plan("paper-fig2", [*sets, "plant.substeps_per_tick=1000"]))
    run = simulate(load_plan("paper-fig2", sets))
    err = np.abs(run.state["pressure_bar"] - ref.state["pressure_bar"]).max()
    assert err <= 0.005, err


@pytest.mark.parametrize("option", ["controller.a=3.0", "controller.h_hat_s=0.15"])
def test_smc_options_run_and_change_the_trajectory(option: str) -> None:
    sets = ["duration_s=3", "setpoint.schedule=[[0.0, 2.0], [0.5, 3.0]]", "noise.pressure_sd_bar=0"]
    base = simulate(load_plan("paper-fig2", sets))
    other = simulate(load_plan("paper-fig2", [*sets, option]))
    assert np.isfinite(other.state["pressure_bar"]).all()
    assert not np.array_equal(base.state["voltage_v"], other.state["voltage_v"])


def test_fewer_nozzles_raise_the_pressure_at_a_fixed_valve() -> None:
    extra = ["nozzles.schedule=[[0.0, 127], [1.0, 63]]", "plant.initial_angle_deg=69.91"]
    blk = _open_loop([[0.0, 0.0]], duration_s=2.0, extra=extra)
    # the valve pressure ripples by ±0.46 bar at 23 Hz: its mean over whole periods, away
    # from the end of the record (where the moving mean is padded)
    y = ripple_free(blk.plant["valve_pressure_bar"], pump_rpm=690.0, rate_hz=1000.0)
    assert y[900:1000].mean() == pytest.approx(2.0, abs=0.05)
    # six of seven sections at the same valve: the quasi-steady state of eqs 11–14
    prm = PlantParams()
    f_ret = prm.return_slope_per_deg * (69.91 - prm.x1_zero_deg)
    root = prm.pump_flow_m3_s / (1.0 / f_ret + (6.0 / 7.0) / prm.nozzle_resistance)
    assert root**2 / 1e5 == pytest.approx(2.169, abs=0.001)
    assert y[1850:1950].mean() == pytest.approx(root**2 / 1e5, rel=0.01)
    assert (
        blk.plant["nozzle_flow_lpm"][1900:2000].mean()
        < blk.plant["nozzle_flow_lpm"][900:1000].mean()
    )


def test_relief_valve_caps_the_pressure() -> None:
    blk = _open_loop([[0.0, 14.0]], duration_s=3.0)
    assert blk.plant["valve_angle_deg"][-1] > 90.0
    assert blk.plant["valve_pressure_bar"].max() < 7.0 + 0.5


def test_sign_zero_convention_is_recorded() -> None:
    from recorder.sim import SimSource

    assert (
        SimSource(load_plan("paper-fig2", ["controller.sign_zero=one"])).metadata["sign_zero"]
        == "one"
    )


def _stand_after_reversal_s(angle: np.ndarray, *, reversal_s: float, up_first: bool) -> float:
    turn = int(np.argmax(angle) if up_first else np.argmin(angle))
    stand = np.flatnonzero(np.abs(angle[turn:] - angle[turn]) < 1e-6)
    return float((stand[-1] + turn) / 1000.0 - reversal_s)


@pytest.mark.parametrize("up_first", [True, False])
def test_backlash_motor_crosses_the_gap_alone_then_drives_the_ball(up_first: bool) -> None:
    prm = PlantParams(delay_model=DelayModel.BACKLASH)
    v = 8.0 if up_first else -8.0
    blk = _open_loop([[0.0, v], [0.5, -v]], duration_s=1.5, extra=["plant.delay_model=backlash"])
    angle = blk.plant["valve_angle_deg"]
    stand_s = _stand_after_reversal_s(angle, reversal_s=0.5, up_first=up_first)
    # in the gap the motor meets its own friction (gap_friction_v) and, after an upward
    # motion, the extra damping: it turns at Km·(|u| − c)·factor
    factor = prm.gap_speed_factor(after_up=up_first)
    crossing_s = prm.backlash_deg / (prm.Km_deg_per_vs * (8.0 - prm.gap_friction_v) * factor)
    assert stand_s == pytest.approx(crossing_s, rel=0.05)
    speed = (angle[-1] - angle[-300]) / 0.299
    assert speed == pytest.approx(-np.sign(v) * prm.Km_deg_per_vs * (8.0 - prm.c0_v), rel=0.01)


def test_backlash_default_crosses_more_slowly_after_an_upward_motion() -> None:
    prm = PlantParams()
    assert prm.delay_model is DelayModel.BACKLASH
    assert prm.gap_speed_factor(after_up=True) < prm.gap_speed_factor(after_up=False)


def test_backlash_reduced_plant_is_a_play() -> None:
    blk = _open_loop(
        [[0.0, 6.0], [0.5, -6.0]],
        duration_s=1.2,
        model="reduced",
        extra=["plant.delay_model=backlash", "plant.backlash_deg=2.0"],
    )
    angle = blk.plant["valve_angle_deg"]
    turn = int(np.argmax(angle))
    stand = np.flatnonzero(np.abs(angle[turn:] - angle[turn]) < 1e-9)
    # the motor runs at Km·f_d(u) through the 2° play, slowed as the full plant's after an
    # upward motion
    factor = PlantParams().gap_speed_factor(after_up=True)
    expected_s = 2.0 / (1.71 * (6.0 - 2.72) * factor)
    assert (stand[-1] + turn) / 1000.0 - 0.5 == pytest.approx(expected_s, abs=0.003)
