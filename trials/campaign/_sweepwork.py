"""One task of a sweep: simulate a few points and analyse each in memory into its row.
Runs in a worker (local pool or dask), so it takes point keys
(:class:`~trials.campaign.grid.PointKey`: a plan's text and a few overrides) and returns
rows of ``points`` (a few hundred bytes each), never the trials' arrays.

The simulator is used through its public API only (``SimSource``, the plan); the
in-memory log is :func:`trials.campaign._memlog.log_of_blocks`; the row's metrics come
from the report through :func:`trials.campaign._rows.rows_of`, as a log's do in
``trial batch``, so ``points`` and ``runs`` share their metric columns.
"""

from __future__ import annotations

import copy
import functools
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trials.campaign._local import Task
from trials.campaign._rows import FileKey
from trials.campaign._schema import RUN_COLUMNS
from trials.campaign._work import warm
from trials.campaign.grid import PointKey

if TYPE_CHECKING:
    from trials.plans import Plan

__all__ = [
    "KEEP_LOGS",
    "POINT_TASK",
    "STAGES",
    "plan_of",
    "simulate_point",
    "simulate_points",
    "warm_sweep",
]

#: The provenance key naming the folder where ``--keep-logs`` writes each point's MCAP.
KEEP_LOGS = "keep_logs"
#: The provenance key (and ``points`` column) naming the analysis stages a point ran,
#: comma-separated.
STAGES = "stages"


def warm_sweep() -> None:
    """Import the pipeline and the simulator, and run one tick of a plan so that numba
    compiles (or loads from its cache) the kernel before the first point."""
    warm()
    from recorder.sim import SimSource
    from trials.plans import load_plan

    plan = load_plan("theorem2", ["duration_s=0.002"])
    for _block in SimSource(plan).blocks():
        pass


@functools.lru_cache(maxsize=4)
def _base_plan(text: str, origin: str) -> Plan:
    from trials.plans import plan_from_text

    return plan_from_text(text, origin=origin)


def plan_of(key: PointKey) -> Plan:
    """The plan of ``key``: the sweep's base plan (parsed once per worker: every point of a
    sweep carries the same text) with the point's overrides and seed applied, the plan
    ``plan_from_text(key.plan_text, overrides=...)`` gives."""
    from trials.plans import apply_overrides, parse_plan

    base = _base_plan(key.plan_text, key.plan_name)
    doc = apply_overrides(copy.deepcopy(dict(base.raw)), [*key.overrides, f"seed={key.seed}"])
    return parse_plan(doc, origin=key.plan_name)


def _blank(key: PointKey, provenance: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {name: None for name, _ in RUN_COLUMNS}
    row.update({k: v for k, v in provenance.items() if k in row})
    row.update(point=key.point, plan=key.plan_name, seed=key.seed, simulation_s=None)
    row[STAGES] = provenance.get(STAGES)
    row.update(dict(key.values))
    return row


def _error(key: PointKey, message: str, provenance: dict[str, Any]) -> dict[str, Any]:
    row = _blank(key, provenance)
    row.update(status="error", error=message)
    return row


def simulate_point(key: PointKey, provenance: dict[str, Any]) -> dict[str, Any]:
    """The ``points`` row of ``key``. A point whose plan is refused, whose simulation
    diverges or whose analysis fails is a row with ``status = error`` and the one-line
    reason: the sweep goes on. Like :func:`trials.campaign._work.analyse_log`, this is a
    place outside the CLI that catches every error on purpose: it is data about the
    point."""
    from pipeline.analyse import analyse
    from recorder.sim import SimSource
    from recorder.writer import write_log
    from trials.campaign._memlog import log_of_blocks
    from trials.campaign._rows import rows_of

    stamp = {**provenance, "analysed_at": datetime.now(UTC).isoformat(timespec="seconds")}
    name = f"{key.plan_name} [{', '.join(key.overrides)}] seed={key.seed}"
    try:
        t0 = time.perf_counter()
        plan = plan_of(key)
        source = SimSource(plan, block_ticks=max(plan.ticks, 1))
        blocks = list(source.blocks())
        t1 = time.perf_counter()
        plan_text = plan.to_toml()
        keep = provenance.get(KEEP_LOGS)
        if keep:
            target = Path(keep) / f"{key.point}.mcap"
            write_log(target, blocks, metadata=source.metadata, plan_text=plan_text, force=True)
        log = log_of_blocks(blocks, metadata=source.metadata, plan_text=plan_text, name=name)
        # one stage thread: the pool's processes already use every core
        stages = provenance.get(STAGES)
        report = analyse(log, workers=1, stages=stages.split(",") if stages else None)
        t2 = time.perf_counter()
    except Exception as exc:
        text = str(exc).splitlines()[0] if str(exc) else ""
        return _error(key, f"{name}: {type(exc).__name__}: {text}", stamp)
    run = rows_of(report, FileKey(name, key.point, 0, 0), provenance=stamp).run
    row = _blank(key, stamp)
    row.update({k: v for k, v in run.items() if k in row})
    row.update(dict(key.values), seed=key.seed, simulation_s=t1 - t0, analysis_s=t2 - t1)
    return row


def simulate_points(keys: tuple[PointKey, ...], provenance: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of a few points, one task: a point takes tens of ms, and a task's round
    trip through a dask scheduler (submit, run, fetch the result) costs about as much."""
    return [simulate_point(key, provenance) for key in keys]


def _killed(
    keys: tuple[PointKey, ...], message: str, provenance: dict[str, Any]
) -> list[dict[str, Any]]:
    return [_error(k, f"{k.plan_name} point {k.point}: {message}", provenance) for k in keys]


#: ``trial sweep``'s task: a few points (``trial.campaign.sweep`` groups them) simulated and
#: analysed into their rows.
POINT_TASK = Task(simulate_points, warm_sweep, _killed, "sweep task")
