"""``trial campaign``: the summary a trial lead reads first, from a store's ``runs``.

Runs are grouped by :data:`GROUP_BY` (plan, controller, pump speed, sections; a run
that lacks one of them groups under null). For each group: the number of runs (ok and
error), the median and 90th percentile (linear interpolation, numpy's default) of each
metric of :data:`METRICS` over the runs that have it, and the checks passed, warned and
failed summed over its runs.

Outliers, per group and metric: the robust z-score ``z = 0.6745 (x − median) / MAD``
(Iglewicz and Hoaglin, 1993; MAD the median absolute deviation), flagged when
``|z| > 3.5``. A group needs at least :data:`MIN_RUNS_FOR_OUTLIERS` values of a metric;
where the MAD is 0 (half the runs or more share one value) no z-score exists and
nothing is flagged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Final

import numpy as np

from trials.campaign.store import Store

__all__ = [
    "GROUP_BY",
    "METRICS",
    "CampaignSummary",
    "GroupSummary",
    "MetricSummary",
    "Outlier",
    "summarise",
]

GROUP_BY: Final = ("plan", "controller", "pump_rpm", "nozzle_sections")
#: The runs columns summarised (a run's median step settling time, its largest
#: overshoot, its loop delay, its pump ripple).
METRICS: Final = ("settling_time_s", "overshoot_pct", "loop_delay_s", "ripple_pp_bar")
Z_LIMIT: Final = 3.5
MIN_RUNS_FOR_OUTLIERS: Final = 3
#: 1/Φ⁻¹(3/4): scales the MAD to the standard deviation of a normal distribution.
_MAD_SCALE: Final = 0.6745


@dataclass(frozen=True)
class MetricSummary:
    metric: str
    count: int
    median: float | None
    p90: float | None


@dataclass(frozen=True)
class Outlier:
    path: str
    metric: str
    value: float
    group_median: float
    robust_z: float


@dataclass(frozen=True)
class GroupSummary:
    key: dict[str, Any]
    runs: int
    errors: int
    runs_with_failed_checks: int
    checks_passed: int
    checks_warned: int
    checks_failed: int
    metrics: tuple[MetricSummary, ...]
    outliers: tuple[Outlier, ...]


@dataclass(frozen=True)
class CampaignSummary:
    runs: int
    errors: int
    groups: tuple[GroupSummary, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "errors": self.errors,
            "group_by": list(GROUP_BY),
            "metrics": list(METRICS),
            "z_limit": Z_LIMIT,
            "groups": [asdict(g) for g in self.groups],
        }


def _finite(values: Any) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    return a[np.isfinite(a)]


def _outliers(paths: list[str], values: np.ndarray, metric: str) -> list[Outlier]:
    have = np.isfinite(values)
    if have.sum() < MIN_RUNS_FOR_OUTLIERS:
        return []
    x = values[have]
    med = float(np.median(x))
    mad = float(np.median(np.abs(x - med)))
    if mad == 0.0:
        return []
    z = _MAD_SCALE * (values - med) / mad
    return [
        Outlier(path, metric, float(v), med, float(zi))
        for path, v, zi in zip(paths, values, z, strict=True)
        if math.isfinite(zi) and abs(zi) > Z_LIMIT
    ]


def _key_value(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _key_order(key: tuple[Any, ...]) -> tuple[tuple[bool, Any], ...]:
    """Groups in key order, a null after every value of its column."""
    return tuple((v is None, 0 if v is None else v) for v in key)


def _total(values: list[Any]) -> int:
    return int(sum(v for v in values if v is not None))


def summarise(store: Store) -> CampaignSummary:
    """The summary of every run in ``store`` (see the module docstring)."""
    columns = [
        "path",
        "status",
        *GROUP_BY,
        *METRICS,
        "checks_passed",
        "checks_warned",
        "checks_failed",
    ]
    # Plain lists, not pandas: importing pandas alone takes longer than the summary of
    # thousands of runs, and this is a command a lead runs often.
    table = store.read("runs", columns).to_pydict()
    rows_of_group: dict[tuple[Any, ...], list[int]] = {}
    keys = zip(*(table[k] for k in GROUP_BY), strict=True)
    for row, key in enumerate(keys):
        rows_of_group.setdefault(tuple(_key_value(v) for v in key), []).append(row)
    groups: list[GroupSummary] = []
    for key in sorted(rows_of_group, key=_key_order):
        rows = rows_of_group[key]
        part = {c: [table[c][i] for i in rows] for c in columns}
        paths = part["path"]
        metrics, outliers = [], []
        for metric in METRICS:
            values = np.array([np.nan if v is None else v for v in part[metric]], dtype=np.float64)
            found = _finite(values)
            metrics.append(
                MetricSummary(
                    metric,
                    int(found.size),
                    float(np.median(found)) if found.size else None,
                    float(np.percentile(found, 90)) if found.size else None,
                )
            )
            outliers.extend(_outliers(paths, values, metric))
        groups.append(
            GroupSummary(
                key=dict(zip(GROUP_BY, key, strict=True)),
                runs=len(rows),
                errors=sum(1 for s in part["status"] if s == "error"),
                runs_with_failed_checks=sum(1 for v in part["checks_failed"] if (v or 0) > 0),
                checks_passed=_total(part["checks_passed"]),
                checks_warned=_total(part["checks_warned"]),
                checks_failed=_total(part["checks_failed"]),
                metrics=tuple(metrics),
                outliers=tuple(sorted(outliers, key=lambda o: -abs(o.robust_z))),
            )
        )
    return CampaignSummary(
        runs=len(table["path"]),
        errors=sum(1 for s in table["status"] if s == "error"),
        groups=tuple(groups),
    )
