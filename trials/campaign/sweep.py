"""``trial sweep``: a plan simulated and analysed at every point of a grid, into a store.

The points (:mod:`trials.campaign.grid`) go to the same engines as ``trial batch``'s
logs (:class:`~trials.campaign.LocalEngine`, :class:`~trials.campaign.DaskEngine`, with
the point task of :mod:`trials.campaign._sweepwork`), and their rows to a store of the
same mechanism (fragments, atomic compaction), of the kind ``trial-sweep-store``: one
table, ``points.parquet``, one row per point, keyed by the point's hash. The rules of
``trial batch`` hold: a point already in the store with the same analysis parameters,
software version and code (here the simulator's too) is not run again, so an
interrupted sweep resumes; a point that fails is a row with its error.

Same plan, grid, samples and seeds give the same rows bit for bit whatever the engine or
the number of workers, but for the provenance columns that say when and how long
(``analysed_at``, ``analysis_s``, ``simulation_s``).

A sweep runs only the analysis stages its verdicts read (:data:`SWEEP_STAGES`, and what
they depend on: :func:`pipeline.analyse.select_stages`), unless asked for more
(``stages``, ``trial sweep --stages all|LIST``). Each point's ``stages`` column names the
stages that ran; a metric column of a stage that did not run is null
(:data:`~trials.campaign._schema.COLUMN_STAGES`). A point already in the store counts as
done when it ran at least the stages asked for now.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import trials
from trials.campaign._schema import StoreKind, sweep_kind
from trials.campaign._sweepwork import KEEP_LOGS, STAGES
from trials.campaign._work import SWEEP_PACKAGES, code_fingerprint, params_hash
from trials.campaign.batch import FLUSH_EVERY, Engine, drain
from trials.campaign.grid import Sweep
from trials.campaign.store import Store, StoreError, StoreWriteError

__all__ = [
    "SWEEP_STAGES",
    "SweepSummary",
    "kind_of",
    "open_sweep_store",
    "run_sweep",
    "task_size",
]

#: The types a swept key's column may have (pyarrow's aliases, as the manifest holds them).
_AXIS_TYPES: Final = frozenset({"double", "string"})

#: The stages a sweep runs by default: those that fill what ``points`` is read for (the
#: verdicts of ``trial stability`` and ``trial robustness``: step and settled counts,
#: settling times, overshoot, the limit cycle and its amplitude; Theorem 2's check).
#: With what they use (the pump's lines): steps, pump, settling, limit_cycle, design.
SWEEP_STAGES: Final = ("steps", "settling", "limit_cycle", "design")


def kind_of(sweep: Sweep) -> StoreKind:
    """The kind of store ``sweep`` writes: its swept keys are the columns."""
    return sweep_kind(sweep.column_types(), plan=sweep.plan_name)


def open_sweep_store(root: Path) -> Store:
    """An existing sweep store, for reading (its kind from its manifest)."""
    doc = Store.read_manifest(root)
    axes = doc.get("axes")
    if doc.get("format") != "trial-sweep-store" or not isinstance(axes, list):
        Store.open(root, kind=sweep_kind([], plan=""))  # raises the right one-line error
        raise StoreError(f"{root}: not a sweep store")
    try:
        columns = [(str(k), str(t)) for k, t in axes]
    except (ValueError, TypeError):
        columns = []
    if len(columns) != len(axes) or any(t not in _AXIS_TYPES for _k, t in columns):
        raise StoreError(f"{root}: a sweep store manifest with bad axes {axes!r}")
    return Store.open(root, kind=sweep_kind(columns, plan=str(doc.get("plan"))))


def task_size(points: int) -> int:
    """How many points one task of the engine simulates: one for a small sweep (an
    interrupt keeps every point done), up to 16 for a big one, so that a task is about a
    second of work rather than tens of ms, most of which a dask scheduler's round trip
    would take (each fragment then holds ``flush_every`` tasks)."""
    return max(1, min(16, points // 64))


@dataclass(frozen=True)
class SweepSummary:
    points: int
    simulated: int
    unchanged: int
    errors: int
    store_points: int
    elapsed_s: float
    stopped_by: int = 0
    """The signal that stopped the sweep (``signal.SIGINT``, ``signal.SIGTERM``), 0 if none."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by != 0

    def line(self, store: Path) -> str:
        stop = " (interrupted: run it again to resume)" if self.interrupted else ""
        rate = f", {self.simulated / self.elapsed_s:.1f} points/s" if self.simulated else ""
        return (
            f"sweep: {self.points} points, {self.simulated} simulated, {self.unchanged} "
            f"unchanged, {self.errors} errors; {store}: {self.store_points} points; "
            f"{self.elapsed_s:.1f} s{rate}{stop}"
        )


def run_sweep(
    sweep: Sweep,
    store: Store,
    engine: Engine,
    *,
    keep_logs: bool = False,
    stages: Collection[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    flush_every: int = FLUSH_EVERY,
) -> SweepSummary:
    """Simulate and analyse every point of ``sweep`` not yet in ``store`` (module
    docstring). ``keep_logs`` also writes each point's MCAP to ``STORE/logs/POINT.mcap``;
    ``stages``: the analysis stages to run (default :data:`SWEEP_STAGES`; ``("all",)``).
    Raises :class:`~trials.errors.AnalysisParamsError` for an unknown stage, an engine's
    fault after keeping what is done."""
    from pipeline.analyse import select_stages

    t0 = time.perf_counter()
    ran = select_stages(SWEEP_STAGES if stages is None else stages)
    store.verify()  # a damaged table stops the sweep now, not after its work
    store.compact()  # an interrupted sweep's fragments first: they count as done
    fingerprint = code_fingerprint(SWEEP_PACKAGES)
    current = store.known_params_hash(fingerprint) or params_hash(SWEEP_PACKAGES)
    store.remember_params_hash(fingerprint, current)
    held = store.read("points").select(["point", "params_hash", STAGES]).to_pylist()
    done = {
        r["point"]
        for r in held
        if r["params_hash"] == current and set(ran) <= set((r[STAGES] or "").split(","))
    }
    points = list(sweep.points())
    todo = [p for p in points if p.point not in done]
    provenance: dict[str, Any] = {
        "software_version": trials.__version__,
        "params_hash": current,
        STAGES: ",".join(ran),
    }
    if keep_logs:
        logs = store.root / "logs"
        try:
            logs.mkdir(exist_ok=True)
        except OSError as exc:
            raise StoreWriteError(f"{logs}: cannot create it ({exc.strerror or exc})") from None
        provenance[KEEP_LOGS] = str(logs.resolve())
    size = task_size(len(todo))
    tasks = [tuple(todo[i : i + size]) for i in range(0, len(todo), size)]

    def advance(done: int, _total: int) -> None:
        if progress is not None:
            progress(min(done * size, len(todo)), len(todo))

    _tasks, stopped_by = drain(
        store, engine, tasks, provenance, progress=advance, flush_every=flush_every
    )
    wanted = {p.point for p in points}
    final = store.read("points").select(["point", "status", "params_hash", STAGES]).to_pylist()
    started = {p.point for p in todo}
    mine = (current, provenance[STAGES])  # a row this run wrote (not an older one)
    return SweepSummary(
        points=len(points),
        simulated=sum(
            1 for r in final if r["point"] in started and (r["params_hash"], r[STAGES]) == mine
        ),
        unchanged=len(points) - len(todo),
        errors=sum(1 for r in final if r["point"] in wanted and r["status"] == "error"),
        store_points=len(final),
        elapsed_s=time.perf_counter() - t0,
        stopped_by=stopped_by,
    )
