"""A shaft-order pump line (unequal pistons) is the pump, not a limit
cycle. Simulated logs at several pump speeds, with 0.03 bar added at f/2 (two pistons)
or f/3 (three), the piston count from ``pump_pistons`` or found."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.analyse import analyse
from pipeline.stages._check import Status
from pipeline.stages.settling import settle_all
from tests.support.simulated import simulate

SETS = ["duration_s=18", "setpoint.schedule=[[0.0, 2.0], [6.0, 3.0], [12.0, 2.0]]"]
LINE_BAR = 0.03


@pytest.mark.parametrize(
    ("rpm", "pistons", "order", "declared"),
    [
        (690.0, 2, 1, "2"),  # the case: 11.5 Hz beside the 23 Hz piston line
        (800.0, 2, 1, None),  # another speed, pistons found from the spectrum
        (600.0, 3, 1, "3"),  # f/3 of a three-piston pump at 20 Hz
        (690.0, 3, 1, None),
        (690.0, 3, 2, "3"),  # 2f/3 alone
    ],
)
def test_shaft_order_lines_are_the_pump(
    tmp_path: Path, rpm: float, pistons: int, order: int, declared: str | None
) -> None:
    piston_hz = 2 * rpm / 60.0  # the simulator's two-piston |sin| line
    shaft_hz = piston_hz / pistons
    line_hz = order * shaft_hz
    log = simulate(
        tmp_path / "pump.mcap",
        "paper-fig2",
        [*SETS, f"pump.schedule=[[0.0, {rpm}]]"],
        add=lambda t: LINE_BAR * np.sin(2 * np.pi * line_hz * t + 0.3),
        metadata={"pump_pistons": declared},
    )
    report = analyse(log, raise_errors=True)
    pump = report.pump
    np.testing.assert_allclose(pump.fundamental_hz, piston_hz, atol=0.02)
    np.testing.assert_allclose(pump.shaft_hz, shaft_hz, atol=0.01)
    assert pump.pistons == pistons
    assert pump.pistons_from == ("metadata" if declared else "found")
    (found,) = [s for s in pump.shaft_lines if s.significant]
    assert found.order == order
    np.testing.assert_allclose(found.amplitude_bar, LINE_BAR, rtol=0.1)
    assert any(abs(f - line_hz) < 0.02 for f in pump.line_frequencies_hz())
    doc = report.to_dict()
    assert doc["pump"]["shaft_hz"] == pytest.approx(shaft_hz, abs=0.01)
    assert "shaft-order lines" in next(c.detail for c in report.checks() if c.name == "Pump ripple")
    settling = [c for c in report.checks() if "settling" in c.name]
    assert len(settling) == 2 and all(c.status is Status.PASS for c in settling), settling
    assert report.limit_cycle.detected is False
    if order == 1:  # (the piston comb takes 2f/3 down to 41 %, under the band)
        # the same log with the piston family alone handed to settling: the line stays and
        # steps "do not settle" (what the report said before the shaft lines were known)
        pistons_only = tuple(h.freq_hz for h in pump.harmonics)
        blind = settle_all(log, report.steps, ripple_hz=pistons_only)
        assert not all(m.settled for m in blind)
