"""Stage 4, pump harmonics, on synthetic logs with known lines (none at 23 Hz)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.stages._check import Status
from pipeline.stages.harmonics import HarmonicsParams, pump_harmonics
from tests.support.ripple_logs import BAR_PER_DEG, make_log, ripple, steps_profile

AMPS = [0.05, 0.012, 0.006, 0.003, 0.002, 0.001]


def _truth_pp(f0: float, amps: list[float], seed: int) -> float:
    t = np.arange(0, 1 / f0, 1e-5)
    wave = ripple(t, f0, amps, seed=seed)
    return float(np.ptp(wave))


@pytest.mark.parametrize("f0", [15.37, 31.73, 39.2])
def test_lines_of_other_pump_speeds(f0: float) -> None:
    rng = np.random.default_rng(int(f0 * 100))
    t = np.arange(0, 10, 1e-3)
    p = steps_profile(t, [(0, 2.0), (3, 3.0), (7, 2.0)], 0.3)
    p = p + ripple(t, f0, AMPS, seed=3) + rng.normal(0, 0.005, t.size)
    r = pump_harmonics(make_log(t, p, voltage_v=4 * np.sign(rng.normal(size=t.size))))
    assert r.fundamental_hz is not None and r.reason is None
    assert abs(r.fundamental_hz - f0) < 0.01  # the brief asks for < 0.05 Hz on 10 s
    got = np.array([h.amplitude_bar for h in r.harmonics])
    np.testing.assert_allclose(got, AMPS, atol=6e-4)
    np.testing.assert_allclose(got[0], AMPS[0], rtol=0.02)  # no scalloping loss
    assert [h.order for h in r.harmonics] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(r.line_frequencies_hz(), f0 * np.arange(1, 7), rtol=1e-3)
    thd = np.sqrt(np.sum(np.square(AMPS[1:]))) / AMPS[0]
    assert r.thd == pytest.approx(thd, rel=0.05)
    assert r.ripple_pp_bar == pytest.approx(_truth_pp(f0, AMPS, 3), rel=0.05)
    assert r.shaft_rpm == pytest.approx(30 * r.fundamental_hz)  # two pistons: f0 = 2 × shaft
    assert r.speed_steady is True
    assert r.origin == "pump"  # a random ±4 V u cannot make a 0.05 bar line
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert doc["harmonics"][0]["order"] == 1 and doc["tracking"]
    assert next(c.status for c in r.checks()) is Status.PASS


def test_no_ripple_gives_null_and_reason() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 10, 1e-3)
    p = steps_profile(t, [(0, 2.0), (3, 3.0), (7, 2.0)], 0.3) + rng.normal(0, 0.005, t.size)
    r = pump_harmonics(make_log(t, p))
    assert r.fundamental_hz is None and r.ripple_pp_bar is None and r.thd is None
    assert r.reason and "no pump ripple" in r.reason
    assert r.line_frequencies_hz() == ()
    d = r.to_dict()
    assert d["fundamental_hz"] is None and d["harmonics"] == []
    assert r.checks()[0].status is Status.SKIP


def test_gaps_and_nans_do_not_bias_the_fit() -> None:
    rng = np.random.default_rng(6)
    t = np.arange(0, 10, 1e-3)
    keep = np.ones(t.size, dtype=bool)
    keep[2000:2600] = False  # 0.6 s lost
    keep[8000:8003] = False
    p = 2.4 + ripple(t, 27.31, [0.04, 0.01, 0.005], seed=1) + rng.normal(0, 0.003, t.size)
    p[4000] = np.nan
    r = pump_harmonics(make_log(t[keep], p[keep]))
    assert r.fundamental_hz == pytest.approx(27.31, abs=0.01)
    got = [h.amplitude_bar for h in r.harmonics[:3]]
    np.testing.assert_allclose(got, [0.04, 0.01, 0.005], atol=5e-4)


def test_tracking_follows_a_changing_pump_speed() -> None:
    rng = np.random.default_rng(7)
    t = np.arange(0, 20, 1e-3)
    f_inst = 18.0 + 0.5 * t  # 18 → 28 Hz
    phase = 2 * np.pi * np.cumsum(f_inst) * 1e-3
    p = 2.5 + 0.05 * np.cos(phase) + 0.01 * np.cos(2 * phase) + rng.normal(0, 0.004, t.size)
    r = pump_harmonics(make_log(t, p))
    assert r.speed_steady is False
    assert len(r.tracking) >= 15
    for tp in r.tracking:
        assert tp.fundamental_hz == pytest.approx(18.0 + 0.5 * tp.time_s, abs=0.1)
    assert r.fundamental_range_hz is not None
    lo, hi = r.fundamental_range_hz
    assert lo < 19.5 and hi > 26.5
    assert any(c.name == "Pump speed" and c.status is Status.WARN for c in r.checks())


def test_a_line_the_voltage_makes_is_not_called_the_pump() -> None:
    """u carries a 31 Hz sine that the valve integrates (eq 16) into the pressure."""
    rng = np.random.default_rng(8)
    t = np.arange(0, 10, 1e-3)
    km = 1.71
    u = 4.0 * np.sin(2 * np.pi * 31.0 * t)
    angle = 70.0 + np.cumsum(km * u) * 1e-3
    p = 2.5 + (angle - 70.0) * BAR_PER_DEG + rng.normal(0, 2e-4, t.size)
    r = pump_harmonics(make_log(t, p, voltage_v=u))
    assert r.fundamental_hz == pytest.approx(31.0, abs=0.01)
    assert r.voltage_explained_ratio == pytest.approx(1.0, rel=0.05)
    assert r.coherence_with_voltage is not None and r.coherence_with_voltage > 0.9
    assert r.origin == "control"
    assert any(c.status is Status.WARN for c in r.checks())


def test_too_short_or_too_slow_a_log_says_why() -> None:
    t = np.arange(0, 0.2, 1e-3)
    r = pump_harmonics(make_log(t, 2 + ripple(t, 30.0, [0.05])))
    assert r.fundamental_hz is None and r.reason and "gap-free" in r.reason
    t = np.arange(0, 10, 0.05)  # a 20 Hz log cannot hold an 8–80 Hz line
    meta = {"sample_rate_hz": "20", "controller": "smc"}
    r = pump_harmonics(make_log(t, 2 + 0 * t, metadata=meta))
    assert r.fundamental_hz is None and r.reason


def test_band_parameter_moves_the_search() -> None:
    rng = np.random.default_rng(9)
    t = np.arange(0, 10, 1e-3)
    p = 2 + ripple(t, 12.0, [0.03]) + ripple(t, 45.0, [0.05]) + rng.normal(0, 0.003, t.size)
    log = make_log(t, p)
    assert pump_harmonics(log).fundamental_hz == pytest.approx(45.0, abs=0.01)
    low = pump_harmonics(log, params=HarmonicsParams(band_hz=(8.0, 20.0)))
    assert low.fundamental_hz == pytest.approx(12.0, abs=0.01)


def _blocks(t_s: np.ndarray, cols: dict[str, np.ndarray], *, plant: bool):  # type: ignore[no-untyped-def]
    from trials.contract import PLANT_DTYPE, STATE_DTYPE
    from trials.source import Block

    keep = np.ones(t_s.size, dtype=bool)
    keep[4000:4250] = False  # 250 lost ticks: a real gap in `tick`
    state = np.zeros(int(keep.sum()), dtype=STATE_DTYPE)
    state["time_ns"] = 1_000_000_000 + np.round(t_s[keep] * 1e9).astype(np.int64)
    state["tick"] = np.flatnonzero(keep)
    for name, col in cols.items():
        state[name] = col[keep]
    pl = np.zeros(state.size if plant else 0, dtype=PLANT_DTYPE)
    if plant:
        pl["time_ns"] = state["time_ns"]
        pl["valve_angle_deg"] = cols["angle_meas_deg"][keep]
        pl["delay_s"] = 0.2
    # Blocks of 1000 rows, as the recorder hands them over.
    return [
        Block(state=state[i : i + 1000], plant=pl[i : i + 1000] if plant else pl[:0])
        for i in range(0, state.size, 1000)
    ]


@pytest.mark.parametrize("plant", [True, False], ids=["sim", "rig"])
def test_real_mcap_round_trip_through_writer_and_loader(tmp_path, plant: bool) -> None:  # type: ignore[no-untyped-def]
    """Stages 4–7 on a log written by the project's writer and read by its loader give
    what they give on the same arrays in memory, and the known truth."""
    from pipeline.loader import load
    from pipeline.stages.chattering import chattering
    from pipeline.stages.design import DesignParams, PlantDelay, design_check
    from pipeline.stages.limit_cycle import limit_cycle
    from recorder.writer import write_log
    from tests.support.ripple_logs import TABLE2_META

    rng = np.random.default_rng(11)
    t = np.arange(0, 12, 1e-3)
    p = 2.2 + ripple(t, 19.4, [0.03, 0.008]) + 0.04 * np.sin(2 * np.pi * 0.8 * t)
    p = p + rng.normal(0, 0.002, t.size)
    u = np.where(np.arange(t.size) % 2 == 0, 4.0, -4.0)
    cols = {
        "pressure_bar": p,
        "setpoint_bar": np.full(t.size, 2.2),
        "voltage_v": u,
        "angle_est_deg": 65.41 + p / BAR_PER_DEG,
        "angle_meas_deg": 65.41 + p / BAR_PER_DEG,
        "sliding_deg": np.zeros(t.size),
    }
    path = write_log(tmp_path / "r.mcap", _blocks(t, cols, plant=plant), metadata=TABLE2_META)
    log = load(path)
    assert (log.plant is not None) is plant
    pump = pump_harmonics(log)
    assert pump.fundamental_hz == pytest.approx(19.4, abs=0.01)
    np.testing.assert_allclose(
        [h.amplitude_bar for h in pump.harmonics[:2]], [0.03, 0.008], atol=5e-4
    )
    chat = chattering(log, pump=pump)
    assert chat.switching_hz == pytest.approx(500.0, rel=1e-3)
    assert chat.visible_in_pressure is False  # u never reached the pressure
    cyc = limit_cycle(log, [], pump=pump)
    assert cyc.detected is True and cyc.frequency_hz == pytest.approx(0.8, rel=0.01)
    assert cyc.predicted_from == ("plant delay_s (median)" if plant else "metadata h_max_s")
    design = design_check(
        log.metadata,
        plant=PlantDelay(0.23, 0.23, "identified: p.toml"),
        params=DesignParams(lmi=False),
    )
    assert design.to_dict()["passes_theorem2_plant"] is False
    # The same arrays in memory give the same results.
    keep = np.ones(t.size, dtype=bool)
    keep[4000:4250] = False
    mem = make_log(t[keep], p[keep], voltage_v=u[keep])
    assert pump_harmonics(mem).fundamental_hz == pytest.approx(pump.fundamental_hz, abs=1e-9)


@settings(max_examples=12, deadline=None)
@given(
    f0=st.floats(10.0, 45.0),
    a1=st.floats(0.02, 0.3),
    ratio=st.floats(0.0, 0.5),
    scale=st.floats(0.3, 5.0),
    level=st.floats(0.5, 5.0),
)
def test_property_lines_scale_and_do_not_move(
    f0: float, a1: float, ratio: float, scale: float, level: float
) -> None:
    """Any pump speed and amplitude: f0 found; scaling the ripple scales every amplitude
    and leaves f0; the operating level does not matter."""
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 1e-3)
    wave = ripple(t, f0, [a1, a1 * ratio], seed=2)
    noise = rng.normal(0, 0.002, t.size)
    r1 = pump_harmonics(make_log(t, level + wave + noise))
    r2 = pump_harmonics(make_log(t, level + scale * (wave + noise)))
    assert r1.fundamental_hz == pytest.approx(f0, abs=0.01)
    assert r2.fundamental_hz == pytest.approx(r1.fundamental_hz, abs=1e-3)
    assert r1.harmonics[0].amplitude_bar == pytest.approx(a1, rel=0.03)
    assert r2.harmonics[0].amplitude_bar == pytest.approx(
        scale * r1.harmonics[0].amplitude_bar, rel=1e-3
    )
    assert r2.ripple_pp_bar == pytest.approx(scale * (r1.ripple_pp_bar or 0), rel=0.01)


def test_the_psd_and_spectrogram_a_renderer_draws_hold_the_line_across_a_gap() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 20, 1e-3)
    t = t[(t < 7.0) | (t > 7.5)]  # a 0.5 s gap
    p = 2.5 + ripple(t, 31.0, [0.03, 0.005]) + rng.normal(0, 0.001, t.size)
    params = HarmonicsParams(spectrogram_window_s=1.0, spectrogram_max_hz=100.0)
    r = pump_harmonics(make_log(t, p), params=params)
    assert r.fundamental_hz == pytest.approx(31.0, abs=0.01) and r.psd is not None
    band = r.psd.freq_hz > 5.0
    peak = r.psd.freq_hz[band][np.argmax(r.psd.psd_bar2_per_hz[band])]
    assert peak == pytest.approx(31.0, abs=0.3)
    sg = r.spectrogram
    assert sg is not None and sg is r.spectrogram  # computed once, then kept
    assert sg.freq_hz[-1] <= 100.0
    assert sg.psd_bar2_per_hz.shape == (sg.freq_hz.shape[0], sg.time_s.shape[0])
    # 1.024 s windows inside each gap-free stretch (7 s and 12.5 s): 6 + 12, none across it
    assert sg.time_s.shape[0] == 18 and not np.any((sg.time_s > 6.5) & (sg.time_s < 8.0))
    peak_hz = sg.freq_hz[np.argmax(sg.psd_bar2_per_hz, axis=0)]
    np.testing.assert_allclose(peak_hz, 31.0, atol=1.0)
    few = pump_harmonics(make_log(t, p), params=HarmonicsParams(spectrogram_max_windows=5))
    assert few.spectrogram is not None and few.spectrogram.time_s.shape[0] == 5
    assert "psd" not in r.to_dict() and "spectrogram" not in r.to_dict()
    with pytest.raises(ValueError, match="spectrogram_max_windows"):
        HarmonicsParams(spectrogram_max_windows=0)


@pytest.mark.parametrize(("half", "guard", "stride"), [(12, 3, 1), (40, 6, 8), (4, 6, 1)])
def test_floor_ratios_of_many_bins_equal_one_bin_at_a_time(
    half: int, guard: int, stride: int
) -> None:
    # every bin, edges included, a stretch of zeros (floor 0) and a NaN: the one-pass
    # version the peak search uses must give exactly the numbers of the one-bin function
    from pipeline.stages._spectral import local_floor_ratio, local_floor_ratios

    psd = np.random.default_rng(3).exponential(size=300)
    psd[100:160] = 0.0
    psd[130] = 5.0
    psd[250] = np.nan
    idx = np.arange(psd.size)
    got = local_floor_ratios(psd, idx, halfwidth_bins=half, guard_bins=guard, stride=stride)
    one = [
        local_floor_ratio(psd, int(i), halfwidth_bins=half, guard_bins=guard, stride=stride)
        for i in idx
    ]
    np.testing.assert_array_equal(got, np.array(one))
