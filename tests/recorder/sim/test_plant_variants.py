"""The bundled plant variants (docs/simulator.md, "How much the default plant decides"):
each is its paper figure with only the plant changed, and the one claim that matters most
holds on a short run: on the paper-like slow motor E = 7 stops off its set point, on the
default plant it does not."""

from __future__ import annotations

import numpy as np
import pytest

from recorder.sim import simulate
from trials.plans import bundled_plan_names, load_plan

VARIANTS = {
    "paper-fig2-slow-motor": "paper-fig2",
    "paper-fig3-slow-motor": "paper-fig3",
    "paper-fig2-compliance": "paper-fig2",
    "paper-fig3-compliance": "paper-fig3",
    "paper-fig2-pure": "paper-fig2",
    "paper-fig3-pure": "paper-fig3",
}


@pytest.mark.parametrize(("variant", "figure"), VARIANTS.items())
def test_a_variant_is_its_figure_with_another_plant(variant: str, figure: str) -> None:
    assert variant in bundled_plan_names()
    mine, theirs = dict(load_plan(variant).raw), dict(load_plan(figure).raw)
    assert mine.pop("name") == variant and theirs.pop("name") == figure
    assert "docs/simulator.md" in mine.pop("description")
    theirs.pop("description")
    plant, base_plant = mine.pop("plant"), theirs.pop("plant")
    assert mine == theirs  # same controller, schedules, seed, noise
    assert plant["model"] == base_plant["model"] and plant != base_plant


def _offset_after_a_step_bar(name: str) -> float:
    # One 2 -> 3 bar step at 1 s, 5 s to settle; the mean of the last 0.5 s holds 11.5
    # periods of the 23 Hz ripple, so what is left of it is far below the 0.1 bar asked.
    plan = load_plan(name, ["duration_s=6", "setpoint.schedule=[[0, 2.0], [1.0, 3.0]]"])
    pressure_bar = simulate(plan).state["pressure_bar"]
    return float(abs(3.0 - np.mean(pressure_bar[-500:])))


def test_the_slow_motor_stops_e7_off_its_set_point_the_default_does_not() -> None:
    assert _offset_after_a_step_bar("paper-fig2") < 0.02
    assert _offset_after_a_step_bar("paper-fig2-slow-motor") > 0.1
