"""What the viewer derives from a log and its report (pure helpers, no rerun)."""

from __future__ import annotations

import json

import numpy as np

from pipeline.analyse import analyse
from pipeline.report import Report
from pipeline.viewer import _data as vd
from pipeline.viewer._layout import gather, run_labels
from pipeline.viewer._markdown import report_markdown
from tests.support.paths import SAMPLES
from tests.support.rrd import synthetic_log
from trials.contract import STATE_DTYPE


def test_change_points_keep_first_last_and_every_change_nan_equal_nan() -> None:
    x = np.array([2.0, 2.0, 3.0, 3.0, np.nan, np.nan, 2.0, 2.0])
    np.testing.assert_array_equal(vd.change_points(x), [0, 2, 4, 6, 7])
    assert vd.change_points(np.zeros(0)).shape == (0,)


def test_a_step_that_does_not_settle_says_so_from_the_end_of_its_rise() -> None:
    # the log ends 1 s after a 2 → 3 bar step (τ 0.3 s after 0.2 s): it rises, never settles
    log = synthetic_log(duration_s=6.0, gap_at_s=None)
    report = analyse(log, raise_errors=True)
    (m,) = report.settling
    assert m.settled is False and m.rise_end_at_s is not None
    phases = vd.step_phases(report, end_s=log.duration_s)
    assert [(p.start_s, p.label.split(": ")[1]) for p in phases] == [
        (5.0, "reacting"),
        (m.reaction_at_s, "rising"),
        (m.rise_end_at_s, "not settled"),
    ]
    markers = vd.step_markers(
        report, time_s=log.seconds(log.state.time_ns), pressure_bar=log.state["pressure_bar"]
    )
    assert [(k.kind, k.time_s) for k in markers] == [
        ("reaction", m.reaction_at_s),
        ("rise", m.rise_end_at_s),
    ]
    # the band the pressure never stayed in is drawn as the stage gives it
    assert m.band_bar is not None and m.band_centre_bar is not None
    _t, lo, hi = vd.settling_band(report, end_s=log.duration_s)
    np.testing.assert_allclose(lo, [m.band_centre_bar - m.band_bar] * 2)
    np.testing.assert_allclose(hi, [m.band_centre_bar + m.band_bar] * 2)


def test_the_settling_band_is_the_stages_about_its_own_centre() -> None:
    log = synthetic_log(gap_at_s=None)
    report = analyse(log, raise_errors=True)
    (m,) = report.settling
    assert m.band_centre_bar == m.final_bar  # stepinfo's band is about y∞, not the set point
    t, lo, hi = vd.settling_band(report, end_s=log.duration_s)
    np.testing.assert_allclose(t, [5.0, log.duration_s])
    np.testing.assert_allclose(lo, [m.final_bar - m.band_bar] * 2)
    np.testing.assert_allclose(hi, [m.final_bar + m.band_bar] * 2)
    assert vd.settling_band(None, end_s=1.0)[0].shape == (0,)


def test_markdown_holds_the_whole_report_and_survives_nulls() -> None:
    """The Fig. 3 sample: a step that never settled (its times are null)."""
    golden = json.loads((SAMPLES / "paper-fig3.golden.json").read_text())
    report = Report.from_dict(golden)
    doc = report_markdown(report, title="run", warnings=["unfinished file"])
    assert "❌ fail" in doc and "step 1 settling (2 → 3 bar)" in doc and "unfinished file" in doc
    assert golden["steps"][0]["settling_time_s"] is None
    row = next(ln for ln in doc.splitlines() if ln.startswith("| 1 |"))  # the step's row
    assert "| — |" in row
    assert "**harmonics**" in doc and f"{golden['pump']['harmonics'][0]['freq_hz']:.4g}" in doc
    assert '"software_version"' in doc  # the analysis section, in the JSON block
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
