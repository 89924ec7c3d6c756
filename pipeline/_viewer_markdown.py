"""The analysis report as one markdown document for the viewer (no rerun here).

The known sections of the report (the keys the stages write) become tables; every other key is
kept in a JSON block at the end, so the document always holds the whole report.
Missing keys and ``null`` values show as "—" with the reason when the report gives one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["report_markdown"]

_STATUS_MARK = {"pass": "✅ pass", "warn": "⚠️ warn", "fail": "❌ fail", "skip": "➖ skip"}

#: Sections laid out as tables, in order; anything else goes to the JSON block.
_KNOWN = (
    "log", "checks", "steps", "delay", "pump", "sections", "chattering", "limit_cycle", "design",
)  # fmt: skip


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
    report: Mapping[str, Any] | None,
    *,
    title: str,
    metadata: Mapping[str, str] | None = None,
    warnings: Sequence[str] = (),
) -> str:
    """The whole report as markdown: checks first (the verdict), then each section."""
    report = report or {}
    parts = [f"# {title}\n"]
    meta = metadata or {}
    if meta:
        brief = {k: meta[k] for k in ("plan", "source", "controller", "started_at") if k in meta}
        parts.append(" · ".join(f"**{k}** {v}" for k, v in brief.items()) + "\n")
    checks = report.get("checks")
    if isinstance(checks, list) and checks:
        parts.append("## Checks\n")
        rows = [
            {
                "check": c.get("name"),
                "status": _STATUS_MARK.get(str(c.get("status")), c.get("status")),
                "detail": c.get("detail"),
            }
            for c in checks
            if isinstance(c, Mapping)
        ]
        parts.append(_table(rows, ("check", "status", "detail")))
    if warnings:
        parts.append("## Data quality\n" + "".join(f"- {w}\n" for w in warnings))
    for key, heading in (
        ("log", "Log"),
        ("steps", "Steps (times in s from the log start)"),
        ("delay", "Closed-loop lag"),
        ("pump", "Pump harmonics"),
        ("sections", "Section changes (times in s from the change)"),
        ("chattering", "Chattering"),
        ("limit_cycle", "Limit cycle"),
        ("design", "Design check"),
    ):
        section = report.get(key)
        if section is None:
            continue
        parts.append(f"## {heading}\n")
        if isinstance(section, list):
            parts.append(_table([s for s in section if isinstance(s, Mapping)]))
            continue
        if not isinstance(section, Mapping):
            parts.append(_fmt(section) + "\n")
            continue
        parts.append(_key_values(section))
        for sub, value in section.items():  # nested lists: harmonics, gaps, windows
            if isinstance(value, list) and value and isinstance(value[0], Mapping):
                parts.append(f"\n**{sub}**\n\n" + _table(value))
    rest = {k: v for k, v in report.items() if k not in _KNOWN}
    if rest:
        parts.append("## Other report entries\n```json\n")
        parts.append(json.dumps(rest, indent=2, default=str, allow_nan=True) + "\n```\n")
    return "\n".join(parts)
