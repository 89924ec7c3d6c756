"""A :class:`pipeline.log.TrialLog` built from a source's blocks in memory, as the loader
would build it from the MCAP the recorder writes of them (no file: a sweep analyses
thousands of short simulated trials, and writing and decoding each would cost more than
simulating it).

It sits here, above ``pipeline`` and beside the simulator, because ``pipeline`` never
imports ``recorder``; it takes only the contract's :class:`~trials.source.Block` and the
source's metadata. ``tests/test_sweep_memlog.py`` holds it to the loader: the report of
the in-memory log equals the report of the recorded file, field for field.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from pipeline.log import LoggedEvent, Series, TrialLog
from pipeline.quality import assess
from trials import __version__
from trials.contract import PLANT_FIELDS, STATE_FIELDS, EndedBy, TrialEnd
from trials.source import Block

__all__ = ["log_of_blocks"]


def _series(parts: Sequence[np.ndarray], fields: Sequence[str]) -> Series | None:
    if not parts:
        return None
    whole = np.concatenate(parts) if len(parts) > 1 else parts[0]
    return Series(
        time_ns=np.asarray(whole["time_ns"], dtype=np.int64),
        columns={f: np.ascontiguousarray(whole[f]) for f in fields},
    )


def log_of_blocks(
    blocks: Sequence[Block],
    *,
    metadata: Mapping[str, str],
    plan_text: str | None,
    name: str,
) -> TrialLog:
    """The trial ``blocks`` hold, as the loader returns the finished log of them: the
    state's ``tick`` as int64 and every other field as float64, the plant truth, the
    nozzle changes and the events; a complete recording (``ended_by = complete``).
    ``name`` stands where a loaded log has its path. The metadata gets the
    ``software_version`` the writer adds, not its ``started_at``: a simulated point has
    no wall-clock start, and its row must not depend on when it ran."""
    metadata = {**metadata, "software_version": metadata.get("software_version", __version__)}
    state = _series([b.state for b in blocks if len(b.state)], STATE_FIELDS)
    if state is None:
        state = Series(time_ns=np.zeros(0, dtype=np.int64), columns={})
    else:
        cols = dict(state.columns)
        cols["tick"] = cols["tick"].astype(np.int64)
        for f in STATE_FIELDS[1:]:
            cols[f] = cols[f].astype(np.float64, copy=False)
        state = Series(time_ns=state.time_ns, columns=cols)
    plant = _series([b.plant for b in blocks if len(b.plant)], PLANT_FIELDS)
    nozzles = _series([b.nozzles for b in blocks if len(b.nozzles)], ("open_mask", "sections"))
    events = tuple(LoggedEvent(int(e.time_ns), e.kind, e.detail) for b in blocks for e in b.events)
    quality = assess(
        state,
        plant=plant,
        metadata=metadata,
        finished=True,
        end=TrialEnd(EndedBy.COMPLETE, ticks=len(state)).to_metadata(),
    )
    return TrialLog(
        path=name,
        metadata=dict(metadata),
        state=state,
        plant=plant,
        nozzles=nozzles,
        events=events,
        quality=quality,
        plan_text=plan_text,
    )
