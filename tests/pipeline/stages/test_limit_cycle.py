"""Stage 6, limit cycles: sustained vs decaying oscillations, and Theorem 2's error
dynamics ė = −E·e(t−h) (eq 24) simulated just below and just above E = π/(2h)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.stages._check import Status
from pipeline.stages.harmonics import pump_harmonics
from pipeline.stages.limit_cycle import LimitCycleParams, limit_cycle
from tests.support.ripple_logs import BAR_PER_DEG, StepWin, make_log, ripple, steps_profile

T0 = 1_700_000_000_000_000_000
T = np.arange(0, 40, 1e-3)
LEVELS = [(0.0, 2.0), (10.0, 3.0), (25.0, 2.0)]
WINS = [
    StepWin(T0 + int(a * 1e9), T0 + int(b * 1e9), 0.0, 0.0)
    for a, b in [(0, 10), (10, 25), (25, 40)]
]


def _pressure(osc: np.ndarray, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = steps_profile(T, LEVELS, 0.3)
    return base + osc + ripple(T, 23.0, [0.04, 0.01]) + rng.normal(0, 0.005, T.size)


@pytest.mark.parametrize(("shape", "f_hz"), [("sine", 1.3), ("triangle", 0.9), ("square-ish", 2.7)])
def test_sustained_oscillations_are_found(shape: str, f_hz: float) -> None:
    w = 2 * np.pi * f_hz * T
    osc = {
        "sine": 0.05 * np.sin(w),
        "triangle": 0.03 * (2 / np.pi) * np.arcsin(np.sin(w)),
        "square-ish": 0.02 * np.tanh(4 * np.sin(w)),
    }[shape]
    log = make_log(T, _pressure(osc))
    r = limit_cycle(log, WINS, pump=pump_harmonics(log))
    assert r.detected is True
    assert r.frequency_hz == pytest.approx(f_hz, rel=0.005)
    assert r.amplitude_pp_bar == pytest.approx(float(np.ptp(osc)), rel=0.08)
    assert all(w.sustained for w in r.windows)
    assert r.predicted_hz == pytest.approx(1.25)  # 1/(4 h_max), h_max = 0.2 s
    assert r.predicted_from == "metadata h_max_s"
    assert r.ratio_to_predicted == pytest.approx(f_hz / 1.25, rel=0.01)
    assert r.checks()[0].status is Status.FAIL
    json.dumps(r.to_dict(), allow_nan=False)


def test_a_decaying_oscillation_is_not_a_limit_cycle() -> None:
    osc = 0.2 * np.exp(-T / 3.0) * np.sin(2 * np.pi * 1.3 * T)
    log = make_log(T, _pressure(osc))
    r = limit_cycle(log, WINS, pump=pump_harmonics(log))
    assert r.detected is False and r.frequency_hz is None and r.amplitude_pp_bar is None
    first = r.windows[0]
    assert first.frequency_hz == pytest.approx(1.3, rel=0.01)
    assert first.decay_per_s == pytest.approx(-1 / 3.0, rel=0.15)
    assert "decaying" in first.reason
    assert r.checks()[0].status is Status.PASS


def test_no_oscillation() -> None:
    log = make_log(T, _pressure(0 * T))
    r = limit_cycle(log, WINS, pump=pump_harmonics(log))
    assert r.detected is False
    assert all(not w.sustained for w in r.windows)


def _theorem2(e_gain: float, h_s: float, duration_s: float, sat_deg: float | None) -> np.ndarray:
    """ė = −E·e(t−h) by Euler at 1 ms, e(t ≤ 0) = 0.3°; ``sat_deg`` bounds the feedback
    (the voltage limit), which turns the unstable case into a limit cycle."""
    dt, d = 1e-3, round(h_s / 1e-3)
    n = round(duration_s / dt)
    e = np.empty(n + d)
    e[: d + 1] = 0.3
    for k in range(d, n + d - 1):
        fb = e[k - d] if sat_deg is None else min(max(e[k - d], -sat_deg), sat_deg)
        e[k + 1] = e[k] - dt * e_gain * fb
    return e[d:]


@pytest.mark.parametrize("factor", [0.95, 1.05])
def test_theorem2_bound(factor: float) -> None:
    h = 0.2
    bound = math.pi / (2 * h)
    t = np.arange(0, 60, 1e-3)
    e = _theorem2(factor * bound, h, 60.0, sat_deg=0.1)
    p = 2.5 + BAR_PER_DEG * e
    log = make_log(t, p, valve_angle_deg=70 + e, delay_s=h)
    r = limit_cycle(log, [], pump=None)  # no steps: the whole log is one window
    assert r.predicted_from == "plant delay_s (median)"
    assert r.predicted_hz == pytest.approx(1 / (4 * h))
    if factor < 1:
        assert r.detected is False
    else:
        assert r.detected is True
        # Theorem 2: the marginal oscillation has ω = π/(2h) (eq 52).
        assert r.ratio_to_predicted == pytest.approx(1.0, abs=0.05)


def test_pump_lines_inside_the_band_are_notched() -> None:
    """A 12 Hz pump line lies inside the 0.2–15 Hz band: it is the pump, not a cycle."""
    rng = np.random.default_rng(4)
    p = steps_profile(T, LEVELS, 0.3) + ripple(T, 12.0, [0.05, 0.01]) + rng.normal(0, 0.003, T.size)
    log = make_log(T, p)
    pump = pump_harmonics(log)
    assert pump.fundamental_hz == pytest.approx(12.0, abs=0.01)
    assert limit_cycle(log, WINS, pump=None).detected is True  # unexcluded it looks like one
    assert limit_cycle(log, WINS, pump=pump).detected is False


def test_gaps_in_the_steady_part() -> None:
    osc = 0.05 * np.sin(2 * np.pi * 1.1 * T)
    keep = np.ones(T.size, dtype=bool)
    keep[30000:30400] = False
    keep[36000:36005] = False
    log = make_log(T[keep], _pressure(osc)[keep])
    r = limit_cycle(log, WINS, pump=pump_harmonics(log))
    assert r.detected is True
    assert r.frequency_hz == pytest.approx(1.1, rel=0.005)
    assert r.amplitude_pp_bar == pytest.approx(0.1, rel=0.05)


def test_delay_argument_and_short_windows() -> None:
    log = make_log(T, _pressure(0 * T))
    r = limit_cycle(log, WINS, pump=None, delay_s=0.15)
    assert r.predicted_hz == pytest.approx(1 / 0.6) and r.predicted_from == "argument"
    short = [StepWin(T0 + int(a * 1e9), T0 + int((a + 2) * 1e9), 0, 0) for a in (0, 2, 4)]
    r = limit_cycle(log, short, pump=None)
    assert r.detected is None and "steady part" in r.reason
    assert r.checks()[0].status is Status.SKIP
    strict = LimitCycleParams(min_steady_s=1.0)
    assert limit_cycle(log, short, pump=None, params=strict).detected is False
