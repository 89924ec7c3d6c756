"""The analysis report as one markdown document for the viewer (no rerun here).

It takes the typed :class:`~pipeline.report.Report`: the checks first (the verdict),
then each section as a table of the section's JSON (:meth:`Report.to_dict`, so the
document always holds the whole report); the metadata, errors and analysis parameters go
to a JSON block at the end. ``null`` values show as "—".
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from pipeline.report import Report

__all__ = ["report_markdown"]

_STATUS_MARK = {"pass": "✅ pass", "warn": "⚠️ warn", "fail": "❌ fail", "skip": "➖ skip"}

#: Sections laid out as tables, in order, with their headings; the rest of the JSON
#: (schema, metadata, errors, analysis) goes to the JSON block.
_SECTIONS = (
    ("log", "Log"),
    ("steps", "Steps (times in s from the log start)"),
    ("delay", "Closed-loop lag"),
    ("pump", "Pump harmonics"),
    ("sections", "Section changes (times in s from the change)"),
    ("chattering", "Chattering"),
    ("limit_cycle", "Limit cycle"),
    ("design", "Design check"),
)


def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "—"
        return f"{value:.4g}"
    if isinstance(value, Mapping | list | tuple):
        return "`" + json.dumps(value, default=str)[:80] + "`"
    return str(value).replace("|", "\\|").replace("\n", " ")


def _table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    if not rows:
        return "_none_\n"
    cols = list(columns) if columns else []
    for row in rows if not columns else ():
        cols += [k for k in row if k not in cols]
    head = "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n"
    body = "".join("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |\n" for r in rows)
    return head + body


def _key_values(section: Mapping[str, Any], skip: Sequence[str] = ()) -> str:
    rows = [
        {"quantity": k, "value": v}
        for k, v in section.items()
        if k not in skip and not (isinstance(v, list) and v and isinstance(v[0], Mapping))
    ]
    return _table(rows, ("quantity", "value"))


def report_markdown(
    report: Report | None,
    *,
    title: str,
    metadata: Mapping[str, str] | None = None,
    warnings: Sequence[str] = (),
) -> str:
    """The whole report as markdown: checks first (the verdict), then each section;
    ``None`` (no analysis): the title, the metadata and the warnings only."""
    parts = [f"# {title}\n"]
    meta = metadata or {}
    if meta:
        brief = {k: meta[k] for k in ("plan", "source", "controller", "started_at") if k in meta}
        parts.append(" · ".join(f"**{k}** {v}" for k, v in brief.items()) + "\n")
    checks = [] if report is None else report.checks()
    if checks:
        parts.append("## Checks\n")
        rows = [
            {"check": c.name, "status": _STATUS_MARK[c.status], "detail": c.detail} for c in checks
        ]
        parts.append(_table(rows, ("check", "status", "detail")))
    if warnings:
        parts.append("## Data quality\n" + "".join(f"- {w}\n" for w in warnings))
    if report is None:
        return "\n".join(parts)
    doc = report.to_dict()
    for key, heading in _SECTIONS:
        section = doc[key]
        if section is None:
            continue
        parts.append(f"## {heading}\n")
        if key == "steps":
            parts.append(_table(section))
            continue
        parts.append(_key_values(section))
        for sub, value in section.items():  # nested lists: harmonics, gaps, windows
            if isinstance(value, list) and value and isinstance(value[0], Mapping):
                parts.append(f"\n**{sub}**\n\n" + _table(value))
    known = {key for key, _heading in _SECTIONS} | {"checks"}
    rest = {k: v for k, v in doc.items() if k not in known}
    parts.append("## Other report entries\n```json\n")
    parts.append(json.dumps(rest, indent=2, allow_nan=False) + "\n```\n")
    return "\n".join(parts)
