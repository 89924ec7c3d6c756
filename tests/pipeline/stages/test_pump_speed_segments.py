"""A pump-speed ramp is reported as steady segments, each with its
speed and lines, and the ramp between them, never as one median speed. Simulated logs
(the project's simulator and writer) with the pump speed ramped up and down."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.stages.harmonics import pump_harmonics
from tests.support.simulated import simulate


@pytest.mark.parametrize(
    ("rpm_from", "rpm_to", "ramp_s"),
    [(690.0, 800.0, (10.0, 16.0)), (800.0, 600.0, (8.0, 12.0))],
    ids=["up", "down"],
)
def test_a_ramp_is_two_steady_speeds_and_a_ramp(
    tmp_path: Path, rpm_from: float, rpm_to: float, ramp_s: tuple[float, float]
) -> None:
    schedule = (
        f"pump.schedule=[[0.0, {rpm_from}], [{ramp_s[0]}, {rpm_from}], [{ramp_s[1]}, {rpm_to}]]"
    )
    log = simulate(
        tmp_path / "ramp.mcap",
        "paper-fig2",
        ["duration_s=26", "setpoint.schedule=[[0.0, 2.5]]", schedule],
    )
    pump = pump_harmonics(log)
    assert pump.speed_steady is False
    assert [s.kind for s in pump.speed_segments] == ["steady", "ramp", "steady"]
    first, ramp, last = pump.speed_segments
    np.testing.assert_allclose([first.shaft_rpm, last.shaft_rpm], [rpm_from, rpm_to], atol=1.0)
    np.testing.assert_allclose(
        [ramp.from_hz, ramp.to_hz], [rpm_from / 30.0, rpm_to / 30.0], atol=0.03
    )
    # the ramp's ends to within a tracking window (2 s windows, 1 s apart)
    np.testing.assert_allclose([ramp.start_s, ramp.end_s], ramp_s, atol=1.5)
    assert first.start_s <= 0.5 and last.end_s >= 25.0
    assert first.end_s <= ramp.start_s <= ramp.end_s <= last.start_s + 1e-9
    rate = (rpm_to - rpm_from) / 30.0 / (ramp_s[1] - ramp_s[0])
    np.testing.assert_allclose(ramp.rate_hz_per_s, rate, rtol=0.5)
    for seg in (first, last):  # each steady segment has its own lines
        assert seg.harmonics[0].order == 1
        np.testing.assert_allclose(seg.harmonics[0].freq_hz, seg.fundamental_hz, rtol=1e-9)
        assert seg.harmonics[0].amplitude_bar > 0.03
    (speed,) = [c for c in pump.checks() if c.name == "Pump speed"]
    assert f"ramp {rpm_from / 30:.2f}→{rpm_to / 30:.2f} Hz" in speed.detail
    assert f"({rpm_from:.0f} rpm)" in speed.detail and f"({rpm_to:.0f} rpm)" in speed.detail
    doc = pump.to_dict()
    assert [s["kind"] for s in doc["speed_segments"]] == ["steady", "ramp", "steady"]


def test_a_steady_speed_is_one_segment(tmp_path: Path) -> None:
    log = simulate(tmp_path / "steady.mcap", "paper-fig2", ["duration_s=8"])
    pump = pump_harmonics(log)
    (seg,) = pump.speed_segments
    assert seg.kind == "steady" and seg.shaft_rpm == pytest.approx(690.0, abs=0.5)
    assert seg.harmonics == pump.harmonics
    assert not [c for c in pump.checks() if c.name == "Pump speed"]
