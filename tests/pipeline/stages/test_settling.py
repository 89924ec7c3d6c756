"""Stage 2: settling metrics (and the shared _filters module they stand on)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.stages import _filters as F
from pipeline.stages._check import Status
from pipeline.stages.settling import SettlingParams, settle_all
from pipeline.stages.steps import find_steps
from pipeline.timebase import timebase_of
from tests.support.step_logs import (
    fopdt,
    log_from_rows,
    make_log,
    make_rows,
    ripple,
    staircase,
    write_and_load,
)

FS = 1000.0
DEAD_S, TAU_S = 0.2, 0.15
ONSETS = [2.0, 6.0, 9.0]
LEVELS = [2.0, 3.0, 2.0, 2.5]  # from non-zero levels, up and down
T = np.arange(0.0, 12.0, 1.0 / FS)
REQUIRED = {
    "time_s",
    "from_bar",
    "to_bar",
    "reaction_time_s",
    "rise_time_s",
    "settling_time_s",
    "settled",
    "transient_time_s",
    "overshoot_pct",
    "undershoot_pct",
    "peak_bar",
    "peak_time_s",
    "steady_state_error_bar",
    "iae_bar_s",
}


def _fopdt_log(*, ripple_hz: float = 31.3, ripple_bar: float = 0.1, noise_bar: float = 0.002):
    clean = fopdt(T, onsets_s=ONSETS, levels_bar=LEVELS, dead_s=DEAD_S, tau_s=TAU_S)
    rng = np.random.default_rng(7)
    p = clean + ripple(T, freq_hz=ripple_hz, amplitude_bar=ripple_bar)
    p += noise_bar * rng.standard_normal(T.shape)
    return make_log(T, pressure_bar=p, setpoint_bar=staircase(T, ONSETS, LEVELS))


@pytest.fixture(scope="module")
def fopdt_log():
    return _fopdt_log()


@pytest.mark.parametrize("given_lines", [True, False], ids=["lines-given", "lines-estimated"])
def test_fopdt_steps_from_nonzero_levels(fopdt_log, given_lines: bool) -> None:
    # ripple at 31.3 Hz (not the rig's 23 Hz), 1 bar and 0.5 bar steps up and down
    lines = [31.3, 62.6, 93.9] if given_lines else []
    res = settle_all(fopdt_log, find_steps(fopdt_log), ripple_hz=lines)
    assert len(res) == 3
    assert ("given" if given_lines else "estimated") in res[0].ripple_removal
    rise = TAU_S * math.log(9.0)  # 10-90 % of a first-order lag
    settle = DEAD_S + TAU_S * math.log(50.0)  # within 2 % of the step size
    for m, (frm, to) in zip(res, itertools.pairwise(LEVELS), strict=True):
        assert m.settled is True and m.reason is None
        assert (m.from_bar, m.to_bar) == (frm, to)
        np.testing.assert_allclose(m.initial_bar, frm, atol=2e-3)
        np.testing.assert_allclose(m.final_bar, to, atol=2e-3)
        np.testing.assert_allclose(m.rise_time_s, rise, atol=6e-3)
        np.testing.assert_allclose(m.settling_time_s, settle, atol=0.03)
        # the transient time (pre-2021 definition) uses the peak error, here the step itself
        np.testing.assert_allclose(m.transient_time_s, settle, atol=0.03)
        # never before the true onset (the dead time), late by at most one ripple period
        assert DEAD_S <= m.reaction_time_s <= DEAD_S + 1.0 / 31.3 + 0.01
        assert m.overshoot_pct < 1.0 and m.undershoot_pct < 1.0
        assert abs(m.steady_state_error_bar) < 3e-3
        # IAE of a first-order-plus-dead-time step: |Δ|·(dead time + time constant)
        np.testing.assert_allclose(m.iae_bar_s, abs(to - frm) * (DEAD_S + TAU_S), rtol=0.05)
        assert m.peak_bar == pytest.approx(to, abs=0.01)
    assert res[0].time_s == pytest.approx(2.0)
    assert all(c.status is Status.PASS for c in res.checks())


def test_to_dict_is_json_ready_and_complete(fopdt_log) -> None:
    res = settle_all(fopdt_log, find_steps(fopdt_log))
    for d in res.to_dicts():
        assert d.keys() >= REQUIRED
        json.dumps(d, allow_nan=False)
    frame = res.to_dataframe()
    assert list(frame["to_bar"]) == LEVELS[1:]
    keys = [k for k in res.to_dicts()[0] if k != "reasons"]
    assert list(frame.columns) == keys  # SETTLING_COLUMNS is to_dict's keys, in order
    empty = settle_all(fopdt_log, type(find_steps(fopdt_log))(()))
    assert list(empty.to_dataframe().columns) == keys  # no step: the columns are there


def test_cross_check_with_python_control_step_info() -> None:
    # an underdamped, non-minimum-phase plant with dead time: overshoot and undershoot
    sys = control.tf([-0.08, 1.0], [0.02, 0.12, 1.0])
    t = np.arange(0.0, 8.0, 1.0 / FS)
    onset, dead, y0, size = 1.0, 0.1, 2.5, -1.2  # a step down from 2.5 bar
    shifted = np.clip(t - onset - dead, 0.0, None)
    _, unit = control.forced_response(sys, T=t, U=np.ones_like(t))
    resp = np.interp(shifted, t, unit) * (t >= onset + dead)
    pressure = y0 + size * resp
    log = make_log(t, pressure_bar=pressure, setpoint_bar=staircase(t, [onset], [y0, y0 + size]))
    (m,) = settle_all(log, find_steps(log), params=SettlingParams(lowpass_hz=None))
    assert "no ripple removal" in m.ripple_removal
    k0 = int(onset * FS)
    baseline = pressure[k0:] - pressure[k0 - 1]  # baseline-subtracted, as step_info wants
    ref = control.step_info(baseline, t[k0:] - t[k0])
    dt = 1.0 / FS  # step_info works on samples, ours interpolates between them
    np.testing.assert_allclose(m.rise_time_s, ref["RiseTime"], atol=1.5 * dt)
    np.testing.assert_allclose(m.settling_time_s, ref["SettlingTime"], atol=1.5 * dt)
    np.testing.assert_allclose(m.overshoot_pct, ref["Overshoot"], rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(m.undershoot_pct, ref["Undershoot"], rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(abs(m.peak_bar - y0), ref["Peak"], rtol=1e-4)
    np.testing.assert_allclose(m.peak_time_s, ref["PeakTime"], atol=1.5 * dt)
    assert m.overshoot_pct > 5.0 and m.undershoot_pct > 5.0  # the case is not trivial
    # the pre-2021 transient time uses 2 % of the peak error, which the undershoot makes
    # larger than the step: a wider band, so an earlier time
    assert m.transient_time_s is not None and m.transient_time_s <= m.settling_time_s + dt


def _scaled(scale: float, shift: float, dead: float, tau: float) -> list[float | None]:
    t = T[:6000]
    levels = [2.0 + shift, 2.0 + shift + scale]
    clean = fopdt(t, onsets_s=[2.0], levels_bar=levels, dead_s=dead, tau_s=tau, zeta=0.5)
    p = clean + scale * ripple(t, freq_hz=23.0, amplitude_bar=0.1)
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, [2.0], levels))
    (m,) = settle_all(log, find_steps(log), ripple_hz=[23.0])
    return [m.reaction_time_s, m.rise_time_s, m.settling_time_s, m.transient_time_s]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    dead=st.floats(0.0, 0.4),
    tau=st.floats(0.03, 0.3),
    scale=st.floats(0.2, 3.0) | st.floats(-3.0, -0.2),
    k=st.floats(0.3, 4.0),
    shift=st.floats(-1.5, 3.0),
)
def test_properties_scaling_and_shifting(
    dead: float, tau: float, scale: float, k: float, shift: float
) -> None:
    base = _scaled(scale, 0.0, dead, tau)
    reaction, rise, settling, _ = base
    assert None not in base
    assert settling >= rise  # type: ignore[operator]
    assert reaction >= dead - 1e-9  # type: ignore[operator]
    # scaling the step (ripple included) or shifting the level leaves the times unchanged
    np.testing.assert_allclose(_scaled(scale * k, 0.0, dead, tau), base, atol=1e-6)
    np.testing.assert_allclose(_scaled(scale, shift, dead, tau), base, atol=1e-6)


def test_sustained_oscillation_does_not_settle() -> None:
    t = T[:8000]
    levels = [2.0, 3.0]
    clean = fopdt(t, onsets_s=[2.0], levels_bar=levels, dead_s=0.2, tau_s=0.2)
    cycle = 0.15 * np.sin(2 * np.pi * 0.9 * (t - 2.2)) * (t > 2.2)  # a limit cycle
    p = clean + cycle + ripple(t, freq_hz=23.0, amplitude_bar=0.1)
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, [2.0], levels))
    (m,) = settle_all(log, find_steps(log))
    assert m.settled is False and m.settling_time_s is None
    assert "band" in m.reason
    assert m.rise_time_s is not None  # what can be measured still is
    assert m.peak_bar is not None and m.overshoot_pct is None  # no final value to overshoot
    assert m.checks()[0].status is Status.FAIL


def test_slow_response_in_a_short_window_does_not_settle() -> None:
    t = T[:5000]
    levels = [2.0, 3.0]
    p = fopdt(t, onsets_s=[2.0], levels_bar=levels, dead_s=0.2, tau_s=1.5)
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, [2.0], levels))
    (m,) = settle_all(log, find_steps(log))
    assert m.settled is False and m.settling_time_s is None
    assert m.reason is not None


def test_pressure_that_does_not_follow() -> None:
    t = T[:6000]
    log = make_log(
        t,
        pressure_bar=2.0 + 0.002 * np.random.default_rng(1).standard_normal(t.shape),
        setpoint_bar=staircase(t, [2.0], [2.0, 3.0]),
    )
    (m,) = settle_all(log, find_steps(log))
    assert m.settled is False
    assert m.rise_time_s is None and "did not follow" in m.reasons["rise_time_s"]
    assert m.steady_state_error_bar == pytest.approx(1.0, abs=0.01)
    assert m.reaction_time_s is None  # never left the pre-step band, and never 0


def test_short_steps_and_gaps_say_why() -> None:
    onsets, levels = [2.0, 2.3, 5.0, 8.0], [2.0, 3.0, 2.0, 3.0, 2.5]
    clean = fopdt(T, onsets_s=onsets, levels_bar=levels, dead_s=0.1, tau_s=0.1)
    p = clean + ripple(T, freq_hz=23.0, amplitude_bar=0.05)
    sp = staircase(T, onsets, levels)
    # step 3 (at 5.0 s) onset inside a gap; a gap 2 s into step 4 (after it settled)
    rows, plant = make_rows(T, pressure_bar=p, setpoint_bar=sp, drop=slice(4995, 5010))
    since_s = (rows["time_ns"] - rows["time_ns"][0]) * 1e-9
    log = log_from_rows(rows[(since_s < 10.0) | (since_s >= 10.2)], plant)
    res = settle_all(log, find_steps(log))
    short, _, in_gap, cut = res[0], res[1], res[2], res[3]
    assert short.settled is None and "usable window" in short.reason
    assert in_gap.settled is None and "gap" in in_gap.reason
    assert all(getattr(in_gap, k) is None for k in ("rise_time_s", "iae_bar_s", "peak_bar"))
    assert cut.settled is True and "cut by a gap" in cut.reasons["window"]
    assert cut.analysed_s < 2.1
    assert res.checks()[0].status is Status.SKIP
    for d in res.to_dicts():
        json.dumps(d, allow_nan=False)


def test_same_metrics_through_the_writer_and_loader(tmp_path: Path) -> None:
    clean = fopdt(T, onsets_s=ONSETS, levels_bar=LEVELS, dead_s=DEAD_S, tau_s=TAU_S)
    p = clean + ripple(T, freq_hz=23.0, amplitude_bar=0.08)
    r, plant = make_rows(T, pressure_bar=p, setpoint_bar=staircase(T, ONSETS, LEVELS))
    loaded = write_and_load(tmp_path / "settle.mcap", r, plant)
    log = log_from_rows(r, plant)
    direct = settle_all(log, find_steps(log))
    via_file = settle_all(loaded, find_steps(loaded))
    assert via_file.to_dicts() == direct.to_dicts()


# ---- the shared filters -------------------------------------------------------------


def test_comb_removes_the_pump_lines_and_respects_segments() -> None:
    t = np.arange(0.0, 10.0, 1.0 / FS)
    x = 2.0 + ripple(t, freq_hz=23.7, amplitude_bar=0.2)
    time_ns = np.round(t * 1e9).astype(np.int64)
    time_ns[6000:] += 50_000_000  # a 50 ms gap
    runs = timebase_of(time_ns).segments
    assert runs == (slice(0, 6000), slice(6000, 10000))
    removal = F.plan_removal(x, runs, FS)
    assert removal.kind is F.RemovalKind.ESTIMATED
    assert removal.fundamentals_hz[0] == pytest.approx(23.7, abs=0.05)
    y = F.apply_removal(x, runs, FS, removal)
    assert np.nanmax(np.abs(y - 2.0)) < 2e-3  # 0.2 bar of ripple down to < 2 mbar
    # each run on its own: half a period at each run end is NaN, not made up
    half = int(np.ceil(0.5 * FS / 23.7))
    for run in runs:
        assert np.isnan(y[run.start : run.start + half - 1]).all()
        assert np.isnan(y[run.stop - half + 1 : run.stop]).all()
        assert np.isfinite(y[run.start + half + 1 : run.stop - half - 1]).all()


def test_causal_average_never_sees_the_future() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal(500)
    y = F.moving_average(x, 43.5, causal=True)
    x2 = x.copy()
    x2[300:] += 10.0
    y2 = F.moving_average(x2, 43.5, causal=True)
    np.testing.assert_array_equal(y[:300], y2[:300])
    centred = F.moving_average(x2, 43.5)
    assert not np.allclose(centred[280:300], y[280:300] * 0 + F.moving_average(x, 43.5)[280:300])


def test_no_line_in_noise_or_in_a_clean_step() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 10.0, 1.0 / FS)
    assert F.estimate_fundamental_hz(rng.standard_normal(t.shape), FS) is None
    step = fopdt(t, onsets_s=[5.0], levels_bar=[2.0, 3.0], dead_s=0.2, tau_s=0.15)
    assert F.estimate_fundamental_hz(step, FS) is None
    removal = F.plan_removal(step, timebase_of(np.round(t * 1e9).astype(np.int64)).segments, FS)
    assert removal.kind is F.RemovalKind.LOWPASS and "low-pass" in removal.describe()
    assert F.fundamentals_of([23.0, 46.0, 69.1, 30.0]) == (23.0, 30.0)


def test_isolated_nan_samples_are_bridged_and_long_runs_split() -> None:
    clean = fopdt(T, onsets_s=ONSETS, levels_bar=LEVELS, dead_s=DEAD_S, tau_s=TAU_S)
    p = clean + ripple(T, freq_hz=23.0, amplitude_bar=0.1)
    rng = np.random.default_rng(11)
    p[rng.choice(np.arange(100, T.shape[0] - 100), 40, replace=False)] = np.nan
    p[7500:7600] = np.nan  # 0.1 s of bad data 1.5 s into step 2
    log = make_log(T, pressure_bar=p, setpoint_bar=staircase(T, ONSETS, LEVELS))
    res = settle_all(log, find_steps(log))
    assert res.filled_samples >= 40
    assert res[0].settled is True and res[2].settled is True
    assert res[0].settling_time_s == pytest.approx(DEAD_S + TAU_S * math.log(50.0), abs=0.03)
    assert "cut by a gap or invalid data" in res[1].reasons["window"]


def _pump_ramp(t: np.ndarray, f_from_hz: float, f_to_hz: float, amplitude_bar: float):
    """|sin| ripple whose fundamental sweeps linearly (a pump speed profile)."""
    f = f_from_hz + (f_to_hz - f_from_hz) * t / t[-1]
    phase = 2.0 * np.pi * np.cumsum(f) / FS
    return amplitude_bar * (np.abs(np.sin(0.5 * phase)) - 2.0 / np.pi)


@pytest.mark.parametrize("given", [(), (24.0, 48.0)], ids=["estimated", "given-constant"])
def test_a_changing_pump_speed_is_tracked(given: tuple[float, ...]) -> None:
    t = np.arange(0.0, 30.0, 1.0 / FS)
    onsets, levels = [4.0, 12.0, 20.0], [2.0, 3.0, 2.0, 3.5]
    clean = fopdt(t, onsets_s=onsets, levels_bar=levels, dead_s=DEAD_S, tau_s=TAU_S)
    p = clean + _pump_ramp(t, 20.0, 28.0, 0.12)
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, onsets, levels))
    res = settle_all(log, find_steps(log), ripple_hz=given)
    assert res.removal is not None and res.removal.kind is F.RemovalKind.TRACKED
    assert "following the pump fundamental" in res[0].ripple_removal
    track = np.asarray(res.removal.track_hz)
    expected = 20.0 + 8.0 * (np.asarray(res.removal.track_index) / FS) / t[-1]
    np.testing.assert_allclose(track, expected, atol=0.15)
    for m in res:
        assert m.settled is True
        np.testing.assert_allclose(m.settling_time_s, DEAD_S + TAU_S * math.log(50.0), atol=0.03)


def test_a_step_while_the_pressure_still_moves_says_so() -> None:
    t = T[:8000]
    onsets, levels = [2.0, 2.6], [2.0, 3.0, 4.0]
    p = fopdt(t, onsets_s=onsets, levels_bar=levels, dead_s=0.1, tau_s=0.4)
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, onsets, levels))
    second = settle_all(log, find_steps(log))[1]
    assert "not steady before the step" in second.reasons["pre_step"]
    assert second.rise_time_s is None and "already" in second.reasons["rise_time_s"]
    assert second.reason == second.reasons["pre_step"]  # the caution comes first


def test_on_the_simulated_paper_fig2(tmp_path: Path) -> None:
    from pipeline.loader import load
    from recorder.sim.source import SimSource
    from recorder.writer import write_log
    from trials.plans import load_plan

    source = SimSource(load_plan("paper-fig2", ["duration_s=30"]), block_ticks=5000)
    log = load(write_log(tmp_path / "fig2.mcap", source.blocks(), metadata=source.metadata))
    steps = find_steps(log)
    assert [(w.from_bar, w.to_bar) for w in steps] == [(2.0, 3.0), (3.0, 2.0)]
    res = settle_all(log, steps)
    # the 690 rpm two-piston pump: 23 Hz, found in the pressure itself
    assert res.removal is not None and res.removal.kind is F.RemovalKind.ESTIMATED
    assert res.removal.fundamentals_hz[0] == pytest.approx(23.0, abs=0.01)
    assert log.plant is not None
    transport_s = float(np.min(log.plant["delay_s"]))
    for m in res:
        assert m.settled is True and m.settling_time_s < 5.0  # E = 7 settles within 5 s (the paper)
        # the pressure cannot react before the valve's motion reaches the return line
        assert m.reaction_time_s > transport_s
        assert abs(m.steady_state_error_bar) < 0.02


def test_a_step_that_settles_off_its_set_point_does_not_pass(tmp_path: Path) -> None:
    # a valve stuck in the dead zone: the pressure settles 0.13 bar short of a 1 bar step
    # up and 0.04 bar past a 0.5 bar step down (stepinfo's band about y∞ calls both settled)
    reached = [2.0, 2.87, 1.96, 2.5]
    clean = fopdt(T, onsets_s=ONSETS, levels_bar=reached, dead_s=DEAD_S, tau_s=TAU_S)
    p = clean + ripple(T, freq_hz=23.0, amplitude_bar=0.08)
    r, plant = make_rows(T, pressure_bar=p, setpoint_bar=staircase(T, ONSETS, LEVELS))
    log = write_and_load(tmp_path / "offset.mcap", r, plant)
    res = settle_all(log, find_steps(log))
    assert [m.settled for m in res] == [True, True, True]
    assert [m.on_setpoint for m in res] == [False, False, True]
    np.testing.assert_allclose([m.setpoint_error_bar for m in res], [0.13, 0.04, 0.0], atol=3e-3)
    statuses = [c.status for c in res.checks()]
    assert statuses == [Status.FAIL, Status.FAIL, Status.PASS]
    details = [c.detail for c in res.checks()]
    assert "0.130 bar short of the set point" in details[0]
    assert "0.040 bar beyond the set point" in details[1]
    assert res[0].to_dict()["setpoint_band_bar"] == pytest.approx(0.02)
    # a tighter band about the set point is a parameter
    loose = settle_all(log, find_steps(log), params=SettlingParams(setpoint_frac=0.15))
    assert [m.on_setpoint for m in loose] == [True, True, True]


def test_on_setpoint_is_null_when_the_step_did_not_settle() -> None:
    t = np.arange(0.0, 12.0, 1.0 / FS)
    p = fopdt(t, onsets_s=ONSETS, levels_bar=LEVELS, dead_s=DEAD_S, tau_s=TAU_S)
    p = p + 0.2 * np.sin(2 * np.pi * 1.3 * t) * (t > 6.0)  # oscillates after step 2
    log = make_log(t, pressure_bar=p, setpoint_bar=staircase(t, ONSETS, LEVELS))
    res = settle_all(log, find_steps(log))
    assert res[1].settled is False
    assert res[1].on_setpoint is None and res[1].setpoint_error_bar is None
