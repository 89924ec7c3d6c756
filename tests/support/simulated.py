"""Simulated trial logs, made by the project's own simulator from a bundled plan:

- ``simulate``: a plan with ``--set`` overrides, a signal added to the pressure or every
  n-th sample kept (a rig logger slower than its controller), written by the project's
  writer and loaded back (a ``TrialLog``);
- ``record_short``: a short plan recorded through ``recorder.record``, as ``trial record``
  does (a path);
- ``campaign``: a folder of a few such recordings and the bad files a real campaign
  folder holds;
- ``SMALL_SWEEP``: the ``trial sweep`` arguments of a short sweep (2 delays x 2 gains of
  a 6 s theorem2 trial, a step at 1 s: stable and limit-cycling points)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Final

import numpy as np

from pipeline.loader import load
from pipeline.log import TrialLog
from recorder.record import record
from recorder.sim import SimSource
from recorder.writer import write_log
from trials.plans import load_plan
from trials.source import Block

SMALL_SWEEP: Final = (
    "theorem2",
    "--set",
    "duration_s=6",
    "--grid",
    "plant.delay_up_s,plant.delay_down_s=0.1,0.2",
    "--grid",
    "controller.E=6,17.5",
)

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


def record_short(
    path: Path, *, plan: str = "paper-fig2", duration_s: float = 4.0, **sets: object
) -> Path:
    """Record ``plan`` cut to ``duration_s`` (one step at 2 s) with ``--set`` overrides
    given as keywords with ``__`` for dots (``controller__E=5``)."""
    overrides = [f"duration_s={duration_s}", "setpoint.schedule=[[0.0, 2.0], [2.0, 3.0]]"]
    overrides += [f"{k.replace('__', '.')}={v}" for k, v in sets.items()]
    p = load_plan(plan, overrides)
    path.parent.mkdir(parents=True, exist_ok=True)
    record(SimSource(p), path, plan_text=p.to_toml())
    return path


def campaign(folder: Path) -> dict[str, Path]:
    """A small campaign: three simulated runs (two gains, two pump speeds; one in a
    subfolder) and the bad files a real campaign folder holds (empty, foreign,
    truncated), plus a file that is not a log (ignored: not ``.mcap``)."""
    logs = {
        "e7": record_short(folder / "e7.mcap"),
        "e5": record_short(folder / "e5.mcap", controller__E=5),
        "slow": record_short(folder / "day2" / "slow.mcap", pump__schedule="[[0.0, 500.0]]"),
    }
    (folder / "empty.mcap").write_bytes(b"")
    (folder / "foreign.mcap").write_bytes(b"PK\x03\x04 this is a zip, not a log")
    data = logs["e7"].read_bytes()
    (folder / "day2" / "cut.mcap").write_bytes(data[:200])
    (folder / "notes.txt").write_text("not a log\n")
    return {
        **logs,
        "empty": folder / "empty.mcap",
        "foreign": folder / "foreign.mcap",
        "cut": folder / "day2" / "cut.mcap",
    }
