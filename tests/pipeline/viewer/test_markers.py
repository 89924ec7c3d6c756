"""The viewer's markers are the report's numbers, on a real simulated log.

The paper-like slow motor stops E = 7 off its set point (docs/simulator.md), so the end of
the rise the settling stage measures (90 % of the *measured* change) is not where 90 % of
the set-point change lies: a viewer that found its own "end of rise" would draw it
elsewhere, or not at all. The log is written with the project's writer, analysed, sent to
an .rrd and read back; the HTML page model is checked against the same numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.analyse import analyse
from pipeline.html._model import trial_page
from pipeline.loader import load
from pipeline.viewer import show_analysis
from recorder.sim import SimSource
from recorder.writer import write_log
from tests.support.rrd import Recording
from trials.plans import load_plan

#: Less than a sample at 1 kHz: a marker must sit on the report's time, not near it.
TO_THE_SAMPLE_S = 1e-6


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Recording]:
    tmp = tmp_path_factory.mktemp("markers")
    plan = load_plan(
        "paper-fig2-slow-motor",
        ["duration_s=10", "setpoint.schedule=[[0, 2.0], [1.0, 3.0], [5.5, 2.5]]"],
    )
    source = SimSource(plan, block_ticks=5000)
    log = load(write_log(tmp / "slow.mcap", source.blocks(), metadata=source.metadata))
    report = analyse(log, raise_errors=True)
    show_analysis(log, report, rrd=tmp / "slow.rrd")
    return log, report, Recording(tmp / "slow.rrd")


def _marker_s(rec: Recording, entity: str) -> np.ndarray:
    if f"/pressure/{entity}" not in rec.temporal:
        return np.zeros(0)
    return rec.times_ns(f"/pressure/{entity}") * 1e-9


def test_a_step_ends_off_its_set_point_so_the_two_rise_ends_differ(run: Any) -> None:
    _, report, _ = run
    off = [m for m in report.settling if m.settled and m.on_setpoint is False]
    assert off, [(m.settled, m.on_setpoint, m.setpoint_error_bar) for m in report.settling]
    m = off[0]
    # where 90 % of the set-point change lies, on the (ripple-free) pressure the stage saw
    level = m.from_bar + 0.9 * (m.to_bar - m.from_bar)
    y0, y_inf = m.initial_bar, m.final_bar
    assert y0 is not None and y_inf is not None and m.rise_end_at_s is not None
    measured_90 = y0 + 0.9 * (y_inf - y0)
    assert abs(measured_90 - level) > 0.01  # the two definitions are 10 mbar apart or more


def test_each_marker_is_the_settling_stages_time(run: Any) -> None:
    log, report, rec = run
    settling = report.settling
    for entity, expected in (
        ("at_reaction_bar", [m.reaction_at_s for m in settling]),
        ("at_rise_end_bar", [m.rise_end_at_s for m in settling]),
        ("at_settled_bar", [m.settled_at_s for m in settling]),
    ):
        want = [t for t in expected if t is not None]
        assert want, entity
        np.testing.assert_allclose(_marker_s(rec, entity), want, atol=TO_THE_SAMPLE_S)
    # the rise end is where the stage's rise time ends: rise start + rise time
    for m in settling:
        if m.rise_time_s is not None:
            assert m.rise_end_at_s - m.rise_start_at_s == pytest.approx(m.rise_time_s, abs=1e-12)
    # the phases lane changes at the same times
    lane_s = rec.times_ns("/findings/steps") * 1e-9
    times = [
        t
        for m in settling
        for t in (m.time_s, m.reaction_at_s, m.rise_end_at_s, m.settled_at_s)
        if t is not None
    ]
    np.testing.assert_allclose(lane_s, sorted(times), atol=TO_THE_SAMPLE_S)
    # the band is the stage's band about its own centre
    b = rec.temporal["/pressure/settling_band_bar"][0]
    band = np.array(b.column(b.schema.get_field_index("Scalars:scalars")).to_pylist())
    want_band = [(m.band_centre_bar - m.band_bar, m.band_centre_bar + m.band_bar) for m in settling]
    np.testing.assert_allclose(band[:-1], want_band)
    # the HTML page marks the same times
    page = trial_page(log, report)
    assert [s.rise_end_s for s in page.steps] == [m.rise_end_at_s for m in settling]
    assert [s.settled_s for s in page.steps] == [m.settled_at_s for m in settling]
    assert [s.reaction_s for s in page.steps] == [m.reaction_at_s for m in settling]


def test_the_harmonic_markers_are_the_pump_stages_lines(run: Any) -> None:
    _, report, rec = run
    pump = report.pump
    assert pump.fundamental_hz == pytest.approx(23.0, abs=0.1)
    charts = {e: rec.static[e][0] for e in rec.static if e.startswith("/pump/psd/harmonic_")}
    at_hz = []
    for chart in charts.values():
        at_hz += chart.column(chart.schema.get_field_index("BarChart:abscissa"))[0][0][
            "buffer"
        ].as_py()
    shown = [h.freq_hz for h in pump.harmonics if h.freq_hz <= 6.5 * pump.fundamental_hz]
    np.testing.assert_allclose(sorted(at_hz), sorted(shown), rtol=1e-6)
    # the spectrogram is the stage's, cut to the band shown
    sg = pump.spectrogram
    assert sg is not None
    tensor = rec.static["/pump/spectrogram_db"][0]
    shape = tensor.column(tensor.schema.get_field_index("Tensor:data"))[0][0]["shape"].as_py()
    rows = int(np.count_nonzero(sg.freq_hz <= 6.5 * pump.fundamental_hz))
    assert shape == [rows, sg.time_s.shape[0]]


def test_the_switching_rate_is_the_chattering_stages(run: Any) -> None:
    _, report, rec = run
    rate = report.chattering.switching_rate
    assert rate is not None and rate.time_s.shape[0] > 0
    np.testing.assert_array_equal(rec.values("/findings/u_switching_hz", "Scalars:scalars"),
                                  rate.rate_hz)  # fmt: skip


def test_a_log_without_analysis_draws_no_marker(run: Any, tmp_path: Path) -> None:
    log, _, _ = run
    show_analysis(log, None, rrd=tmp_path / "bare.rrd")
    rec = Recording(tmp_path / "bare.rrd")
    assert not [e for e in rec.temporal if e.startswith("/pressure/at_")]
