"""Stage 1: set-point steps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.stages._check import Status
from pipeline.stages.steps import StepParams, find_steps
from tests.support.step_logs import START_NS, make_log, make_rows, staircase, write_and_load

T = np.arange(0.0, 10.0, 1e-3)


def _log(setpoint: np.ndarray, **kw: object) -> object:
    return make_log(T, pressure_bar=np.full(T.shape, 2.0), setpoint_bar=setpoint, **kw)


def test_staircase_from_nonzero_levels() -> None:
    sp = staircase(T, [1.0, 4.5, 7.25], [2.0, 3.0, 2.0, 2.75])
    steps = find_steps(_log(sp))
    assert [(w.from_bar, w.to_bar) for w in steps] == [(2.0, 3.0), (3.0, 2.0), (2.0, 2.75)]
    np.testing.assert_allclose(
        [(w.start_ns - START_NS) * 1e-9 for w in steps], [1.0, 4.5, 7.25], atol=1e-9
    )
    # each window runs to the next change, the last to the end of the log
    assert [w.end_index for w in steps[:-1]] == [w.start_index for w in steps[1:]]
    assert steps[-1].end_index == T.shape[0] and steps[-1].ends_at_log_end
    assert not steps[0].ends_at_log_end
    np.testing.assert_allclose([w.duration_s for w in steps], [3.5, 2.75, 2.749], atol=1e-9)
    d = steps.to_dicts()
    assert d[1]["time_s"] == pytest.approx(4.5) and d[1]["size_bar"] == pytest.approx(-1.0)
    json.dumps(d)  # JSON-ready
    frame = steps.to_dataframe()
    assert list(frame["to_bar"]) == [3.0, 2.0, 2.75]
    assert list(frame.columns) == list(d[0])  # STEP_COLUMNS is to_dict's keys, in order
    assert list(type(steps)(()).to_dataframe().columns) == list(d[0])  # no step: still there
    assert steps.checks()[0].status is Status.PASS


def test_ramp_merges_and_small_changes_are_ignored() -> None:
    sp = np.full(T.shape, 2.0)
    ramp = (T >= 2.0) & (T < 2.03)
    sp[ramp] = 2.0 + (T[ramp] - 2.0) / 0.03 * 1.0
    sp[T >= 2.03] = 3.0
    sp[T >= 6.0] = 3.004  # below min_change_bar: not a step
    rng = np.random.default_rng(3)
    sp += rng.uniform(-1e-4, 1e-4, T.shape)  # a noisy analogue set point
    steps = find_steps(_log(sp))
    assert len(steps) == 1
    (w,) = steps
    assert (w.start_ns - START_NS) * 1e-9 == pytest.approx(2.001, abs=1.5e-3)
    assert w.from_bar == pytest.approx(2.0, abs=1e-3) and w.to_bar == pytest.approx(3.0, abs=1e-3)
    # with no merging, the ramp is a staircase of small steps
    assert len(find_steps(_log(sp), params=StepParams(merge_s=0.0))) > 1


def test_nan_setpoints_hold_the_last_value() -> None:
    sp = staircase(T, [3.0], [2.0, 3.0])
    sp[1000:1500] = np.nan
    sp[3000] = np.nan
    steps = find_steps(_log(sp))
    assert [(w.from_bar, w.to_bar) for w in steps] == [(2.0, 3.0)]
    assert steps[0].start_index == 3001


def test_no_change_gives_no_steps() -> None:
    steps = find_steps(_log(np.full(T.shape, 2.5)))
    assert steps == ()
    assert steps.checks()[0].status is Status.SKIP


def test_gaps_at_the_onset_and_inside() -> None:
    sp = staircase(T, [3.0, 6.0], [2.0, 3.0, 2.0])
    # samples 2990..3009 lost: the change at 3.0 s falls inside the gap
    log = _log(sp, drop=slice(2990, 3010))
    steps = find_steps(log)
    assert steps[0].onset_in_gap and not steps[1].onset_in_gap
    assert len(steps[0].gaps) == 0  # the gap precedes the onset
    log2 = _log(sp, drop=slice(4000, 4100))
    steps2 = find_steps(log2)
    assert not steps2[0].onset_in_gap
    assert [g.missing_ticks for g in steps2[0].gaps] == [100]
    assert steps2[0].to_dict(origin_ns=log2.start_ns)["gaps"][0]["duration_s"] == pytest.approx(
        0.101
    )
    assert find_steps(log).checks()[0].status is Status.WARN


def test_bad_params() -> None:
    with pytest.raises(ValueError, match="min_change_bar"):
        StepParams(min_change_bar=0.0)


def test_same_steps_through_the_writer_and_loader(tmp_path: Path) -> None:
    sp = staircase(T, [1.0, 5.0], [1.5, 4.0, 2.5])
    rows, plant = make_rows(T, pressure_bar=np.full(T.shape, 2.0), setpoint_bar=sp)
    loaded = write_and_load(tmp_path / "steps.mcap", rows, plant)
    direct = find_steps(_log(sp))
    assert find_steps(loaded) == direct
