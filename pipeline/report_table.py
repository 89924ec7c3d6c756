"""Terminal rendering (rich) of reports, comparisons and ``trial info``.

A report and a comparison are drawn from typed :class:`~pipeline.report.Report` objects
(a saved report: :meth:`Report.from_dict`); nothing here computes a metric, every value
is a field or property of a stage result. ``trial info`` renders the JSON of
:mod:`pipeline.loginfo`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final

import numpy as np
from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from pipeline._json import jsonable
from pipeline._report_log import PlantSummary
from pipeline.report import Report, StepRow
from pipeline.stages._check import Status
from pipeline.stages.sections import SectionChanges
from trials.wording import amount, count

__all__ = ["MARKS", "compare_rows", "render_compare", "render_info", "render_report"]

#: Status → (mark, style) in the check table.
MARKS: Final = {
    "pass": ("✔ pass", "green"),
    "warn": ("! warn", "yellow"),
    "fail": ("✘ fail", "bold red"),
    "skip": ("– skip", "dim"),
}


def _fmt(value: Any, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, float):  # a non-zero value that rounds to zero reads "below …"
        return amount(value, unit.strip(), digits) if math.isfinite(value) else "—"
    return f"{value}{unit}"


#: (column, SettlingMetrics attribute, digits) of the steps table after #, at s, from→to.
_STEP_COLUMNS: Final = (
    ("reaction", "reaction_time_s", 3),
    ("rise", "rise_time_s", 3),
    ("settling", "settling_time_s", 3),
    ("settled", "settled", 3),
    ("on SP", "on_setpoint", 3),
    ("SP error bar", "setpoint_error_bar", 4),
    ("overshoot %", "overshoot_pct", 1),
    ("ss error bar", "steady_state_error_bar", 4),
    ("IAE bar·s", "iae_bar_s", 4),
)


def _metric(row: StepRow, name: str) -> Any:
    """A settling metric of ``row`` (None when the settling gave the step none)."""
    return None if row.settling is None else getattr(row.settling, name)


def _steps_table(rows: Sequence[StepRow], *, band_frac: float | None) -> Table:
    # The band is a parameter (--set settling.settling_frac): the title says the one used.
    band = "" if band_frac is None else f"; band {band_frac * 100:g} % of the step"
    t = Table(title=f"Steps (times in s from the step{band})", title_justify="left")
    for col in ("#", "at s", "from→to bar", *(c for c, _name, _digits in _STEP_COLUMNS)):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(
            str(r.number),
            _fmt(r.time_s, digits=3),
            f"{_fmt(r.from_bar, digits=2)}→{_fmt(r.to_bar, digits=2)}",
            *(_fmt(_metric(r, name), digits=digits) for _c, name, digits in _STEP_COLUMNS),
        )
    return t


def _sections_table(changes: SectionChanges) -> Table:
    t = Table(
        title=(
            f"Section changes (s from the change; band {changes.params.band_frac:.0%} of the"
            " set point)"
        ),
        title_justify="left",
    )
    for col in ("#", "at s", "open", "set point bar", "excursion bar", "excursion %", "recovery",
                "recovered"):  # fmt: skip
        t.add_column(col, justify="right")
    for c in changes:
        t.add_row(
            str(c.number),
            _fmt(c.time_s, digits=3),
            f"{c.open_before}→{c.open_after}",
            _fmt(c.setpoint_bar, digits=3),
            _fmt(c.excursion_bar, digits=4),
            _fmt(c.excursion_pct, digits=1),
            _fmt(c.recovery_time_s),
            _fmt(c.recovered),
        )
    return t


#: (label, Report field, attribute of its result, unit, digits) of the one-value metrics
#: shown and compared.
_METRICS: Final = (
    ("closed-loop lag", "delay", "loop_delay_s", " s", 3),
    ("lag opening", "delay", "opening_s", " s", 3),
    ("lag closing", "delay", "closing_s", " s", 3),
    ("lag quality", "delay", "quality", "", 2),
    ("plant delay truth", "delay", "truth_s", " s", 3),
    ("pump fundamental", "pump", "fundamental_hz", " Hz", 3),
    ("pump shaft speed", "pump", "shaft_rpm", " rpm", 0),
    ("pump shaft frequency", "pump", "shaft_hz", " Hz", 3),
    ("pump ripple p-p", "pump", "ripple_pp_bar", " bar", 4),
    ("pump THD", "pump", "thd", "", 3),
    ("switching of u", "chattering", "switching_hz", " Hz", 1),
    ("u HF power ratio", "chattering", "hf_power_ratio", "", 3),
    ("u total variation", "chattering", "total_variation_v_per_s", " V/s", 1),
    ("chattering visible in p", "chattering", "visible_in_pressure", "", 0),
    ("limit cycle", "limit_cycle", "detected", "", 0),
    ("limit cycle frequency", "limit_cycle", "frequency_hz", " Hz", 3),
    ("limit cycle p-p", "limit_cycle", "amplitude_pp_bar", " bar", 4),
    ("design E", "design", "E", "", 2),
    ("Theorem 1 bound (1/h_max)", "design", "bound_theorem1", "", 2),
    ("Theorem 2 bound (π/2h_max)", "design", "bound_theorem2", "", 2),
    ("3/2 bound (3/2h_max)", "design", "bound_time_varying_delay", "", 2),
    ("plant delay h_max", "design", "plant_delay_max_s", " s", 3),
    ("Theorem 2 bound (plant)", "design", "bound_theorem2_plant", "", 2),
)


def _value(report: Report, section: str, name: str) -> Any:
    """``name`` of the result in ``section`` (None when that stage gave no result)."""
    result = getattr(report, section)
    return None if result is None else getattr(result, name)


def _metrics_table(report: Report) -> Table:
    t = Table(title="Metrics", title_justify="left", show_header=False)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("note", style="dim", overflow="fold")
    for label, section, name, unit, digits in _METRICS:
        result = getattr(report, section)
        if result is None:
            continue
        value = jsonable(getattr(result, name))  # non-finite: None, with the reason
        note = "" if value is not None else str(result.reason or "")
        t.add_row(label, _fmt(value, unit, digits), Text(note))  # Text: no markup from the log
    return t


def _checks_table(report: Report) -> Table:
    t = Table(title="Checks", title_justify="left")
    t.add_column("status")
    t.add_column("check")
    t.add_column("detail", overflow="fold")
    for c in report.checks():
        mark, style = MARKS[c.status]
        t.add_row(Text(mark, style=style), Text(c.name), Text(c.detail))
    return t


def _header(report: Report) -> Text:
    log, meta = report.log, report.metadata
    head = Text()
    head.append(f"{log.path}\n", style="bold")
    head.append(
        f"{_fmt(log.duration_s, ' s')}, {count(log.ticks, 'tick')}, "
        f"{count(len(log.gaps), 'gap')} ({count(log.lost_ticks, 'tick')} lost), "
        f"{'finished' if log.finished else 'UNFINISHED'}; "
        f"{meta.get('controller', '?')} on {meta.get('plant', '?')} plant "
        f"(plan {meta.get('plan', '?')}, source {meta.get('source', '?')})"
    )
    if (plant := _plant_line(log.plant)) is not None:
        head.append(f"\n{plant}")
    if report.analysis is not None and (changed := report.analysis.params_changed):
        head.append("\nanalysis parameters: " + _assignments(changed) + " (others default)")
    return head


def _assignments(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={_short(v)}" for k, v in values.items())


def _short(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _plant_line(plant: PlantSummary) -> str | None:
    """What made a simulated log: the delay model and its parameters, and what the plan
    set in ``[plant]`` (``None`` for a log that names no delay model: the rig's)."""
    if plant.delay_model is None:
        return None
    line = f"plant: {plant.model or '?'}, delay model {plant.delay_model}"
    if plant.parameters:
        line += f" ({_assignments(plant.parameters)})"
    given = plant.plan_plant
    line += "; plan sets " + _assignments(given) if given else "; no [plant] keys in the plan"
    return line + " (the rest: the simulator's defaults)"


def _warnings(report: Report) -> list[Text]:
    out = [Text(f"warning: {w}", style="yellow") for w in report.log.warnings]
    out += [Text(f"stage {k}: {v}", style="red") for k, v in report.errors.items()]
    return out


def _band_frac(report: Report) -> float | None:
    """The settling band the report was made with (``settling.settling_frac``)."""
    if report.analysis is None:
        return None
    value: float = report.analysis.params["settling"]["settling_frac"]
    return value


def render_report(report: Report) -> RenderableType:
    """The whole report of one log: header, warnings, steps, section changes, metrics,
    checks."""
    parts: list[RenderableType] = [_header(report), *_warnings(report)]
    if rows := report.step_rows():
        parts.append(_steps_table(rows, band_frac=_band_frac(report)))
    if report.sections:
        parts.append(_sections_table(report.sections))
    parts.append(_metrics_table(report))
    parts.append(_checks_table(report))
    return Group(*parts)


def _step_keys(report: Report) -> list[tuple[float, float, int]]:
    """(from_bar, to_bar, occurrence) of each step of ``report``, in order."""
    seen: dict[tuple[float, float], int] = {}
    keys = []
    for step in report.step_rows():
        pair = (round(float(step.from_bar), 3), round(float(step.to_bar), 3))
        seen[pair] = seen.get(pair, 0) + 1
        keys.append((*pair, seen[pair]))
    return keys


def compare_rows(reports: Sequence[Report]) -> list[tuple[str, list[Any]]]:
    """(label, value per log) for the metrics ``trial compare`` puts side by side
    (JSON-safe values: a non-finite number is None).

    Steps are matched by their set points: the k-th 2 → 3 bar step of one log faces the
    k-th 2 → 3 bar step of the others (a log without it shows None), so logs whose
    schedules differ (Fig. 4's PID run starts at 3 bar) still compare like with like.
    """
    return [(label, values) for label, values, _digits in _compare_rows(reports)]


#: (SettlingMetrics attribute, label, digits) of each step row of the comparison.
_COMPARED_STEP_METRICS: Final = (
    ("reaction_time_s", "reaction s", 3),
    ("rise_time_s", "rise s", 3),
    ("settling_time_s", "settling s", 3),
    ("settled", "settled", 0),
    ("on_setpoint", "on set point", 0),
    ("overshoot_pct", "overshoot %", 1),
    ("steady_state_error_bar", "ss error bar", 4),
    ("iae_bar_s", "IAE bar·s", 4),
)


def _compare_rows(reports: Sequence[Report]) -> list[tuple[str, list[Any], int]]:
    """:func:`compare_rows` with the decimals each row is shown with (those of the report's
    own tables: rpm whole, times to the ms, bar to 0.1 mbar)."""
    rows: list[tuple[str, list[Any], int]] = []

    def add(label: str, pick: Callable[[Report], Any], digits: int = 3) -> None:
        rows.append((label, [jsonable(pick(r)) for r in reports], digits))

    per_report = {id(r): dict(zip(_step_keys(r), r.step_rows(), strict=True)) for r in reports}
    order: list[tuple[float, float, int]] = []
    for r in reports:
        order += [k for k in _step_keys(r) if k not in order]

    def step_value(key: tuple[float, float, int], name: str) -> Callable[[Report], Any]:
        def pick(r: Report) -> Any:
            step = per_report[id(r)].get(key)
            if step is None:
                return None
            return step.time_s if name == "time_s" else _metric(step, name)

        return pick

    def section_value(section: str, name: str) -> Callable[[Report], Any]:
        return lambda r: _value(r, section, name)

    add("duration s", lambda r: r.log.duration_s)
    add("finished file", lambda r: r.log.finished)
    add("log warnings", lambda r: len(r.log.warnings))
    add("controller", lambda r: r.metadata.get("controller"))
    add("gaps", lambda r: len(r.log.gaps))
    for key in order:
        lo, hi, nth = key
        head = f"step {lo:g}→{hi:g} bar" + (f" #{nth}" if nth > 1 else "")
        add(f"{head} at s", step_value(key, "time_s"), 3)
        for name, label, digits in _COMPARED_STEP_METRICS:
            add(f"{head} {label}", step_value(key, name), digits)
    for label, section, name, unit, digits in _METRICS:
        add(f"{label}{(' ' + unit.strip()) if unit else ''}", section_value(section, name), digits)
    add("failed checks", lambda r: r.check_counts[Status.FAIL])
    return rows


def render_compare(reports: Sequence[Report], names: Sequence[str]) -> Table:
    """The metrics of several logs side by side, one column a log."""
    t = Table(title="Comparison", title_justify="left")
    t.add_column("metric")
    for name in names:  # Text, here and below: a name or value is never read as markup
        t.add_column(Text(name), justify="right", overflow="fold")
    for label, values, digits in _compare_rows(reports):
        t.add_row(label, *(Text(_fmt(v, digits=digits)) for v in values))
    return t


def render_info(info: Mapping[str, Any]) -> RenderableType:
    """``trial info``: topics with counts, duration, gaps, data quality, metadata; for a
    file that is not a trial log, what it holds (topics, schemas, counts, time range).

    Values from the file go into cells as :class:`Text`, never as markup: a topic or a
    metadata value such as ``[/x]`` is shown as it is, not parsed as a style tag.
    """
    log = info["log"]
    if log is None:
        return _render_foreign(info)
    parts: list[RenderableType] = [
        Text(
            f"{log['path']}: {count(info['file_size_bytes'], 'byte')}, "
            f"{'finished' if log['finished'] else 'UNFINISHED (recorder did not close it)'}",
            style="bold",
        ),
        Text(
            f"duration {log['duration_s']:.3f} s, {count(log['ticks'], 'tick')}, "
            f"rate {_fmt(log['observed_rate_hz'], ' Hz', 2)} seen / "
            f"{_fmt(log['declared_rate_hz'], ' Hz', 2)} declared, "
            f"{count(len(log['gaps']), 'gap')} ({count(log['lost_ticks'], 'tick')} lost)"
        ),
    ]
    parts += [Text(f"warning: {w}", style="yellow") for w in log["warnings"]]
    topics = Table(title="Topics", title_justify="left")
    for col in ("topic", "schema", "messages", "fields"):
        topics.add_column(col, justify="right" if col == "messages" else "left", overflow="fold")
    for tp in info["topics"]:
        fields = ", ".join(tp["fields"])
        topics.add_row(_cell(tp["topic"]), _cell(tp["schema"]), str(tp["messages"]), _cell(fields))
    parts.append(topics)
    if log["gaps"]:
        gaps = Table(title="Gaps (first 20)", title_justify="left")
        for col in ("at s", "duration s", "ticks lost"):
            gaps.add_column(col, justify="right")
        for g in log["gaps"][:20]:
            gaps.add_row(f"{g['time_s']:.3f}", f"{g['duration_s']:.3f}", str(g["missing_ticks"]))
        parts.append(gaps)
    meta = Table(title="Metadata 'trial'", title_justify="left", show_header=False)
    meta.add_column("key")
    meta.add_column("value", overflow="fold")
    for k, v in info["metadata"].items():
        meta.add_row(_cell(k), _cell(v))
    parts.append(meta)
    if info["attachments"]:
        parts.append(Text(f"attachments: {', '.join(info['attachments'])}"))
    return Group(*parts)


def _cell(value: str) -> Text:
    """A value from the file as plain text: no markup, control characters shown as �."""
    return Text("".join(c if c.isprintable() else "\ufffd" for c in value))


def _render_foreign(info: Mapping[str, Any]) -> RenderableType:
    """``trial info`` on an MCAP file that is not a trial log: what it holds."""
    start, end = info["start_time_ns"], info["end_time_ns"]
    span = (
        f"messages from {start} to {end} ns log time ({(end - start) * 1e-9:.3f} s)"
        if start is not None and end is not None
        else "no messages"
    )
    parts: list[RenderableType] = [
        Text(
            f"{info['path']}: {info['file_size_bytes']} bytes, "
            f"{'finished' if info['finished'] else 'UNFINISHED'} MCAP file",
            style="bold",
        ),
        Text(f"not a trial log: {info['not_trial_log']}", style="bold"),
        Text(span),
    ]
    topics = Table(title="Topics", title_justify="left")
    for col in ("topic", "schema", "encoding", "messages", "first s", "last s"):
        right = col in ("messages", "first s", "last s")
        topics.add_column(col, justify="right" if right else "left", overflow="fold")
    for tp in info["topics"]:
        first, last = tp["start_time_ns"], tp["end_time_ns"]
        topics.add_row(
            _cell(tp["topic"]),
            _cell(tp["schema"]),
            _cell(f"{tp['schema_encoding'] or 'none'}/{tp['message_encoding']}"),
            str(tp["messages"]),
            "—" if first is None else f"{(first - start) * 1e-9:.3f}",
            "—" if last is None else f"{(last - start) * 1e-9:.3f}",
        )
    parts.append(topics)
    for name, values in info["metadata_records"].items():
        meta = Table(title=_cell(f"Metadata '{name}'"), title_justify="left", show_header=False)
        meta.add_column("key")
        meta.add_column("value", overflow="fold")
        for k, v in values.items():
            meta.add_row(_cell(k), _cell(v))
        parts.append(meta)
    if info["attachments"]:
        parts.append(Text(f"attachments: {', '.join(info['attachments'])}"))
    return Group(*parts)
