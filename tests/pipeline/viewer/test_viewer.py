"""pipeline.viewer.show_analysis / show_runs: .rrd files read back, never a viewer."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.analyse import analyse
from pipeline.report import RESULT_NAMES, Report
from pipeline.viewer import LOG_TIME, PLANT_VIEWS, TIME_VIEWS, show_analysis, show_runs
from tests.support.rrd import Recording, synthetic_log
from trials.contract import PLANT_FIELDS, STATE_FIELDS
from trials.errors import TrialError


@pytest.fixture(scope="module")
def log_and_rrd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Report, Recording]:
    log = synthetic_log()
    report = analyse(log, raise_errors=True)
    path = tmp_path_factory.mktemp("viewer") / "run.rrd"
    show_analysis(log, report, rrd=path)
    return log, report, Recording(path)


def test_topic_entities_hold_the_logs_values_on_its_own_times(log_and_rrd: Any) -> None:
    log, _, rec = log_and_rrd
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
    *_, rec = log_and_rrd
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
    show_analysis(log, None, rrd=tmp_path / "rig.rrd")
    rec = Recording(tmp_path / "rig.rrd")
    assert "/sprayer/plant" not in rec.temporal
    assert not [s for s in rec.blueprint_text if s.startswith("plant:")]
    assert "Delay in effect (s)" not in rec.blueprint_text
    assert rec.rows("/sprayer/state") == len(log.state)


def test_steps_get_their_band_and_markers_on_the_trace(log_and_rrd: Any) -> None:
    log, report, rec = log_and_rrd
    (m,) = report.settling
    band_t = rec.times_ns("/pressure/settling_band_bar")
    np.testing.assert_array_equal(band_t, [5_000_000_000, round(log.duration_s * 1e9)])
    b = rec.temporal["/pressure/settling_band_bar"][0]
    band = b.column(b.schema.get_field_index("Scalars:scalars")).to_pylist()
    low, high = m.band_centre_bar - m.band_bar, m.band_centre_bar + m.band_bar
    np.testing.assert_allclose(band, [[low, high]] * 2)
    t_s = log.seconds(log.state.time_ns)
    for entity, expected_s in (
        ("at_reaction_bar", m.reaction_at_s),
        ("at_rise_end_bar", m.rise_end_at_s),
        ("at_settled_bar", m.settled_at_s),
    ):
        got = rec.times_ns(f"/pressure/{entity}") * 1e-9
        np.testing.assert_allclose(got, [expected_s], atol=1e-9)
        value = rec.values(f"/pressure/{entity}", "Scalars:scalars")
        np.testing.assert_allclose(value, np.interp(got, t_s, log.state["pressure_bar"]))
    # the log's response, 2 + (1 − exp(−x/0.3)) after a 0.2 s dead time, reaches 90 % of
    # its change at x = 0.3·ln 10
    assert m.rise_end_at_s == pytest.approx(5.2 + 0.3 * np.log(10), abs=0.01)
    phases = [s[0] for s in rec.lists("/findings/steps", "StateChange:state")]
    assert phases == [f"2.00→3.00 bar: {p}" for p in ("reacting", "rising", "settling", "settled")]
    np.testing.assert_allclose(
        rec.times_ns("/findings/steps") * 1e-9,
        [m.time_s, m.reaction_at_s, m.rise_end_at_s, m.settled_at_s],
        atol=1e-9,
    )


def test_findings_lanes_sit_where_they_occur(log_and_rrd: Any) -> None:
    log, report, rec = log_and_rrd
    (window,) = report.limit_cycle.windows
    lc = rec.lists("/findings/limit_cycle", "StateChange:state")
    assert lc == [[f"no limit cycle ({window.reason})"], [""]]
    end_ns = report.steps[0].end_ns - log.start_ns  # the steady part ends with its step
    start_ns = end_ns - round(window.steady_s * 1e9)
    np.testing.assert_array_equal(rec.times_ns("/findings/limit_cycle"), [start_ns, end_ns])
    quality = [s[0] for s in rec.lists("/findings/data_quality", "StateChange:state")]
    assert quality == ["data ok", "gap: 100 ticks lost", "data ok"]
    assert rec.times_ns("/findings/data_quality")[1] == 7_999_000_000
    chat = rec.lists("/findings/chattering", "StateChange:state")
    assert chat == [[f"switching, not in pressure: {report.chattering.reason}"]]
    # the chattering stage's switching rate as it gives it: 125 Hz in the synthetic log
    rate = report.chattering.switching_rate
    hz = rec.values("/findings/u_switching_hz", "Scalars:scalars")
    np.testing.assert_array_equal(hz, rate.rate_hz)
    np.testing.assert_allclose(rec.times_ns("/findings/u_switching_hz") * 1e-9, rate.time_s)
    assert np.median(hz) == pytest.approx(125.0, abs=2.0)
    lane = [s[0] for s in rec.lists("/findings/sections", "StateChange:state")]
    assert lane[0].startswith("sections 7→4 open: excursion +0.000 bar")


def test_events_nozzles_and_the_markdown_report(log_and_rrd: Any) -> None:
    _, report, rec = log_and_rrd
    texts = [s[0] if isinstance(s, list) else s for s in rec.lists("/events", "TextLog:text")]
    assert "fault: pretend" in texts
    assert any(t.startswith("gap: 100 ticks lost") for t in texts)
    lanes = rec.lists("/nozzles/sections", "StateChange:state")
    assert lanes[1] == ["open", "open", "closed", "closed", "open", "open", "closed"]
    doc = rec.lists("/report", "TextDocument:text", static=True)[0]
    doc = doc[0] if isinstance(doc, list) else doc
    for needle in ("## Steps", "## Pump harmonics", *(c.name for c in report.checks())):
        assert needle in doc


def test_pump_psd_peaks_at_the_logs_pump_line_with_harmonics_marked(log_and_rrd: Any) -> None:
    _, report, rec = log_and_rrd
    psd = rec.static["/pump/psd/pressure_psd_db"][0]
    values = np.array(
        psd.column(psd.schema.get_field_index("BarChart:values"))[0][0]["buffer"].as_py()
    )
    freqs = np.array(
        psd.column(psd.schema.get_field_index("BarChart:abscissa"))[0][0]["buffer"].as_py()
    )
    # the pump stage's own PSD, cut to the band shown (6.5 × its fundamental)
    shown = report.pump.psd.freq_hz <= 6.5 * report.pump.fundamental_hz
    np.testing.assert_allclose(freqs, report.pump.psd.freq_hz[shown], rtol=1e-6)
    band = freqs > 5  # above the step's own low-frequency content
    peak_hz = freqs[band][np.argmax(values[band])]
    assert peak_hz == pytest.approx(17.3, abs=freqs[1] - freqs[0])
    marks = {e: rec.static[e][0] for e in rec.static if e.startswith("/pump/psd/harmonic_")}
    assert "/pump/psd/harmonic_1_at_17.30_Hz_0.0400_bar" in marks
    at_hz = []
    for chart in marks.values():
        col = chart.column(chart.schema.get_field_index("BarChart:abscissa"))
        at_hz += col[0][0]["buffer"].as_py()
    expected = [h.freq_hz for h in report.pump.harmonics if h.freq_hz <= freqs[-1]]
    np.testing.assert_allclose(sorted(at_hz), sorted(expected), rtol=1e-6)
    assert "/pump/spectrogram_db" in rec.static
    assert 0 < rec.rows("/pump/psd_at_cursor_db") <= 12
    np.testing.assert_allclose(
        rec.times_ns("/pump/fundamental_hz") * 1e-9, [p.time_s for p in report.pump.tracking]
    )


def _failed_everywhere(log: Any) -> Report:
    """The report of an analysis in which every stage failed: the log's part only."""
    report = analyse(log, raise_errors=True)
    errors = {name: "RuntimeError: failed" for name in RESULT_NAMES}
    return dataclasses.replace(report, **dict.fromkeys(RESULT_NAMES), errors=errors)


@pytest.mark.parametrize("failed", [False, True], ids=["no report", "every stage failed"])
def test_missing_results_show_less_not_fail(tmp_path: Path, failed: bool) -> None:
    log = synthetic_log(duration_s=3.0, gap_at_s=None)
    show_analysis(log, _failed_everywhere(log) if failed else None, rrd=tmp_path / "x.rrd")
    rec = Recording(tmp_path / "x.rrd")
    assert rec.rows("/sprayer/state") == len(log.state)
    assert "/pressure/settling_band_bar" not in rec.temporal
    assert "/findings/u_switching_hz" not in rec.temporal
    assert not [e for e in rec.static if e.startswith("/pump/psd")]
    assert "/report" in rec.static


def test_several_runs_side_by_side_in_one_recording(tmp_path: Path) -> None:
    smc = synthetic_log(duration_s=3.0, gap_at_s=None, path="/a/run.mcap")
    pid = synthetic_log(duration_s=2.0, gap_at_s=None, pump_hz=21.0, path="/b/run.mcap")
    show_runs([(smc, analyse(smc)), (pid, None)], rrd=tmp_path / "both.rrd")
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
        show_analysis(log, None)
    with pytest.raises(TrialError, match="not a Rerun viewer URL"):
        show_analysis(log, None, connect="http://localhost:9876")
    with pytest.raises(TrialError, match="is not a folder"):
        show_analysis(log, None, rrd=tmp_path / "missing" / "x.rrd")
    with pytest.raises(TrialError, match="no log"):
        show_runs([], rrd=tmp_path / "x.rrd")
