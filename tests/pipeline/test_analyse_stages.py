"""``analyse(log, stages=...)``: the stages named and what they need or use run, the others
do not (None, absent from ``stage_seconds``, no error), and what ran gives the numbers of
a full analysis; an unknown name is a one-line error."""

from __future__ import annotations

import pytest

from pipeline.analyse import STAGE_ORDER, analyse, select_stages
from pipeline.log import TrialLog
from tests.support.simulated import simulate
from trials.errors import EXIT_BAD_INPUT, AnalysisParamsError


@pytest.fixture(scope="module")
def pump_log(tmp_path_factory: pytest.TempPathFactory) -> TrialLog:
    """The full plant (a pump, so its lines are removed before settling), 8 s."""
    return simulate(tmp_path_factory.mktemp("stages") / "fig2.mcap", "paper-fig2", ["duration_s=8"])


def test_a_stage_brings_what_it_needs_and_uses_in_run_order() -> None:
    assert select_stages(None) == STAGE_ORDER
    assert select_stages(["all"]) == STAGE_ORDER
    assert select_stages(["design"]) == ("design",)
    assert select_stages(["limit_cycle", "design"]) == ("steps", "pump", "limit_cycle", "design")
    assert select_stages(["settling"]) == ("steps", "pump", "settling")


@pytest.mark.parametrize("names", [["settle"], [], ["steps", "all_of_them"]])
def test_an_unknown_or_missing_stage_is_one_line_of_bad_input(names: list[str]) -> None:
    with pytest.raises(AnalysisParamsError) as caught:
        select_stages(names)
    assert caught.value.exit_code == EXIT_BAD_INPUT
    assert "the stages: all, steps, pump" in str(caught.value)
    assert "\n" not in str(caught.value)


def test_the_stages_that_ran_give_the_full_analysis_numbers(pump_log: TrialLog) -> None:
    full = analyse(pump_log, workers=1, raise_errors=True)
    some = analyse(pump_log, workers=1, raise_errors=True, stages=["settling", "limit_cycle"])
    assert full.pump is not None and full.pump.fundamental_hz is not None  # a pump to remove
    assert some.analysis is not None
    assert list(some.analysis.stage_seconds) == ["steps", "pump", "settling", "limit_cycle"]
    assert some.errors == {}
    for name in ("delay", "sections", "chattering", "design"):
        assert getattr(some, name) is None
    assert some.steps is not None and full.steps is not None
    assert some.steps.to_dicts() == full.steps.to_dicts()
    assert some.pump is not None and some.pump.to_dict() == full.pump.to_dict()
    assert some.settling is not None and full.settling is not None
    assert some.settling.to_dicts() == full.settling.to_dicts()
    assert some.limit_cycle is not None and full.limit_cycle is not None
    # the closed-loop lag only sets the prediction: the verdict and its numbers are the same
    for field in ("detected", "frequency_hz", "amplitude_pp_bar"):
        assert getattr(some.limit_cycle, field) == getattr(full.limit_cycle, field)


def test_two_stage_workers_give_the_numbers_of_one(pump_log: TrialLog) -> None:
    one = analyse(pump_log, workers=1, stages=["settling", "chattering"]).to_dict()
    two = analyse(pump_log, workers=2, stages=["settling", "chattering"]).to_dict()
    for doc in (one, two):
        doc.pop("analysis")
    assert one == two


def test_an_unknown_stage_stops_before_any_stage_runs(pump_log: TrialLog) -> None:
    with pytest.raises(AnalysisParamsError, match="no stage 'harmonic'"):
        analyse(pump_log, stages=["steps", "harmonic"])
