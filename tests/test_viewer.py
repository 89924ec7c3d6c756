"""pipeline.viewer.show_analysis / show_runs: .rrd files read back, never a viewer."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viewer_rrd import Recording, synthetic_log

from pipeline.loader import load
from pipeline.viewer import LOG_TIME, PLANT_VIEWS, TIME_VIEWS, show_analysis, show_runs
from trials.contract import PLANT_FIELDS, STATE_FIELDS
from trials.errors import TrialError

STEP = {
    "time_s": 5.0,
    "end_s": 12.0,
    "from_bar": 2.0,
    "to_bar": 3.0,
    "reaction_time_s": 0.2,
    "rise_time_s": 0.66,
    "settling_time_s": 1.4,
    "settled": True,
    "band_bar": 0.02,
}
REPORT: dict[str, Any] = {
    "log": {"duration_s": 12.0, "ticks": 11900, "gaps": [{"time_s": 8.0, "duration_s": 0.1}]},
    "steps": [STEP],
    "delay": {"loop_delay_s": 0.2, "opening_s": None, "closing_s": 0.19, "quality": 0.9},
    "pump": {
        "fundamental_hz": 17.3,
        "harmonics": [
            {"order": 1, "freq_hz": 17.3, "amplitude_bar": 0.04},
            {"order": 2, "freq_hz": 34.6, "amplitude_bar": None},
        ],
        "tracking": [{"time_s": 1.0, "fundamental_hz": 17.31}, {"time_s": 2.0}],
    },
    "chattering": {"switching_hz": 125.0, "visible_in_pressure": False, "reason": "pump only"},
    "limit_cycle": {
        "detected": False,
        "windows": [{"time_s": 5.0, "steady_s": 3.5, "sustained": False, "reason": "decays"}],
    },
    "design": {"E": 7.0, "bound_theorem2": 7.85},
    "checks": [{"name": "Theorem 2: E < π/(2·h_max)", "status": "pass", "detail": "7 < 7.85"}],
    "novel_section": {"answer": 42},
}


@pytest.fixture(scope="module")
def log_and_rrd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Recording]:
    log = synthetic_log()
    path = tmp_path_factory.mktemp("viewer") / "run.rrd"
    show_analysis(log, REPORT, rrd=path)
    return log, Recording(path)


def test_topic_entities_hold_the_logs_values_on_its_own_times(log_and_rrd: Any) -> None:
    log, rec = log_and_rrd
    n = len(log.state)
    assert rec.rows("/sprayer/state") == n
    assert rec.rows("/sprayer/plant") == n
    for field in STATE_FIELDS[1:]:
        np.testing.assert_array_equal(
            rec.values("/sprayer/state", f"state:{field}"), log.state[field]
        )
    for field in PLANT_FIELDS:
        np.testing.assert_array_equal(
            rec.values("/sprayer/plant", f"plant:{field}"), log.plant[field]
        )
    # trial_time: from the log's first sample; log_time: the log's own timestamps.
    np.testing.assert_array_equal(rec.times_ns("/sprayer/state"), log.state.time_ns - log.start_ns)
    np.testing.assert_array_equal(rec.times_ns("/sprayer/state", LOG_TIME), log.state.time_ns)
    assert "state:tick" not in rec.components("/sprayer/state")


def test_the_default_blueprint_ships_with_the_recording(log_and_rrd: Any) -> None:
    _, rec = log_and_rrd
    assert len(rec.blueprints) == 1
    assert rec.blueprints[0].application_id == rec.recordings[0].application_id
    text = set(rec.blueprint_text)
    for view in TIME_VIEWS + PLANT_VIEWS:
        assert view.name in text
        for sig in view.signals:  # each line is mapped from its topic entity's field
            assert f"{sig.topic}:{sig.field}" in text
            assert sig.label in text
    assert {"Report", "Findings", "Pump spectrum: PSD (dB above floor), harmonics"} <= text


def test_a_rig_log_without_plant_truth_has_no_plant_views(tmp_path: Path) -> None:
    log = synthetic_log(with_plant=False, gap_at_s=None)
    show_analysis(log, {}, rrd=tmp_path / "rig.rrd")
    rec = Recording(tmp_path / "rig.rrd")
    assert "/sprayer/plant" not in rec.temporal
    assert not [s for s in rec.blueprint_text if s.startswith("plant:")]
    assert "Delay in effect (s)" not in rec.blueprint_text
    assert rec.rows("/sprayer/state") == len(log.state)


def test_steps_get_their_band_and_markers_on_the_trace(log_and_rrd: Any) -> None:
    log, rec = log_and_rrd
    band_t = rec.times_ns("/pressure/settling_band_bar")
    np.testing.assert_array_equal(band_t, [5_000_000_000, round(log.duration_s * 1e9)])
    b = rec.temporal["/pressure/settling_band_bar"][0]
    band = b.column(b.schema.get_field_index("Scalars:scalars")).to_pylist()
    np.testing.assert_allclose(band, [[2.98, 3.02]] * 2)
    t_s = log.seconds(log.state.time_ns)
    for entity, expected_s in (("at_reaction_bar", 5.2), ("at_settled_bar", 6.4)):
        got = rec.times_ns(f"/pressure/{entity}") * 1e-9
        np.testing.assert_allclose(got, [expected_s], atol=1e-9)
        value = rec.values(f"/pressure/{entity}", "Scalars:scalars")
        np.testing.assert_allclose(value, np.interp(got, t_s, log.state["pressure_bar"]))
    # The report gives no end of rise: the 90 % crossing of the ripple-free response,
    # 2 + (1 − exp(−x/0.3)) = 2.9 at x = 0.3·ln 10 after the 0.2 s dead time.
    rise = rec.times_ns("/pressure/at_rise_end_bar") * 1e-9
    np.testing.assert_allclose(rise, [5.2 + 0.3 * np.log(10)], atol=0.01)
    phases = [s[0] for s in rec.lists("/findings/steps", "StateChange:state")]
    assert phases == [f"2.00→3.00 bar: {p}" for p in ("reacting", "rising", "settling", "settled")]


def test_findings_lanes_sit_where_they_occur(log_and_rrd: Any) -> None:
    _, rec = log_and_rrd
    lc = rec.lists("/findings/limit_cycle", "StateChange:state")
    assert lc == [["no limit cycle (decays)"], [""]]
    np.testing.assert_array_equal(rec.times_ns("/findings/limit_cycle"), [8_500_000_000, 12e9])
    quality = [s[0] for s in rec.lists("/findings/data_quality", "StateChange:state")]
    assert quality == ["data ok", "gap: 100 ticks lost", "data ok"]
    assert rec.times_ns("/findings/data_quality")[1] == 7_999_000_000
    chat = rec.lists("/findings/chattering", "StateChange:state")
    assert chat == [["switching, not in pressure: pump only"]]
    # u switches at 125 Hz in the synthetic log: every window but those with the gap.
    hz = rec.values("/findings/u_switching_hz", "Scalars:scalars")
    assert np.median(hz) == pytest.approx(125.0, abs=2.0)


def test_events_nozzles_and_the_markdown_report(log_and_rrd: Any) -> None:
    _, rec = log_and_rrd
    texts = [s[0] if isinstance(s, list) else s for s in rec.lists("/events", "TextLog:text")]
    assert "fault: pretend" in texts
    assert any(t.startswith("gap: 100 ticks lost") for t in texts)
    lanes = rec.lists("/nozzles/sections", "StateChange:state")
    assert lanes[1] == ["open", "open", "closed", "closed", "open", "open", "closed"]
    doc = rec.lists("/report", "TextDocument:text", static=True)[0]
    doc = doc[0] if isinstance(doc, list) else doc
    # a hand-written dict is no report: the markdown has the title and the warnings only
    assert doc.startswith("# ") and "## Checks" not in doc


def test_the_markdown_report_is_the_reports(tmp_path: Path) -> None:
    samples = Path(__file__).resolve().parent.parent / "sample_logs"
    golden = json.loads((samples / "paper-fig2.golden.json").read_text())
    show_analysis(load(samples / "paper-fig2.mcap"), golden, rrd=tmp_path / "fig2.rrd")
    doc = Recording(tmp_path / "fig2.rrd").lists("/report", "TextDocument:text", static=True)[0]
    doc = doc[0] if isinstance(doc, list) else doc
    for needle in ("Theorem 2: E < π/(2·h_max)", "## Steps", "## Pump harmonics", "## Checks"):
        assert needle in doc


def test_pump_psd_peaks_at_the_logs_pump_line_with_harmonics_marked(log_and_rrd: Any) -> None:
    _, rec = log_and_rrd
    psd = rec.static["/pump/psd/pressure_psd_db"][0]
    values = np.array(
        psd.column(psd.schema.get_field_index("BarChart:values"))[0][0]["buffer"].as_py()
    )
    freqs = np.array(
        psd.column(psd.schema.get_field_index("BarChart:abscissa"))[0][0]["buffer"].as_py()
    )
    band = freqs > 5  # above the step's own low-frequency content
    peak_hz = freqs[band][np.argmax(values[band])]
    assert peak_hz == pytest.approx(17.3, abs=freqs[1] - freqs[0])
    marks = [e for e in rec.static if e.startswith("/pump/psd/harmonic_")]
    assert sorted(marks) == [
        "/pump/psd/harmonic_1_at_17.30_Hz_0.0400_bar",
        "/pump/psd/harmonic_2_at_34.60_Hz",
    ]
    assert "/pump/spectrogram_db" in rec.static
    assert 0 < rec.rows("/pump/psd_at_cursor_db") <= 12
    np.testing.assert_array_equal(rec.times_ns("/pump/fundamental_hz"), [1_000_000_000])


@pytest.mark.parametrize(
    "report",
    [
        {},
        {
            "steps": [{"time_s": None, "from_bar": 2.0}, {"time_s": 5.0, "to_bar": None}, "junk"],
            "pump": None,
            "chattering": {"visible_in_pressure": None},
            "limit_cycle": {"detected": None, "windows": None},
            "checks": None,
            "design": None,
        },
    ],
    ids=["empty", "nulls"],
)
def test_missing_keys_and_nulls_show_less_not_fail(tmp_path: Path, report: dict) -> None:
    log = synthetic_log(duration_s=3.0, gap_at_s=None)
    show_analysis(log, report, rrd=tmp_path / "x.rrd")
    rec = Recording(tmp_path / "x.rrd")
    assert rec.rows("/sprayer/state") == len(log.state)
    assert "/pressure/settling_band_bar" not in rec.temporal
    assert not [e for e in rec.static if e.startswith("/pump/psd/harmonic_")]


def test_several_runs_side_by_side_in_one_recording(tmp_path: Path) -> None:
    smc = synthetic_log(duration_s=3.0, gap_at_s=None, path="/a/run.mcap")
    pid = synthetic_log(duration_s=2.0, gap_at_s=None, pump_hz=21.0, path="/b/run.mcap")
    show_runs([(smc, REPORT), (pid, None)], rrd=tmp_path / "both.rrd")
    rec = Recording(tmp_path / "both.rrd")
    assert len(rec.recordings) == 1
    assert rec.rows("/runs/run/sprayer/state") == len(smc.state)
    assert rec.rows("/runs/run_2/sprayer/state") == len(pid.state)
    for run in ("run", "run_2"):  # both start at trial_time 0: they line up
        assert rec.times_ns(f"/runs/{run}/sprayer/state")[0] == 0
        assert f"/runs/{run}/report" in rec.static
    assert {"run", "run_2"} <= set(rec.blueprint_text)


def test_outputs_that_cannot_be_opened_are_one_clear_error(tmp_path: Path) -> None:
    log = synthetic_log(duration_s=1.0, gap_at_s=None)
    with pytest.raises(TrialError, match="nothing to show"):
        show_analysis(log, {})
    with pytest.raises(TrialError, match="not a Rerun viewer URL"):
        show_analysis(log, {}, connect="http://localhost:9876")
    with pytest.raises(TrialError, match="is not a folder"):
        show_analysis(log, {}, rrd=tmp_path / "missing" / "x.rrd")
    with pytest.raises(TrialError, match="no log"):
        show_runs([], rrd=tmp_path / "x.rrd")
