"""Simulated logs for the issue-13 verdict tests: the project's simulator runs a bundled
plan with ``--set`` overrides, a test may add a signal to the pressure or keep every n-th
sample (a rig logger slower than its controller), and the project's writer writes it."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from pipeline.loader import load
from pipeline.log import TrialLog
from recorder.sim import SimSource
from recorder.writer import write_log
from trials.plans import load_plan
from trials.source import Block

#: f(t_s from the start) -> bar added to /sprayer/state.pressure_bar
Addition = Callable[[np.ndarray], np.ndarray]


def simulate(
    path: Path,
    plan: str,
    sets: Sequence[str] = (),
    *,
    add: Addition | None = None,
    every: int = 1,
    metadata: Mapping[str, str | None] | None = None,
) -> TrialLog:
    """Simulate ``plan`` with ``sets``, transform, write to ``path`` and load it back.

    ``every``: keep one state sample in ``every`` (the declared ``sample_rate_hz``
    follows, the plant truth is dropped, as on a rig); ``metadata``: keys replaced (None
    removes the key)."""
    source = SimSource(load_plan(plan, list(sets)))
    meta = dict(source.metadata)
    rate_hz = float(meta["sample_rate_hz"])
    t0_ns: int | None = None
    blocks: list[Block] = []
    kept = 0
    for block in source.blocks():
        state = block.state.copy()
        if t0_ns is None and len(state):
            t0_ns = int(state["time_ns"][0])
        if add is not None and len(state):
            t_s = (state["time_ns"] - (t0_ns or 0)) * 1e-9
            state["pressure_bar"] = state["pressure_bar"] + add(t_s)
        if every > 1:
            keep = (state["tick"].astype(np.int64) % every) == 0
            state = state[keep]
            state["tick"] = state["tick"] // every
            block = replace(block, plant=block.plant[:0])  # a rig logger has no plant truth
        kept += len(state)
        blocks.append(replace(block, state=state))
    if every > 1:
        meta["sample_rate_hz"] = f"{rate_hz / every:g}"
    for key, value in (metadata or {}).items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    write_log(path, blocks, metadata=meta)
    return load(path)
