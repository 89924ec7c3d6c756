"""``trial report STORE``: the campaign or sweep store as the plain records of
:mod:`pipeline.html` (``CampaignPage``, ``SweepPage``), and the page written.

It reads the store (the summary of ``trial campaign``, the map of ``trial stability``)
and hands text and arrays to the renderer, which computes nothing. A run's own report,
linked from the outliers, is looked for in two places, in this order:

1. ``STORE/reports/STEM-HASH.html``: ``STEM`` the log's file name without ``.mcap``,
   ``HASH`` the first 12 hex digits of its ``content_hash`` (two logs of one name in two
   folders do not collide, and a changed log is not linked to its old report);
   ``--run-reports`` writes the outliers' reports there;
2. ``LOG.html`` beside the log (``run7.mcap`` → ``run7.html``), where ``trial report
   run7.mcap -o run7.html`` puts it.

Links are relative to the page, so the page, the store and the logs can move together.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import pandas as pd

from pipeline.html import (
    Axis,
    CampaignPage,
    ErrorRow,
    GroupRow,
    OutlierRow,
    Scatter,
    SweepMap,
    SweepPage,
)
from trials.campaign._schema import STORE_FORMAT, SWEEP_FORMAT
from trials.campaign.stability import Verdict, stability_map, verdict
from trials.campaign.store import MANIFEST, Store, StoreError
from trials.campaign.summary import GROUP_BY, METRICS, MIN_RUNS_FOR_OUTLIERS, Z_LIMIT, summarise
from trials.campaign.sweep import open_sweep_store

__all__ = [
    "REPORTS_DIR",
    "campaign_page",
    "existing_run_report",
    "render_store",
    "run_report_path",
    "sweep_page",
    "write_run_reports",
    "write_store_report",
]

REPORTS_DIR: Final = "reports"
_HASH_DIGITS: Final = 12
#: Labels (with units) of the runs' columns the page shows.
_LABELS: Final = {
    "plan": "plan",
    "controller": "controller",
    "pump_rpm": "pump speed (rpm)",
    "nozzle_sections": "sections",
    "settling_time_s": "settling time (s)",
    "overshoot_pct": "overshoot (%)",
    "loop_delay_s": "loop delay (s)",
    "ripple_pp_bar": "pump ripple (bar p-p)",
    "rise_time_s": "rise time (s)",
    "limit_cycle_pp_bar": "limit cycle (bar p-p)",
    "E": "gain E (1/s)",
    "started_at": "date (started_at, UTC)",
    "to_bar": "set point after the step (bar)",
}
_STEP_METRICS: Final = ("settling_time_s", "overshoot_pct", "rise_time_s")
_SWEEP_METRICS: Final = ("settling_time_s", "overshoot_pct", "loop_delay_s", "limit_cycle_pp_bar")


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def run_report_path(store: Store, log_path: str, content_hash: str) -> Path:
    """Where ``--run-reports`` writes the report of a run (module docstring, 1)."""
    return store.root / REPORTS_DIR / f"{Path(log_path).stem}-{content_hash[:_HASH_DIGITS]}.html"


def existing_run_report(store: Store, log_path: str, content_hash: str | None) -> Path | None:
    """The run's own report, if there is one (module docstring: where it is looked for)."""
    candidates = [Path(log_path).with_suffix(".html")]
    if content_hash:
        candidates.insert(0, run_report_path(store, log_path, content_hash))
    return next((p for p in candidates if p.is_file()), None)


def _href(target: Path, page: Path) -> str:
    return Path(os.path.relpath(target.resolve(), page.resolve().parent)).as_posix()


def _floats(series: Any) -> np.ndarray:
    return np.asarray(pd.to_numeric(series, errors="coerce"), dtype=np.float64)


def _dates_ms(series: Any) -> np.ndarray:
    when = pd.to_datetime(series, utc=True, errors="coerce", format="ISO8601")
    ms = (when - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(milliseconds=1)  # NaT: nan
    return np.asarray(ms, dtype=np.float64)


def _controllers(series: Any) -> list[str]:
    return [str(c) if isinstance(c, str) else "unknown" for c in series]


def _run_trend(ok: pd.DataFrame) -> Scatter:
    columns = {k: _floats(ok[k]) for k in ("pump_rpm", "E", *METRICS)}
    columns["started_at"] = _dates_ms(ok["started_at"])
    return Scatter(
        title="Trends over the runs",
        columns=columns,
        text={
            "path": ok["path"].astype(str).tolist(),
            "controller": _controllers(ok["controller"]),
        },
        xs=(
            Axis("pump_rpm", _LABELS["pump_rpm"]),
            Axis("E", _LABELS["E"]),
            Axis("started_at", _LABELS["started_at"], is_date=True),
        ),
        metrics=tuple(Axis(m, _LABELS[m]) for m in METRICS),
        colour_by="controller",
        note="One point a run (status ok), coloured by controller; hover shows its log. "
        "A plot is left out where no run has its x (a PID has no E).",
    )


def _step_trend(steps: pd.DataFrame, controller_of: dict[str, str]) -> Scatter:
    return Scatter(
        title="Steps against their set point",
        columns={k: _floats(steps[k]) for k in ("to_bar", *_STEP_METRICS)},
        text={
            "path": steps["path"].astype(str).tolist(),
            "controller": [controller_of.get(p, "unknown") for p in steps["path"]],
        },
        xs=(Axis("to_bar", _LABELS["to_bar"]),),
        metrics=tuple(Axis(m, _LABELS[m]) for m in _STEP_METRICS),
        colour_by="controller",
        note="One point a set-point step of every run (the steps table), coloured by the "
        "run's controller.",
    )


def campaign_page(store: Store, *, output: Path) -> CampaignPage:
    """The campaign page of ``store``; links are relative to ``output``. Raises
    :class:`StoreError` for a store with no runs yet."""
    summary = summarise(store)
    if summary.runs == 0:
        raise StoreError(f"{store.root}: no runs yet (run 'trial batch' first)")
    columns = ["path", "content_hash", "status", "error", "controller", "started_at"]
    columns += ["pump_rpm", "E", *METRICS]
    runs = store.read("runs").select(columns).to_pandas()
    hashes = dict(zip(runs["path"], runs["content_hash"], strict=True))
    groups, outliers = [], []
    for g in summary.groups:
        key = tuple(_cell(g.key.get(k)) for k in GROUP_BY)
        groups.append(
            GroupRow(
                key=key,
                runs=g.runs,
                errors=g.errors,
                metrics=tuple((_cell(m.median), _cell(m.p90)) for m in g.metrics),
                checks=(g.checks_passed, g.checks_warned, g.checks_failed),
            )
        )
        for o in g.outliers:
            found = existing_run_report(store, o.path, hashes.get(o.path))
            outliers.append(
                OutlierRow(
                    group=" / ".join(key),
                    metric=o.metric,
                    value=_cell(o.value),
                    group_median=_cell(o.group_median),
                    robust_z=o.robust_z,
                    path=o.path,
                    href=None if found is None else _href(found, output),
                )
            )
    failed = runs[runs["status"] == "error"]
    ok = runs[runs["status"] == "ok"]
    steps = store.read("steps").select(["path", "to_bar", *_STEP_METRICS]).to_pandas()
    controller_of = dict(zip(ok["path"], _controllers(ok["controller"]), strict=True))
    trends = [_run_trend(ok)]
    if len(steps):
        trends.append(_step_trend(steps, controller_of))
    return CampaignPage(
        title=f"Campaign report: {store.root.name}",
        store=str(store.root),
        runs=summary.runs,
        errors=summary.errors,
        group_by=tuple(_LABELS[k] for k in GROUP_BY),
        metric_names=tuple(_LABELS[m] for m in METRICS),
        groups=tuple(groups),
        outliers=tuple(sorted(outliers, key=lambda o: -abs(o.robust_z))),
        outlier_rule=(
            f"Per group and metric, the robust z-score 0.6745 (x − median) / MAD over "
            f"{Z_LIMIT} in magnitude (a group needs {MIN_RUNS_FOR_OUTLIERS} values; none "
            "where the MAD is 0)."
        ),
        report_rule=(
            f"A run links to its own report where one exists: {REPORTS_DIR}/STEM-HASH.html "
            "in the store (trial report --run-reports writes them) or STEM.html beside "
            "the log."
        ),
        error_rows=tuple(
            ErrorRow(str(p), str(e) if isinstance(e, str) else "–")
            for p, e in zip(failed["path"], failed["error"], strict=True)
        ),
        trends=tuple(trends),
    )


def write_run_reports(store: Store, *, force: bool) -> list[str]:
    """Write the report of every outlier run that has none yet (``--force``: rewrite
    those in ``STORE/reports/``) into ``STORE/reports/``; return a warning a run that
    could not be reported (its log gone or changed since the batch)."""
    from pipeline.analyse import analyse_file
    from pipeline.html import render_trial
    from trials.campaign.batch import hash_file
    from trials.output import write_bytes

    runs = store.read("runs").select(["path", "content_hash"]).to_pylist()
    hashes = {r["path"]: r["content_hash"] for r in runs}
    wanted = dict.fromkeys(o.path for g in summarise(store).groups for o in g.outliers)
    warnings = []
    for path in wanted:
        target = run_report_path(store, path, hashes[path])
        if existing_run_report(store, path, hashes[path]) is not None and not force:
            continue
        try:
            if hash_file(Path(path)) != hashes[path]:
                warnings.append(f"{path}: changed since the batch; no report written")
                continue
            loaded, analysed = analyse_file(path)
            target.parent.mkdir(exist_ok=True)
            write_bytes(target, render_trial(loaded, analysed).encode("utf-8"), force=True)
        except Exception as exc:  # as a batch's error row: this run's page is skipped, not all
            warnings.append(f"{path}: no report written ({exc})")
    return warnings


def _numeric_axes(store: Store) -> list[str]:
    return [str(k) for k, t in store.kind.extra.get("axes", []) if t == "double"]


def _last(key: str) -> str:
    return key.rsplit(".", 1)[-1]


def map_axes(keys: Sequence[str], points: pd.DataFrame) -> tuple[str, str | None, bool]:
    """The map's x and y among the numeric swept ``keys``, and whether the bound curves
    apply: x a delay (a key with ``delay`` in its name) and y the gain ``E`` when the
    sweep has both; else the first two keys that do not move together (a joined
    ``--grid a,b=``); y ``None`` for a sweep of one key."""
    delay = next((k for k in keys if "delay" in _last(k)), None)
    gain = next((k for k in keys if _last(k) == "E"), None)
    if delay is not None and gain is not None:
        return delay, gain, True
    distinct = _distinct_axes(keys, points)
    return distinct[0], (distinct[1] if len(distinct) > 1 else None), False


def _distinct_axes(keys: Sequence[str], points: pd.DataFrame) -> list[str]:
    """``keys`` less those that move with an earlier one (a joined ``--grid a,b=``)."""
    out: list[str] = []
    for k in keys:
        if not any(np.array_equal(points[k].to_numpy(), points[o].to_numpy()) for o in out):
            out.append(k)
    return out


def _label(row: dict[str, Any], keys: Sequence[str]) -> str:
    return ", ".join([*(f"{k}={_cell(row[k])}" for k in keys), f"seed {row['seed']}"])


def _axis_values(values: pd.Series, kind: str) -> str:
    distinct = sorted(set(values.dropna().tolist()))
    if kind == "double" and len(distinct) > 6:
        return f"{len(distinct)} values, {_cell(distinct[0])} … {_cell(distinct[-1])}"
    return ", ".join(_cell(v) for v in distinct)


def sweep_page(store: Store) -> SweepPage:
    """The page of a sweep store (the map of its default pair of swept keys: map_axes).
    Raises :class:`StoreError` for a store with no points yet."""
    points = store.read("points").to_pandas()
    if not len(points):
        raise StoreError(f"{store.root}: no points yet (run 'trial sweep' first)")
    axes = [(str(k), str(t)) for k, t in store.kind.extra.get("axes", [])]
    keys = [k for k, _ in axes]
    records = points.to_dict("records")
    verdicts = [verdict(r).value for r in records]
    maps = []
    numeric = _numeric_axes(store)
    if numeric:
        x, y, bounds = map_axes(numeric, points)
        boundary: tuple[tuple[str, str, str, str], ...] = ()
        if y is not None:
            found = stability_map(store, x=x, y=y)
            boundary = tuple(
                (_cell(b.x), _cell(b.y_max_stable), _cell(b.y_min_unstable), _cell(b.theorem2_y))
                for b in found.boundary
            )
        maps.append(
            SweepMap(
                x_key=x,
                y_key=y or "settling_time_s",
                x=_floats(points[x]),
                y=_floats(points[y or "settling_time_s"]),
                verdict=verdicts,
                settling_time_s=_floats(points["settling_time_s"]),
                limit_cycle_pp_bar=_floats(points["limit_cycle_pp_bar"]),
                label=[_label(r, keys) for r in records],
                bounds=bounds,
                boundary=boundary,
            )
        )
    counts = Counter(verdicts)
    ran = points[points["status"] == "ok"]
    metrics = []
    for m in _SWEEP_METRICS:
        v = _floats(ran[m])
        v = v[np.isfinite(v)]
        med = float(np.median(v)) if v.size else None
        p90 = float(np.percentile(v, 90)) if v.size else None
        metrics.append((_LABELS[m], str(v.size), _cell(med), _cell(p90)))
    failed = [(r, keys) for r in records if r["status"] != "ok"]
    note = ""
    if len(_distinct_axes(numeric, points)) > 2:
        note = "Other pairs of swept keys: trial stability STORE --x KEY --y KEY -o map.png."
    elif not numeric:
        note = "No numeric swept key: no map."
    return SweepPage(
        title=f"Sweep report: {store.root.name}",
        store=str(store.root),
        plan=str(store.kind.extra.get("plan", "")),
        points=len(points),
        axes=tuple((k, t, _axis_values(points[k], t)) for k, t in axes),
        counts=tuple((v.value, counts.get(v.value, 0)) for v in Verdict),
        error_rows=tuple(
            ErrorRow(_label(r, k), str(r["error"]) if isinstance(r["error"], str) else "–")
            for r, k in failed
        ),
        maps=tuple(maps),
        metrics=tuple(metrics),
        note=note,
    )


def render_store(root: Path, output: Path) -> str:
    """The page of the store at ``root`` (a campaign or a sweep store, by its manifest),
    with links relative to ``output``. Raises :class:`StoreError` for a folder that is
    neither, or one with no rows yet."""
    from pipeline.html import render_campaign, render_sweep

    if not (root / MANIFEST).is_file():
        raise StoreError(f"{root}: not a campaign or sweep store (no {MANIFEST})")
    found = Store.read_manifest(root).get("format")
    if found == SWEEP_FORMAT:
        return render_sweep(sweep_page(open_sweep_store(root)))
    if found == STORE_FORMAT:
        return render_campaign(campaign_page(Store.open(root), output=output))
    raise StoreError(f"{root / MANIFEST}: not a campaign or sweep store manifest")


def write_store_report(root: Path, output: Path, *, force: bool, run_reports: bool) -> list[str]:
    """Write the page of the store at ``root`` to ``output`` (whole or not at all:
    trials.output); with ``run_reports``, first the outliers' own reports
    (:func:`write_run_reports`, whose warnings it returns)."""
    from trials.output import write_bytes

    warnings = write_run_reports(Store.open(root), force=force) if run_reports else []
    write_bytes(output, render_store(root, output).encode("utf-8"), force=force)
    return warnings
