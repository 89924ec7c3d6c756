"""Robustness of one design over a population of plants: a sweep store read as a sample.

A ``trial sweep ... --random KEY=LOW:HIGH --samples N`` store holds one row per plant
drawn; this module reduces it to what a designer asks of a population
(``docs/simulator.md``, "Robustness over a population of plants"):

- the fraction of points that settle (the verdicts ``stable`` and ``off_setpoint`` of
  :func:`trials.campaign.stability.verdict`: every step settled, no limit cycle), over
  the points that ran (error rows are counted apart, never as failures), and of those
  the points that settled beside a set point (``off_setpoint``: the valve stuck in the
  dead zone);
- the distribution of the settling time (``settling_time_max_s``, the slowest step of a
  run) and of the overshoot (``overshoot_pct``), median and 90th percentile, over the
  points that settled (an unsettled run has no settling time: null, never 0);
- per swept numeric key, Spearman's rank correlation ρ with ``settled`` (1 or 0) and
  with the settling time: the keys ranked by |ρ| with ``settled`` say which parameters
  drive failure. ρ is null (with no rank) when a key or the outcome does not vary.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trials.campaign.stability import VERDICT_COLUMNS, Verdict, verdict
from trials.campaign.store import Store
from trials.errors import TrialError

__all__ = ["Distribution", "Robustness", "Sensitivity", "robustness"]


@dataclass(frozen=True)
class Distribution:
    """Median and 90th percentile of a metric over ``count`` points (null when none)."""

    count: int
    median: float | None
    p90: float | None


@dataclass(frozen=True)
class Sensitivity:
    """Spearman's ρ of one swept key with ``settled`` and with the settling time."""

    key: str
    rho_settled: float | None
    rho_settling_time: float | None


@dataclass(frozen=True)
class Robustness:
    """The population summary of a sweep store (module docstring)."""

    points: int
    errors: int
    settled: int
    #: of the settled points, those with a step settled beside its set point
    off_setpoint: int
    limit_cycles: int
    settling_time_s: Distribution
    overshoot_pct: Distribution
    #: Ranked by |ρ with settled|, largest first; keys whose ρ is null last.
    sensitivity: tuple[Sensitivity, ...]

    @property
    def fraction_settled(self) -> float | None:
        """Settled points over the points that ran; null when none ran."""
        ran = self.points - self.errors
        return self.settled / ran if ran else None

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON-ready data (``trial robustness --json``)."""
        out = asdict(self)
        out["fraction_settled"] = self.fraction_settled
        return out


def _distribution(values: list[float]) -> Distribution:
    if not values:
        return Distribution(0, None, None)
    arr = np.asarray(values, dtype=np.float64)
    return Distribution(len(values), float(np.median(arr)), float(np.percentile(arr, 90)))


def _spearman(x: list[float], y: list[float]) -> float | None:
    if len(x) < 3 or len(set(x)) < 2 or len(set(y)) < 2:
        return None
    from scipy.stats import spearmanr

    rho = float(spearmanr(x, y).statistic)
    return rho if math.isfinite(rho) else None


def robustness(store: Store) -> Robustness:
    """The population summary of ``store`` (a sweep store). Raises :class:`TrialError`
    when it has no points or no numeric swept key."""
    schema = store.kind.schema("points")
    keys = [
        name
        for name, _ in store.kind.extra.get("axes", [])
        if str(schema.field(name).type) == "double"
    ]
    if not keys:
        raise TrialError(f"{store.root}: no numeric swept key; robustness needs a --random sweep")
    columns = [*keys, *VERDICT_COLUMNS]
    columns += ["settling_time_max_s", "overshoot_pct"]
    rows = store.read("points").select(columns).to_pylist()
    if not rows:
        raise TrialError(f"{store.root}: no points yet (run 'trial sweep' first)")
    verdicts = [verdict(r) for r in rows]
    ran = [(r, v) for r, v in zip(rows, verdicts, strict=True) if v is not Verdict.ERROR]
    good = [r for r, v in ran if v.settles]
    sensitivity = []
    for key in keys:
        pairs = [(r[key], 1.0 if v.settles else 0.0) for r, v in ran if r[key] is not None]
        timed = [(r[key], r["settling_time_max_s"]) for r in good]
        timed = [(k, t) for k, t in timed if k is not None and t is not None]
        sensitivity.append(
            Sensitivity(
                key,
                _spearman([k for k, _ in pairs], [s for _, s in pairs]),
                _spearman([k for k, _ in timed], [t for _, t in timed]),
            )
        )
    sensitivity.sort(key=lambda s: -abs(s.rho_settled) if s.rho_settled is not None else 1.0)
    return Robustness(
        points=len(rows),
        errors=len(rows) - len(ran),
        settled=len(good),
        off_setpoint=sum(v is Verdict.OFF_SETPOINT for v in verdicts),
        limit_cycles=sum(v is Verdict.LIMIT_CYCLE for v in verdicts),
        settling_time_s=_distribution(
            [r["settling_time_max_s"] for r in good if r["settling_time_max_s"] is not None]
        ),
        overshoot_pct=_distribution(
            [r["overshoot_pct"] for r in good if r["overshoot_pct"] is not None]
        ),
        sensitivity=tuple(sensitivity),
    )
