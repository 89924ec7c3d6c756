"""What the simulator must show (the paper's figures and claims), on full-size steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recorder.sim import PlantParams, simulate
from tests.support.sim_metrics import (
    amplitude_at,
    oscillation_rad_s,
    plan_from,
    ripple_free,
    step_metrics,
)
from trials.plans import load_plan
from trials.source import Block

RATE_HZ = 1000.0
PUMP_RPM = 690.0


@pytest.fixture(scope="module")
def fig2() -> Block:
    return simulate(load_plan("paper-fig2"))


def _open_loop(volts: float, *, angle_deg: float, model: str = "full", extra=()) -> Block:
    return simulate(
        plan_from(
            {
                "duration_s": 2.0,
                "plant": {"model": model, "initial_angle_deg": angle_deg},
                "controller": {"kind": "open_loop", "voltage_schedule": [[0.0, volts]]},
            },
            list(extra),
        )
    )


# --- the reduced model is the quasi-steady state of the full one -------------------------
@pytest.mark.parametrize("angle_deg", [67.0, 69.91, 71.46, 73.5])
def test_reduced_model_is_quasi_steady_state_of_full(angle_deg: float) -> None:
    prm = PlantParams()
    full = _open_loop(0.0, angle_deg=angle_deg)
    reduced = _open_loop(0.0, angle_deg=angle_deg, model="reduced")
    eq20 = prm.pressure_for_angle_bar(angle_deg)
    # the valve holds (0 V, stiction), so the last second is the steady state
    full_mean = full.state["pressure_bar"][-1000:].mean()
    np.testing.assert_allclose(full_mean, eq20, rtol=0.01, atol=0.005)
    np.testing.assert_allclose(reduced.state["pressure_bar"][-1:], eq20, rtol=1e-9)
    # and the measured angle (eq 20 inverted) finds the valve again, to the same 1 % of
    # the pressure: the pump ripple (±0.46 bar at the valve) raises the mean pressure by
    # up to 0.6 % through the square-root flows (0.025° at 71.46°, 0.04° at 73.5°)
    slope_bar_per_deg = (
        prm.pressure_for_angle_bar(angle_deg + 0.01) - prm.pressure_for_angle_bar(angle_deg - 0.01)
    ) / 0.02
    atol_deg = max(0.01 * eq20, 0.005) / slope_bar_per_deg
    np.testing.assert_allclose(prm.angle_for_pressure_deg(full_mean), angle_deg, atol=atol_deg)
    measured = full.state["angle_meas_deg"][-1000:].mean()
    np.testing.assert_allclose(measured, angle_deg, atol=atol_deg)


def test_eq20_maps_the_papers_pressures() -> None:
    prm = PlantParams()
    assert prm.angle_for_pressure_deg(2.0) == pytest.approx(69.91, abs=0.01)
    assert prm.angle_for_pressure_deg(3.0) == pytest.approx(71.46, abs=0.01)
    for p in (0.5, 2.0, 4.5):
        assert prm.pressure_for_angle_bar(prm.angle_for_pressure_deg(p)) == pytest.approx(p)


# --- the motor -----------------------------------------------------------------------------
@pytest.mark.parametrize("volts", [-10.0, -4.0, 3.5, 6.0, 12.0])
@pytest.mark.parametrize("delay_model", ["pure", "compliance", "backlash"])
def test_unloaded_motor_moves_at_km_fd_u(volts: float, delay_model: str) -> None:
    prm = PlantParams()
    blk = _open_loop(volts, angle_deg=70.0, extra=[f"plant.delay_model={delay_model}"])
    angle = blk.plant["valve_angle_deg"]
    speed = (angle[-1] - angle[-500]) / (499 / RATE_HZ)
    expected = prm.Km_deg_per_vs * (volts - math.copysign(prm.c0_v, volts))
    assert speed == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("volts", [-2.7, -1.0, 1.5, 2.7])
def test_stiction_holds_the_valve_below_c1(volts: float) -> None:
    for model in ("backlash", "pure"):
        blk = _open_loop(volts, angle_deg=70.0, extra=[f"plant.delay_model={model}"])
        assert np.ptp(blk.plant["valve_angle_deg"]) == 0.0, model
    # direct drive: in the play (default) the motor would first cross it at
    # Km·(2.8 − 2.72 V)·0.56 = 0.08 °/s before it reaches the ball
    moving = _open_loop(math.copysign(2.8, volts), angle_deg=70.0, extra=["plant.delay_model=pure"])
    assert np.ptp(moving.plant["valve_angle_deg"]) > 0.1


# --- paper-fig2 on the full plant --------------------------------------------------------
def test_fig2_every_step_settles_within_5_s_without_sustained_oscillation(fig2: Block) -> None:
    y = ripple_free(fig2.state["pressure_bar"], pump_rpm=PUMP_RPM, rate_hz=RATE_HZ)
    steps = step_metrics(y, fig2.state["setpoint_bar"], rate_hz=RATE_HZ)
    assert [round(abs(s.size_bar), 6) for s in steps] == [1.0, 1.0]
    for s in steps:
        assert s.settling_s < 5.0, s
        # no sustained oscillation: the last 2 s stay well inside the 2 % band
        assert s.tail_ptp_bar < 0.02 * abs(s.size_bar), s


def test_fig2_pump_ripple_at_the_sensor(fig2: Block) -> None:
    # the harmonic of a two-piston pump: twice the shaft frequency (23 Hz at 690 rpm)
    freq_hz = 2 * PUMP_RPM / 60.0
    y = fig2.state["pressure_bar"][5000:10000]
    amp = amplitude_at(y, freq_hz=freq_hz, rate_hz=RATE_HZ)
    assert 0.01 <= amp <= 0.1, amp


def test_fig2_u_switches_but_the_valve_does_not_chatter(fig2: Block) -> None:
    u = fig2.state["voltage_v"][16000:20000]  # settled at 3 bar
    flips_per_s = np.count_nonzero(np.diff(np.sign(u)) != 0) / (len(u) / RATE_HZ)
    assert flips_per_s > 100.0, flips_per_s
    angle = fig2.plant["valve_angle_deg"][16000:20000]
    # what moves at the switching frequency: the angle minus its 20 ms moving mean
    trend = np.convolve(angle, np.ones(20) / 20, mode="same")
    fast = (angle - trend)[20:-20]
    assert np.ptp(fast) < 0.05, np.ptp(fast)


# --- the PID is slower than the SMC --------------------------------------------------------
def test_pid_settles_more_slowly_than_smc(fig2: Block) -> None:
    sched = "setpoint.schedule=[[0.0, 2.0], [10.0, 3.0], [20.0, 2.0]]"
    pid = simulate(load_plan("paper-fig4", [sched, "duration_s=30", "plant.initial_angle_deg=nan"]))

    def settle(b: Block) -> list[float]:
        y = ripple_free(b.state["pressure_bar"], pump_rpm=PUMP_RPM, rate_hz=RATE_HZ)
        return [s.settling_s for s in step_metrics(y, b.state["setpoint_bar"], rate_hz=RATE_HZ)]

    smc_s, pid_s = settle(fig2), settle(pid)
    for a, b in zip(smc_s, pid_s, strict=True):
        assert b > a, (smc_s, pid_s)
    # and it does settle, inside its 10 s window (3.1 s / 4.0 s measured, docs/simulator.md):
    # a PID that never settled would also pass the comparison above
    assert max(pid_s) < 8.0, pid_s


# --- Theorem 2 on the reduced model --------------------------------------------------------
def test_theorem2_below_the_bound_settles() -> None:
    blk = simulate(load_plan("theorem2"))
    y = blk.state["pressure_bar"]
    assert np.ptp(y[-10_000:]) < 0.01
    assert abs(y[-1] - 3.0) < 0.01


def test_theorem2_above_the_bound_oscillates_at_pi_over_2h() -> None:
    blk = simulate(load_plan("theorem2-above"))
    y = blk.state["pressure_bar"][-20_000:]
    assert np.ptp(y) > 0.1
    w = oscillation_rad_s(y, rate_hz=RATE_HZ)
    bound = math.pi / (2 * 0.2)
    assert abs(w - bound) / bound < 0.10, w


def test_site_specific_section_changes_are_rejected_within_2_s() -> None:
    blk = simulate(load_plan("site-specific"))
    y = ripple_free(blk.state["pressure_bar"], pump_rpm=PUMP_RPM, rate_hz=RATE_HZ)
    changes = [e for e in blk.events if e.kind == "nozzles"]
    assert len(changes) == 12
    for e in changes:
        k = e.time_ns // 1_000_000
        dev = y[k : k + 3000] - 3.0
        assert np.abs(dev).max() > 0.1, e  # the disturbance is there...
        outside = np.flatnonzero(np.abs(dev) > 0.02 * 3.0)
        assert (outside[-1] + 1) / RATE_HZ < 2.0, e  # ...and rejected


@pytest.mark.parametrize(
    ("low_bar", "high_bar", "rpm"),
    [(1.0, 2.0, 690.0), (1.5, 2.5, 690.0), (3.0, 4.0, 690.0), (2.0, 3.0, 540.0)],
)
def test_smc_settles_on_other_levels_and_pump_speeds(
    low_bar: float, high_bar: float, rpm: float
) -> None:
    sets = [
        f"setpoint.schedule=[[0.0, {low_bar}], [10.0, {high_bar}], [20.0, {low_bar}]]",
        f"pump.schedule=[[0.0, {rpm}]]",
    ]
    blk = simulate(load_plan("paper-fig2", sets))
    y = ripple_free(blk.state["pressure_bar"], pump_rpm=rpm, rate_hz=RATE_HZ)
    for s in step_metrics(y, blk.state["setpoint_bar"], rate_hz=RATE_HZ):
        assert s.settling_s < 5.0, s
        assert s.tail_ptp_bar < 0.02 * abs(s.size_bar), s
