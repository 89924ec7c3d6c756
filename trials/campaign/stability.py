"""The stability map of a sweep store: every point's verdict over two swept keys, and the
empirical boundary per value of the first.

A point is

- ``stable``: its run settled (every set-point step settled within the 2 % band, the
  settling stage's definition) on its set points, and no sustained limit cycle was found;
- ``off_setpoint``: the same, but at least one step settled about a final value beside
  its set point (the settling stage's ``on_setpoint`` false: y∞ further than 2 % of the
  step from it; the valve stuck in the dead zone). It settled: for the boundary it is
  not unstable, but it is not ``stable`` either;
- ``limit_cycle``: the limit-cycle stage found a sustained oscillation;
- ``not_settled``: no limit cycle, but a step did not settle before the trial ended (a
  slowly decaying oscillation near the boundary is one: a longer trial may settle it);
- ``error``: the point did not simulate or analyse (left out of the boundary).

The boundary, for each ``x`` of the grid: ``y_max_stable``, the largest ``y`` at which
every point (every seed) settles (``stable`` or ``off_setpoint``), and
``y_min_unstable``, the smallest ``y`` at which a point is a limit cycle or not settled;
the true boundary lies between (the grid step is its uncertainty). Either is ``None``
where the grid holds no such point. When the map is not monotonic (a settling point
above an unstable one) both are still as defined, and ``y_max_stable > y_min_unstable``
shows it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Final

from trials.campaign.store import Store
from trials.errors import TrialError

__all__ = [
    "VERDICT_COLUMNS",
    "BoundaryRow",
    "MapPoint",
    "StabilityMap",
    "Verdict",
    "stability_map",
    "theorem_axes",
    "verdict",
]

#: The columns of a ``points`` row that :func:`verdict` reads.
VERDICT_COLUMNS: Final = (
    "status",
    "limit_cycle",
    "step_count",
    "settled_count",
    "off_setpoint_count",
)


class Verdict(enum.StrEnum):
    STABLE = "stable"
    OFF_SETPOINT = "off_setpoint"
    LIMIT_CYCLE = "limit_cycle"
    NOT_SETTLED = "not_settled"
    ERROR = "error"

    @property
    def settles(self) -> bool:
        """Every step settled and no limit cycle: on the set points or beside one."""
        return self in (Verdict.STABLE, Verdict.OFF_SETPOINT)


def theorem_axes(x: str, y: str) -> bool:
    """Whether the paper's bounds apply to a map of ``y`` over ``x``: x a delay h (a key
    with ``delay`` in its last part, in s) and y the gain ``E`` (1/s). Over another x (the
    play, a stiffness) E = π/(2x) means nothing."""
    return "delay" in x.rsplit(".", 1)[-1] and y.rsplit(".", 1)[-1] == "E"


def verdict(row: dict[str, Any]) -> Verdict:
    """The verdict of one ``points`` row (module docstring)."""
    if row.get("status") != "ok":
        return Verdict.ERROR
    if row.get("limit_cycle"):
        return Verdict.LIMIT_CYCLE
    steps, settled = row.get("step_count") or 0, row.get("settled_count") or 0
    if steps == 0 or settled != steps:
        return Verdict.NOT_SETTLED
    # null in a store written before the column: not known to be off, as it was read then
    return Verdict.OFF_SETPOINT if row.get("off_setpoint_count") else Verdict.STABLE


@dataclass(frozen=True)
class MapPoint:
    x: float
    y: float
    verdict: Verdict
    settling_time_s: float | None
    limit_cycle_pp_bar: float | None


@dataclass(frozen=True)
class BoundaryRow:
    x: float
    y_max_stable: float | None
    y_min_unstable: float | None
    #: π/(2x): Theorem 2's bound on E for a constant delay h = x (x > 0), for comparison.
    theorem2_y: float | None

    def to_dict(self) -> dict[str, float | None]:
        return {
            "x": self.x,
            "y_max_stable": self.y_max_stable,
            "y_min_unstable": self.y_min_unstable,
        }


@dataclass(frozen=True)
class StabilityMap:
    x: str
    y: str
    points: tuple[MapPoint, ...]
    boundary: tuple[BoundaryRow, ...]
    #: :func:`theorem_axes`: the bound curves and π/(2x) apply
    bounds: bool = False

    def boundary_dict(self) -> dict[str, Any]:
        """``{"x": KEY, "y": KEY, "boundary": [{"x", "y_max_stable", "y_min_unstable"}]}``."""
        return {"x": self.x, "y": self.y, "boundary": [b.to_dict() for b in self.boundary]}


def _boundary(points: list[MapPoint], *, bounds: bool = True) -> tuple[BoundaryRow, ...]:
    rows = []
    for x in sorted({p.x for p in points}):
        here = [p for p in points if p.x == x and p.verdict is not Verdict.ERROR]
        unstable = [p.y for p in here if not p.verdict.settles]
        ys = sorted({p.y for p in here})
        stable = [y for y in ys if all(p.verdict.settles for p in here if p.y == y)]
        rows.append(
            BoundaryRow(
                x=x,
                y_max_stable=max(stable) if stable else None,
                y_min_unstable=min(unstable) if unstable else None,
                theorem2_y=math.pi / (2 * x) if bounds and x > 0 else None,
            )
        )
    return tuple(rows)


def stability_map(store: Store, *, x: str, y: str) -> StabilityMap:
    """The map of ``store`` (a sweep store) over the swept keys ``x`` and ``y``. Raises
    :class:`TrialError` for a key that is not a numeric swept key of the store."""
    schema = store.kind.schema("points")
    axes = [name for name, _ in store.kind.extra.get("axes", [])]
    for key in (x, y):
        if key not in axes:
            swept = ", ".join(axes) or "none"
            raise TrialError(f"{key}: not a swept key of {store.root} (swept: {swept})")
        if str(schema.field(key).type) != "double":
            raise TrialError(f"{key}: its values are not numbers; a map needs numbers")
    if x == y:
        raise TrialError(f"--x and --y are both {x}: give two swept keys")
    columns = [x, y, *VERDICT_COLUMNS]
    columns += ["settling_time_s", "limit_cycle_pp_bar"]
    rows = store.read("points").select(columns).to_pylist()
    points = [
        MapPoint(
            x=r[x],
            y=r[y],
            verdict=verdict(r),
            settling_time_s=r["settling_time_s"],
            limit_cycle_pp_bar=r["limit_cycle_pp_bar"],
        )
        for r in rows
        if r[x] is not None and r[y] is not None
    ]
    if not points:
        raise TrialError(f"{store.root}: no points yet (run 'trial sweep' first)")
    bounds = theorem_axes(x, y)
    return StabilityMap(
        x=x, y=y, points=tuple(points), boundary=_boundary(points, bounds=bounds), bounds=bounds
    )
