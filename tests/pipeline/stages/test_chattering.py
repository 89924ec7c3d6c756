"""Stage 5, chattering: a switching u that the motor filters, one that shakes the
pressure, and a clean u (valve from a dead zone + motor lag + integrator, eqs 1–2, 16)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from pipeline.log import TrialLog
from pipeline.stages._check import Status
from pipeline.stages.chattering import ChatteringParams, chattering
from pipeline.stages.harmonics import pump_harmonics
from tests.support.ripple_logs import BAR_PER_DEG, make_log, ripple

DT = 1e-3
T = np.arange(0, 10, DT)


def _valve(u: np.ndarray, *, tau_s: float = 0.005, km: float = 1.71, c0: float = 2.72):
    """Valve angle: dead zone (eq 17), first-order motor lag, integrator (eq 16)."""
    fd = np.where(np.abs(u) >= c0, u - c0 * np.sign(u), 0.0)
    a = np.exp(-DT / tau_s)
    speed = signal.lfilter([km * (1 - a)], [1, -a], fd)
    return 70.0 + np.cumsum(speed) * DT


def _log(u: np.ndarray, *, plant: bool, seed: int = 0) -> TrialLog:
    rng = np.random.default_rng(seed)
    x = _valve(u)
    p = 2.5 + (x - 70.0) * BAR_PER_DEG + ripple(T, 23.0, [0.04, 0.01])
    p = p + rng.normal(0, 0.003, T.size)
    return make_log(T, p, voltage_v=u, valve_angle_deg=x if plant else None)


EVERY_SAMPLE = np.where(np.arange(T.size) % 2 == 0, 4.0, -4.0)


@pytest.mark.parametrize("plant", [True, False])
def test_switching_every_sample_is_not_chattering(plant: bool) -> None:
    log = _log(EVERY_SAMPLE, plant=plant)
    c = chattering(log, pump=pump_harmonics(log))
    assert c.switching_hz == pytest.approx(500.0, rel=1e-3)
    assert c.sign_changes_per_s == pytest.approx(1000.0, rel=1e-3)
    assert c.total_variation_v_per_s == pytest.approx(8000.0, rel=1e-3)
    assert c.hf_power_ratio is not None and c.hf_power_ratio > 0.99
    assert c.dominant_hf_hz == pytest.approx(500.0, abs=1.0)
    assert c.switches is True
    assert c.visible_in_pressure is False
    if plant:
        assert c.valve_oscillation_deg is not None and c.valve_oscillation_deg < 0.001
        assert "valve moves only" in c.reason
    else:
        assert c.valve_oscillation_deg is None
        assert c.pressure_coherent_bar is not None and c.pressure_coherent_bar < 0.005
    assert c.checks()[0].status is Status.PASS
    json.dumps(c.to_dict(), allow_nan=False)


@pytest.mark.parametrize("plant", [True, False])
def test_slow_switching_that_shakes_the_pressure_is_chattering(plant: bool) -> None:
    u = 8.0 * signal.square(2 * np.pi * 40.0 * T)
    log = _log(u, plant=plant)
    c = chattering(log, pump=pump_harmonics(log))
    assert c.switching_hz == pytest.approx(40.0, rel=0.01)
    assert c.visible_in_pressure is True
    # Truth from the simulated valve: its 40 Hz wobble around the slow motion.
    x = _valve(u)[2000:8000]
    wobble = x - np.convolve(x, np.ones(25) / 25, mode="same")  # one period = 25 samples
    wobble = wobble[100:-100]
    if plant:
        assert c.valve_oscillation_deg == pytest.approx(np.ptp(wobble), rel=0.1)
    coherent = 2 * np.sqrt(2) * np.std(wobble) * BAR_PER_DEG  # a sinusoid's p-p, same rms
    assert c.pressure_coherent_bar == pytest.approx(coherent, rel=0.1)
    assert c.checks()[0].status is Status.FAIL
    assert "visible in pressure" in c.reason


def test_a_clean_u_does_not_switch() -> None:
    u = 0.5 * np.sin(2 * np.pi * 0.3 * T) + 3.0
    log = _log(u, plant=True)
    c = chattering(log, pump=pump_harmonics(log))
    assert c.switches is False and c.visible_in_pressure is False
    assert c.hf_power_ratio is not None and c.hf_power_ratio < 0.01
    assert c.switching_hz == 0.0 and c.dominant_hf_hz is None
    assert "does not switch" in c.reason


def test_pump_lines_are_left_out_of_the_hf_power() -> None:
    """A u whose only HF content is the pump ripple fed back through the observer."""
    u = 3.0 + 0.3 * np.cos(2 * np.pi * 23.0 * T) + 0.1 * np.sin(2 * np.pi * 0.2 * T)
    log = _log(u, plant=False)
    pump = pump_harmonics(log)
    assert pump.fundamental_hz == pytest.approx(23.0, abs=0.02)
    with_pump = chattering(log, pump=pump)
    without = chattering(log, pump=None)
    assert without.hf_power_ratio is not None and without.hf_power_ratio > 0.5
    assert with_pump.hf_power_ratio is not None and with_pump.hf_power_ratio < 0.01


def test_sign_changes_are_not_counted_across_a_gap() -> None:
    t = np.arange(0, 4, DT)
    u = np.where(t < 2, 5.0, -5.0)
    keep = (t < 1.9) | (t > 2.1)
    c = chattering(make_log(t[keep], 2 + 0 * t[keep], voltage_v=u[keep]), pump=None)
    assert c.sign_changes_per_s == 0.0
    assert c.total_variation_v_per_s == 0.0  # the jump happens inside the gap


def test_hysteresis_ignores_noise_around_zero() -> None:
    rng = np.random.default_rng(3)
    u = rng.normal(0, 0.01, T.size)
    log = make_log(T, 2 + 0 * T, voltage_v=u)
    assert chattering(log, pump=None).sign_changes_per_s == 0.0
    none = chattering(log, pump=None, params=ChatteringParams(hysteresis_v=0.0))
    assert none.sign_changes_per_s is not None and none.sign_changes_per_s > 100


def test_constant_u_and_short_logs_give_null_and_reason() -> None:
    c = chattering(make_log(T, 2 + 0 * T, voltage_v=np.full(T.size, 2.0)), pump=None)
    assert c.visible_in_pressure is None and "constant" in c.reason
    assert c.checks()[0].status is Status.SKIP
    t = np.arange(0, 0.5, DT)
    c = chattering(make_log(t, 2 + 0 * t, voltage_v=np.sign(np.sin(300 * t))), pump=None)
    assert c.hf_power_ratio is None and c.visible_in_pressure is None and c.reason
    assert c.switching_hz is not None  # what could be measured still is


def test_a_log_sampled_below_the_control_rate_cannot_tell(tmp_path) -> None:
    # the simulated loop switches u at 1 kHz; a logger keeping every 10th sample sees 100 Hz
    from tests.support.simulated import simulate

    sets = ["duration_s=6"]
    full = simulate(tmp_path / "full.mcap", "paper-fig2", sets)
    assert full.metadata["control_rate_hz"] == "1000"
    slow = simulate(tmp_path / "slow.mcap", "paper-fig2", sets, every=10)
    assert slow.metadata["sample_rate_hz"] == "100"
    res = chattering(slow, pump=None, params=ChatteringParams(nperseg=256))
    assert res.visible_in_pressure is None and res.switches is None
    assert "below the controller's 1000 Hz" in res.reason
    assert [c.status for c in res.checks()] == [Status.SKIP]
    # without the key the same log is judged at the log's own rate ...
    blind = simulate(
        tmp_path / "blind.mcap", "paper-fig2", sets, every=10, metadata={"control_rate_hz": None}
    )
    judged = chattering(blind, pump=None, params=ChatteringParams(nperseg=256))
    # ... and without it reads "u does not switch: no chattering", a false pass
    assert judged.switches is False and "does not switch" in judged.reason
    assert [c.status for c in judged.checks()] == [Status.PASS]
    assert chattering(full, pump=pump_harmonics(full)).visible_in_pressure is not None


def test_the_switching_rate_over_time_counts_the_stages_own_sign_changes() -> None:
    # 50 Hz square wave for 4 s, then u rests at 0: 0.5 s windows of 50 Hz, then of 0 Hz
    square = np.where(T < 4.0, 4.0 * np.sign(np.sin(2 * np.pi * 50.0 * T + 0.3)), 0.0)
    c = chattering(_log(square, plant=False), pump=None)
    rate = c.switching_rate
    assert rate is not None
    np.testing.assert_allclose(rate.time_s, np.arange(20) * 0.5)
    np.testing.assert_allclose(rate.rate_hz[:8], 50.0, atol=2.0)
    assert np.all(rate.rate_hz[8:] == 0.0)
    # one definition: its mean over the log is the stage's switching_hz
    assert float(np.mean(rate.rate_hz)) == pytest.approx(c.switching_hz, rel=0.01)
    wide = chattering(
        _log(square, plant=False), pump=None, params=ChatteringParams(rate_window_s=2.0)
    )
    assert wide.switching_rate is not None and wide.switching_rate.time_s.shape == (5,)
    with pytest.raises(ValueError, match="rate_window_s"):
        ChatteringParams(rate_window_s=0.0)
