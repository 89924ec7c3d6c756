"""Stage 8, section changes: simulated site-specific trials (the project's simulator,
sections closed and reopened at several pump speeds), written with the project's writer;
the report, its JSON and table, and the Rerun lane."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from pipeline.analyse import analyse
from pipeline.report_table import render_report
from pipeline.stages._check import Status
from pipeline.stages.sections import SECTION_COLUMNS, SectionParams, section_changes
from pipeline.viewer import show_analysis
from tests.support.rrd import Recording
from tests.support.simulated import simulate

# 7 sections at 3 bar: close one at 3 s, reopen it at 6 s, close two at 9 s, reopen at 12 s
SCHEDULE = "nozzles.schedule=[[0.0, 127], [3.0, 63], [6.0, 127], [9.0, 31], [12.0, 127]]"
SETS = ["duration_s=15", SCHEDULE]


@pytest.fixture(scope="module", params=[600.0, 690.0, 800.0], ids=lambda r: f"{r:g}rpm")
def site_log(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("sections") / "site.mcap"
    return simulate(path, "site-specific", [*SETS, f"pump.schedule=[[0.0, {request.param}]]"])


def test_each_change_has_its_excursion_and_recovery(site_log) -> None:
    res = section_changes(site_log)
    assert [c.number for c in res] == [1, 2, 3, 4]
    np.testing.assert_allclose([c.time_s for c in res], [3.0, 6.0, 9.0, 12.0], atol=2e-3)
    assert [(c.open_before, c.open_after) for c in res] == [(7, 6), (6, 7), (7, 5), (5, 7)]
    assert all(c.setpoint_bar == pytest.approx(3.0) for c in res)
    # closing sections raises the pressure, opening them lowers it; two sections more so
    exc = [c.excursion_bar for c in res]
    assert exc[0] > 0 > exc[1] and exc[2] > exc[0] > 0 and exc[3] < exc[1] < 0
    for c in res:
        assert c.excursion_pct == pytest.approx(100.0 * c.excursion_bar / 3.0)
        assert abs(c.excursion_bar) > c.band_bar == pytest.approx(0.06)
        assert c.recovered is True and c.in_band_before is True and c.reason is None
        assert 0.0 < c.excursion_time_s < c.recovery_time_s < 2.5
    assert [c.status for c in res.checks()] == [Status.PASS] * 4
    frame = res.to_dataframe()
    assert list(frame.columns) == list(SECTION_COLUMNS) and len(frame) == 4
    json.dumps(res.to_dict(), allow_nan=False)


def test_a_change_too_close_to_the_next_does_not_recover(tmp_path: Path) -> None:
    # two sections closed, and the next change 0.15 s later: still out of the band then;
    # the last change leaves 0.3 s of log: null with the reason
    sets = [
        "duration_s=6.3",
        "nozzles.schedule=[[0.0, 127], [3.0, 31], [3.15, 127], [6.0, 63]]",
    ]
    log = simulate(tmp_path / "close.mcap", "site-specific", sets)
    res = section_changes(log)
    assert [c.recovered for c in res] == [False, True, None]
    assert "bar band 0.1" in str(res[0].reason) and "at the next change" in str(res[0].reason)
    assert "where the data end: cannot tell" in (res[2].reason or "")
    assert [c.status for c in res.checks()] == [Status.FAIL, Status.PASS, Status.SKIP]
    # in a band wide enough to hold it, 0.15 s is too short to tell
    wide = section_changes(log, params=SectionParams(band_frac=0.5))
    assert wide[0].recovered is None and "only 0.1" in str(wide[0].reason)
    assert wide[1].recovery_time_s == 0.0


def test_no_section_change_gives_an_empty_result(tmp_path: Path) -> None:
    log = simulate(tmp_path / "fig2.mcap", "paper-fig2", ["duration_s=4"])
    res = section_changes(log)
    assert len(res) == 0 and res.to_dict()["changes"] == [] and res.checks() == []


def test_report_json_table_and_rerun(tmp_path: Path) -> None:
    log = simulate(tmp_path / "site.mcap", "site-specific", SETS)
    report = analyse(log, raise_errors=True)
    doc = report.to_dict()
    changes = doc["sections"]["changes"]
    assert len(changes) == 4 and all(c["recovered"] is True for c in changes)
    names = [c["name"] for c in doc["checks"] if c["name"].startswith("section change")]
    assert names[0] == "section change 1 at 3.00 s (7→6 open)" and len(names) == 4
    frame = report.to_dataframe()
    rows = frame[(frame.section == "sections.changes") & (frame.metric == "excursion_bar")]
    assert list(rows["item"]) == [1, 2, 3, 4]
    console = Console(width=160, record=True)
    console.print(render_report(report))
    text = console.export_text()
    assert "Section changes" in text and "7→5" in text
    rrd = tmp_path / "site.rrd"
    show_analysis(log, report, rrd=rrd)
    rec = Recording(rrd)
    lane = [s[0] for s in rec.lists("/findings/sections", "StateChange:state")]
    assert len(lane) == 8  # a change and its recovery, four times
    assert lane[0].startswith("sections 7→6 open: excursion +")
    assert lane[1].startswith("sections 7→6 open: recovered in ")
    times = rec.times_ns("/findings/sections")
    assert times[0] == pytest.approx(3e9, abs=2e6)
