"""What the viewer derives from a log and its report (pure helpers, no rerun)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.viewer import _data as vd
from pipeline.viewer._layout import gather, run_labels
from pipeline.viewer._markdown import report_markdown
from trials.contract import STATE_DTYPE


def test_change_points_keep_first_last_and_every_change_nan_equal_nan() -> None:
    x = np.array([2.0, 2.0, 3.0, 3.0, np.nan, np.nan, 2.0, 2.0])
    np.testing.assert_array_equal(vd.change_points(x), [0, 2, 4, 6, 7])
    assert vd.change_points(np.zeros(0)).shape == (0,)


def test_contiguous_segments_break_at_gaps_and_backward_times() -> None:
    t = np.array([0, 1, 2, 3, 10, 11, 12, 5, 6]) * 1_000_000
    segs = vd.contiguous_segments(t)
    assert [(s.start, s.stop) for s in segs] == [(0, 4), (4, 7), (7, 9)]


@pytest.mark.parametrize("pump_hz", [13.7, 31.0])
def test_spectrum_finds_the_line_across_gaps(pump_hz: float) -> None:
    rate = 1000.0
    t = np.arange(20_000) / rate
    keep = (t < 7.0) | (t > 7.5)  # a 0.5 s gap
    t = t[keep]
    p = (
        2.5
        + 0.03 * np.sin(2 * np.pi * pump_hz * t)
        + 0.001 * np.random.default_rng(1).standard_normal(t.shape)
    )
    spec = vd.pressure_spectrum(np.round(t * 1e9).astype(np.int64), p, max_hz=100.0)
    assert spec is not None
    assert spec.freq_hz[-1] <= 100.0
    assert spec.freq_hz[np.argmax(spec.psd_bar2_per_hz)] == pytest.approx(pump_hz, abs=0.5)
    sg = vd.pressure_spectrogram(np.round(t * 1e9).astype(np.int64), p, max_hz=100.0)
    assert sg is not None and sg.psd_bar2_per_hz.shape == (sg.freq_hz.shape[0], sg.time_ns.shape[0])
    assert np.all(np.diff(sg.time_ns) > 0)


def test_spectrum_of_too_short_a_log_is_none() -> None:
    assert vd.pressure_spectrum(np.arange(10) * 1_000_000, np.ones(10)) is None


def test_switching_rate_of_a_square_wave_and_of_a_resting_u() -> None:
    t = np.arange(4000) / 1000.0
    t_ns = np.round(t * 1e9).astype(np.int64)
    square = np.sign(np.sin(2 * np.pi * 50.0 * t + 0.3))
    _, hz = vd.switching_rate(t_ns, square, window_s=0.5)
    np.testing.assert_allclose(hz, 50.0, atol=2.0)
    resting = np.where(t < 2.0, 1.0, 0.0)  # goes to 0 once: not switching
    _, hz = vd.switching_rate(t_ns, resting, window_s=0.5)
    assert np.all(hz == 0.0)


def test_dig_tolerates_any_shape() -> None:
    report = {"pump": {"harmonics": [{"freq_hz": 23.0}], "thd": None}}
    assert vd.dig(report, "pump", "harmonics", 0, "freq_hz") == 23.0
    assert vd.dig(report, "pump", "thd") is None
    assert vd.dig(report, "pump", "harmonics", 5) is None
    assert vd.dig(report, "steps", 0) is None
    assert vd.dig(None, "x") is None


def test_settling_band_uses_the_reports_band_else_two_percent_of_the_step() -> None:
    report = {
        "steps": [
            {"time_s": 10.0, "from_bar": 2.0, "to_bar": 3.0, "band_bar": 0.05},
            {"time_s": 20.0, "from_bar": 3.0, "to_bar": 1.0},
        ]
    }
    t, lo, hi = vd.settling_band(report, end_s=30.0)
    np.testing.assert_allclose(t, [10.0, 20.0, 30.0])
    np.testing.assert_allclose(lo, [2.95, 0.96, 0.96])
    np.testing.assert_allclose(hi, [3.05, 1.04, 1.04])


def test_an_unsettled_step_says_so_from_the_end_of_its_rise() -> None:
    step = {"time_s": 1.0, "from_bar": 3.0, "to_bar": 2.0, "reaction_time_s": 0.3}
    report = {"steps": [step | {"rise_end_s": 0.8, "settled": False, "settling_time_s": None}]}
    phases = vd.step_phases(report, end_s=10.0)
    assert [(p.start_s, p.label.split(": ")[1]) for p in phases] == [
        (1.0, "reacting"),
        (1.3, "rising"),
        (1.8, "not settled"),
    ]


def test_limit_cycle_lane_covers_the_steady_part_of_each_window() -> None:
    report = {
        "steps": [{"time_s": 10.0, "end_s": 20.0}, {"time_s": 20.0, "end_s": 30.0}],
        "limit_cycle": {
            "detected": True,
            "windows": [
                {"time_s": 10.0, "steady_s": 5.0, "sustained": True, "frequency_hz": 0.86,
                 "amplitude_pp_bar": 5.33},
                {"time_s": 20.0, "steady_s": 4.0, "sustained": False, "reason": "decays"},
            ],
        },
    }  # fmt: skip
    lane = vd.limit_cycle_lane(report, end_s=30.0)
    assert [(p.start_s, p.label) for p in lane] == [
        (15.0, "limit cycle 0.86 Hz, 5.33 bar p-p"),
        (20.0, ""),
        (26.0, "no limit cycle (decays)"),
        (30.0, ""),
    ]


def test_markdown_holds_the_whole_report_and_survives_nulls() -> None:
    report = {
        "checks": [{"name": "Theorem 1", "status": "warn", "detail": "E = 7 ≥ 5"}],
        "steps": [{"time_s": 10.0, "settling_time_s": None, "overshoot_pct": 12.5}],
        "pump": {"fundamental_hz": 23.0, "harmonics": [{"order": 1, "amplitude_bar": 0.05}]},
        "delay": None,
        "extra": {"nested": [1, 2]},
    }
    doc = report_markdown(report, title="run", warnings=["unfinished file"])
    assert "⚠️ warn" in doc and "Theorem 1" in doc and "unfinished file" in doc
    assert "| 10 | — | 12.5 |" in doc
    assert "**harmonics**" in doc and "0.05" in doc
    assert '"nested"' in doc
    assert report_markdown(None, title="empty").startswith("# empty")


def test_run_labels_are_unique_and_entity_safe() -> None:
    assert run_labels(["/a/smc run.mcap", "/b/smc run.mcap", "pid.mcap"]) == [
        "smc_run",
        "smc_run_2",
        "pid",
    ]


def test_gather_joins_structured_blocks() -> None:
    a, b = np.zeros(3, STATE_DTYPE), np.zeros(2, STATE_DTYPE)
    a["tick"], b["tick"] = [0, 1, 2], [3, 4]
    np.testing.assert_array_equal(gather([a, b])["tick"], [0, 1, 2, 3, 4])
