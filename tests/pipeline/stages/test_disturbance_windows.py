"""Nozzle-section changes are disturbances: their responses are neither a limit cycle
nor a measure of the loop delay (eq 20's angle-pressure map changes with the sections)."""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.log import Series, TrialLog
from pipeline.stages.limit_cycle import limit_cycle
from tests.support.ripple_logs import make_log

FS = 1000.0


def _with_nozzle_changes(log: TrialLog, change_s: np.ndarray) -> TrialLog:
    t0 = int(log.state.time_ns[0])
    times = np.concatenate(([t0], t0 + np.round(change_s * 1e9).astype(np.int64)))
    masks = np.array([127] + [63 if i % 2 == 0 else 127 for i in range(change_s.size)])
    nozzles = Series(
        time_ns=times,
        columns={
            "open_mask": masks.astype(np.uint32),
            "sections": np.full(times.size, 7, np.uint8),
        },
    )
    return dataclasses.replace(log, nozzles=nozzles)


def test_responses_to_section_changes_are_not_a_limit_cycle() -> None:
    t = np.arange(0, 40.0, 1 / FS)
    change_s = np.arange(3.0, 40.0, 3.0)
    p = np.full(t.shape, 3.0)
    for i, tc in enumerate(change_s):
        after = t >= tc
        sign = 1.0 if i % 2 == 0 else -1.0  # a section closes (pressure up), then reopens
        p[after] += sign * 0.25 * np.exp(-(t[after] - tc) / 0.3) * np.cos(3.0 * (t[after] - tc))
    log = make_log(t, p, setpoint_bar=np.full(t.shape, 3.0))
    # without the section changes the periodic disturbance looks sustained: the test can fail
    assert limit_cycle(log, (), pump=None).detected is True
    assert limit_cycle(_with_nozzle_changes(log, change_s), (), pump=None).detected is not True
