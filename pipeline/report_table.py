"""Terminal rendering (rich) of reports, comparisons and ``trial info``.

Everything here reads the JSON form (:meth:`Report.to_dict`), so a saved report renders
the same as a fresh one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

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
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):  # a non-zero value that rounds to zero reads "below …"
        return amount(value, unit.strip(), digits)
    return f"{value}{unit}"


def _get(doc: Mapping[str, Any] | None, key: str) -> Any:
    return None if doc is None else doc.get(key)


def _steps_table(steps: Sequence[Mapping[str, Any]], *, band_frac: float | None) -> Table:
    # The band is a parameter (--set settling.settling_frac): the title says the one used.
    band = "" if band_frac is None else f"; band {band_frac * 100:g} % of the step"
    t = Table(title=f"Steps (times in s from the step{band})", title_justify="left")
    for col in (
        "#",
        "at s",
        "from→to bar",
        "reaction",
        "rise",
        "settling",
        "settled",
        "on SP",
        "SP error bar",
        "overshoot %",
        "ss error bar",
        "IAE bar·s",
    ):
        t.add_column(col, justify="right")
    for s in steps:
        t.add_row(
            str(s.get("number", "")),
            _fmt(s.get("time_s"), digits=3),
            f"{_fmt(s.get('from_bar'), digits=2)}→{_fmt(s.get('to_bar'), digits=2)}",
            _fmt(s.get("reaction_time_s")),
            _fmt(s.get("rise_time_s")),
            _fmt(s.get("settling_time_s")),
            _fmt(s.get("settled")),
            _fmt(s.get("on_setpoint")),
            _fmt(s.get("setpoint_error_bar"), digits=4),
            _fmt(s.get("overshoot_pct"), digits=1),
            _fmt(s.get("steady_state_error_bar"), digits=4),
            _fmt(s.get("iae_bar_s"), digits=4),
        )
    return t


def _sections_table(changes: Sequence[Mapping[str, Any]], band_frac: float) -> Table:
    t = Table(
        title=f"Section changes (s from the change; band {band_frac:.0%} of the set point)",
        title_justify="left",
    )
    for col in ("#", "at s", "open", "set point bar", "excursion bar", "excursion %", "recovery",
                "recovered"):  # fmt: skip
        t.add_column(col, justify="right")
    for c in changes:
        t.add_row(
            str(c.get("number", "")),
            _fmt(c.get("time_s"), digits=3),
            f"{c.get('open_before')}→{c.get('open_after')}",
            _fmt(c.get("setpoint_bar"), digits=3),
            _fmt(c.get("excursion_bar"), digits=4),
            _fmt(c.get("excursion_pct"), digits=1),
            _fmt(c.get("recovery_time_s")),
            _fmt(c.get("recovered")),
        )
    return t


#: (label, section, key, unit, digits) of the one-value metrics shown and compared.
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


def _metrics_table(doc: Mapping[str, Any]) -> Table:
    t = Table(title="Metrics", title_justify="left", show_header=False)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("note", style="dim", overflow="fold")
    for label, section, key, unit, digits in _METRICS:
        sec = doc.get(section)
        if sec is None:
            continue
        value = sec.get(key)
        note = "" if value is not None else str(sec.get("reason") or "")
        t.add_row(label, _fmt(value, unit, digits), Text(note))  # Text: no markup from the log
    return t


def _checks_table(checks: Sequence[Mapping[str, Any]]) -> Table:
    t = Table(title="Checks", title_justify="left")
    t.add_column("status")
    t.add_column("check")
    t.add_column("detail", overflow="fold")
    for c in checks:
        mark, style = MARKS.get(c["status"], (c["status"], ""))
        t.add_row(Text(mark, style=style), Text(c["name"]), Text(c["detail"]))
    return t


def _header(doc: Mapping[str, Any]) -> Text:
    log = doc["log"]
    meta = doc.get("metadata", {})
    head = Text()
    head.append(f"{log['path']}\n", style="bold")
    head.append(
        f"{_fmt(log['duration_s'], ' s')}, {count(log['ticks'], 'tick')}, "
        f"{count(len(log['gaps']), 'gap')} ({count(log['lost_ticks'], 'tick')} lost), "
        f"{'finished' if log['finished'] else 'UNFINISHED'}; "
        f"{meta.get('controller', '?')} on {meta.get('plant', '?')} plant "
        f"(plan {meta.get('plan', '?')}, source {meta.get('source', '?')})"
    )
    if (plant := _plant_line(log.get("plant"))) is not None:
        head.append(f"\n{plant}")
    if changed := doc.get("analysis", {}).get("params_changed"):
        head.append("\nanalysis parameters: " + _assignments(changed) + " (others default)")
    return head


def _assignments(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={_short(v)}" for k, v in values.items())


def _short(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _plant_line(plant: Mapping[str, Any] | None) -> str | None:
    """What made a simulated log: the delay model and its parameters, and what the plan
    set in ``[plant]`` (``None`` for a log that names no delay model: the rig's)."""
    if not plant or plant.get("delay_model") is None:
        return None
    line = f"plant: {plant.get('model', '?')}, delay model {plant['delay_model']}"
    if plant.get("parameters"):
        line += f" ({_assignments(plant['parameters'])})"
    given = plant.get("plan_plant") or {}
    line += "; plan sets " + _assignments(given) if given else "; no [plant] keys in the plan"
    return line + " (the rest: the simulator's defaults)"


def _warnings(doc: Mapping[str, Any]) -> list[Text]:
    out = [Text(f"warning: {w}", style="yellow") for w in doc["log"]["warnings"]]
    out += [Text(f"stage {k}: {v}", style="red") for k, v in doc.get("errors", {}).items()]
    return out


def render_report(doc: Mapping[str, Any]) -> RenderableType:
    """The whole report of one log: header, warnings, steps, section changes, metrics,
    checks."""
    parts: list[RenderableType] = [_header(doc), *_warnings(doc)]
    if doc["steps"]:
        settling = doc.get("analysis", {}).get("params", {}).get("settling") or {}
        parts.append(_steps_table(doc["steps"], band_frac=settling.get("settling_frac")))
    sections = doc.get("sections") or {}
    if sections.get("changes"):
        parts.append(_sections_table(sections["changes"], float(sections.get("band_frac", 0.02))))
    parts.append(_metrics_table(doc))
    parts.append(_checks_table(doc["checks"]))
    return Group(*parts)


def _step_keys(doc: Mapping[str, Any]) -> list[tuple[float, float, int]]:
    """(from_bar, to_bar, occurrence) of each step of ``doc``, in order."""
    seen: dict[tuple[float, float], int] = {}
    keys = []
    for step in doc["steps"]:
        pair = (round(float(step["from_bar"]), 3), round(float(step["to_bar"]), 3))
        seen[pair] = seen.get(pair, 0) + 1
        keys.append((*pair, seen[pair]))
    return keys


def compare_rows(docs: Sequence[Mapping[str, Any]]) -> list[tuple[str, list[Any]]]:
    """(label, value per log) for the metrics ``trial compare`` puts side by side.

    Steps are matched by their set points: the k-th 2 → 3 bar step of one log faces the
    k-th 2 → 3 bar step of the others (a log without it shows None), so logs whose
    schedules differ (Fig. 4's PID run starts at 3 bar) still compare like with like.
    """
    return [(label, values) for label, values, _digits in _compare_rows(docs)]


def _compare_rows(docs: Sequence[Mapping[str, Any]]) -> list[tuple[str, list[Any], int]]:
    """:func:`compare_rows` with the decimals each row is shown with (those of the report's
    own tables: rpm whole, times to the ms, bar to 0.1 mbar)."""
    rows: list[tuple[str, list[Any], int]] = []

    def add(label: str, pick: Callable[[Mapping[str, Any]], Any], digits: int = 3) -> None:
        rows.append((label, [pick(d) for d in docs], digits))

    per_doc = {id(d): dict(zip(_step_keys(d), d["steps"], strict=True)) for d in docs}
    order: list[tuple[float, float, int]] = []
    for d in docs:
        order += [k for k in _step_keys(d) if k not in order]

    def step_value(key: tuple[float, float, int], name: str) -> Callable[[Mapping[str, Any]], Any]:
        def pick(d: Mapping[str, Any]) -> Any:
            step = per_doc[id(d)].get(key)
            return None if step is None else step.get(name)

        return pick

    def section_value(section: str, key: str) -> Callable[[Mapping[str, Any]], Any]:
        def pick(d: Mapping[str, Any]) -> Any:
            return _get(d.get(section), key)

        return pick

    add("duration s", lambda d: d["log"]["duration_s"])
    add("finished file", lambda d: d["log"].get("finished"))
    add("log warnings", lambda d: len(d["log"].get("warnings", ())))
    add("controller", lambda d: d.get("metadata", {}).get("controller"))
    add("gaps", lambda d: len(d["log"]["gaps"]))
    for key in order:
        lo, hi, nth = key
        head = f"step {lo:g}→{hi:g} bar" + (f" #{nth}" if nth > 1 else "")
        for name, label, digits in (
            ("time_s", "at s", 3),
            ("reaction_time_s", "reaction s", 3),
            ("rise_time_s", "rise s", 3),
            ("settling_time_s", "settling s", 3),
            ("settled", "settled", 0),
            ("on_setpoint", "on set point", 0),
            ("overshoot_pct", "overshoot %", 1),
            ("steady_state_error_bar", "ss error bar", 4),
            ("iae_bar_s", "IAE bar·s", 4),
        ):
            add(f"{head} {label}", step_value(key, name), digits)
    for label, section, field, unit, digits in _METRICS:
        add(f"{label}{(' ' + unit.strip()) if unit else ''}", section_value(section, field), digits)
    add("failed checks", lambda d: sum(c["status"] == "fail" for c in d["checks"]))
    return rows


def render_compare(docs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> Table:
    """The metrics of several logs side by side, one column a log."""
    t = Table(title="Comparison", title_justify="left")
    t.add_column("metric")
    for name in names:  # Text, here and below: a name or value is never read as markup
        t.add_column(Text(name), justify="right", overflow="fold")
    for label, values, digits in _compare_rows(docs):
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
