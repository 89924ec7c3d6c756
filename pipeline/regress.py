"""Regression of the analysis on a folder of logs with golden reports beside them.

Each log ``NAME.mcap`` has its golden report ``NAME.golden.json`` (the JSON the analysis
gave when the golden was last written on purpose). :func:`compare_reports` flattens both
reports to dotted paths (``steps[1].settling_time_s``) and compares every leaf under the
tolerance of the first rule in :data:`TOLERANCES` whose pattern matches the path.

Metrics are compared only under equal analysis parameters: a report records them
(``analysis.params``), and a golden made under other ones is not compared at all — every
metric could move for that reason alone. :func:`params_differ` says which keys differ,
and the regression lists such a log apart from the ones whose metrics moved.
"""

from __future__ import annotations

import fnmatch
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from pipeline.report import REPORT_SCHEMA, Report
from trials.errors import LogFormatError
from trials.output import write_bytes

__all__ = [
    "GOLDEN_SUFFIX",
    "IGNORED",
    "TOLERANCES",
    "Difference",
    "RegressionResult",
    "Tolerance",
    "compare_reports",
    "flatten",
    "golden_path",
    "pair_logs",
    "params_differ",
    "run_regression",
]

GOLDEN_SUFFIX: Final = ".golden.json"


@dataclass(frozen=True)
class Tolerance:
    """A leaf passes when ``|new - old| <= abs + rel * |old|``."""

    abs: float = 0.0
    rel: float = 0.0

    def allows(self, old: float, new: float) -> bool:
        return abs(new - old) <= self.abs + self.rel * abs(old)


#: Paths never compared: they describe the run of the analysis, not its result.
IGNORED: Final = (
    "log.path",
    "log.file_size_bytes",
    "analysis.*",
    "metadata.started_at",
    "metadata.software_version",
    "*.reason",
    "*.detail",
    "checks[*].detail",
)

#: (pattern, tolerance), first match wins. Patterns are fnmatch over the dotted path.
#: The figures are what a re-recording on another platform may move (floating-point
#: order, sign decisions of a switching controller), far below what a user would notice.
TOLERANCES: Final[tuple[tuple[str, Tolerance], ...]] = (
    ("*_pct", Tolerance(abs=1.0, rel=0.05)),
    ("*_bar_s", Tolerance(abs=0.005, rel=0.05)),
    ("*_v_per_s", Tolerance(abs=1.0, rel=0.05)),
    ("*time_s", Tolerance(abs=0.02, rel=0.05)),
    ("*_s", Tolerance(abs=0.005, rel=0.05)),
    ("*_hz", Tolerance(abs=0.02, rel=0.01)),
    ("*_rpm", Tolerance(abs=1.0, rel=0.01)),
    ("*_bar", Tolerance(abs=0.005, rel=0.05)),
    ("*_deg", Tolerance(abs=0.002, rel=0.05)),
    ("*", Tolerance(abs=1e-9, rel=0.02)),
)


def _tolerance(path: str) -> Tolerance:
    for pattern, tol in TOLERANCES:
        if fnmatch.fnmatchcase(path, pattern):
            return tol
    return Tolerance()


def _ignored(path: str) -> bool:
    generic = _generic(path)
    return any(fnmatch.fnmatchcase(generic, p) or fnmatch.fnmatchcase(path, p) for p in IGNORED)


def _generic(path: str) -> str:
    out, depth = [], 0
    for ch in path:
        if ch == "[":
            depth += 1
            out.append("[*]")
        elif ch == "]":
            depth -= 1
        elif depth == 0:
            out.append(ch)
    return "".join(out)


def flatten(doc: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Yield ``(dotted_path, leaf)`` for every scalar in a JSON document."""
    if isinstance(doc, Mapping):
        for key in sorted(doc):
            yield from flatten(doc[key], f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(doc, list):
        if not doc:
            yield prefix, "[]"
        for i, item in enumerate(doc):
            yield from flatten(item, f"{prefix}[{i}]")
    else:
        yield prefix, doc


@dataclass(frozen=True)
class Difference:
    """One leaf that moved beyond its tolerance (or appeared, or vanished)."""

    path: str
    golden: Any
    new: Any
    tolerance: Tolerance | None


def _numeric(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def compare_reports(golden: Mapping[str, Any], new: Mapping[str, Any]) -> list[Difference]:
    """Every leaf of ``golden`` and ``new`` that differs beyond its tolerance."""
    old_leaves = {p: v for p, v in flatten(golden) if not _ignored(p)}
    new_leaves = {p: v for p, v in flatten(new) if not _ignored(p)}
    diffs: list[Difference] = []
    for path in sorted(old_leaves.keys() | new_leaves.keys()):
        old = old_leaves.get(path, "<absent>")
        cur = new_leaves.get(path, "<absent>")
        if _numeric(old) and _numeric(cur):
            if math.isnan(old) and math.isnan(cur):
                continue
            tol = _tolerance(path)
            if not tol.allows(float(old), float(cur)):
                diffs.append(Difference(path, old, cur, tol))
        elif old != cur:
            diffs.append(Difference(path, old, cur, None))
    return diffs


def params_differ(golden: Report, new: Report) -> list[str]:
    """The analysis parameters under which ``golden`` and ``new`` were made that differ,
    as ``stage.key: golden G, now N`` (empty: the same parameters)."""
    if golden.analysis is None or new.analysis is None:
        if golden.analysis is None and new.analysis is None:
            return []  # neither says: nothing to tell them apart by
        side = "golden" if golden.analysis is None else "new report"
        return [f"the {side} records no analysis parameters"]
    old_params, new_params = golden.analysis.params, new.analysis.params
    keys = sorted(
        f"{stage}.{name}"
        for params in (old_params, new_params)
        for stage, table in params.items()
        for name in table
    )
    out = []
    for key in dict.fromkeys(keys):
        old, cur = _param(old_params, key), _param(new_params, key)
        if old != cur:
            out.append(f"{key}: golden {_text(old)}, now {_text(cur)}")
    return out


_ABSENT: Final = object()


def _param(params: Mapping[str, Mapping[str, Any]], key: str) -> Any:
    stage, _, name = key.partition(".")
    return params.get(stage, {}).get(name, _ABSENT)  # a stage or key one side lacks


def _text(value: Any) -> str:
    return "absent" if value is _ABSENT else json.dumps(value)


def golden_path(log: Path) -> Path:
    """Where the golden report of ``log`` lives."""
    return log.with_name(log.name[: -len(".mcap")] + GOLDEN_SUFFIX)


def pair_logs(folder: Path) -> list[tuple[Path, Path]]:
    """(log, golden) pairs of ``folder``; raises :class:`LogFormatError` on an orphan."""
    if not folder.is_dir():
        raise LogFormatError(f"{folder}: not a folder of sample logs")
    logs = sorted(folder.glob("*.mcap"))
    goldens = sorted(folder.glob(f"*{GOLDEN_SUFFIX}"))
    if not logs:
        raise LogFormatError(f"{folder}: no .mcap logs to regress")
    pairs = [(log, golden_path(log)) for log in logs]
    expected = {g for _, g in pairs}
    orphans = [g.name for g in goldens if g not in expected]
    if orphans:
        raise LogFormatError(f"{folder}: golden report without a log: {', '.join(orphans)}")
    return pairs


@dataclass
class RegressionResult:
    """What one run of the regression found, per log."""

    differences: dict[str, list[Difference]] = field(default_factory=dict)
    #: log name -> the analysis parameters that differ from its golden's (not compared)
    other_params: dict[str, list[str]] = field(default_factory=dict)
    missing_goldens: list[str] = field(default_factory=list)
    updated: list[str] = field(default_factory=list)
    created: list[str] = field(default_factory=list)

    @property
    def regressed(self) -> bool:
        return (
            any(self.differences.values()) or bool(self.missing_goldens) or bool(self.other_params)
        )


def _read_golden(golden: Path) -> tuple[dict[str, Any], Report]:
    """The golden's JSON and the Report it holds (a golden this version cannot read as
    one is bad input, in one line)."""
    try:
        old = json.loads(golden.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise LogFormatError(f"{golden}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"{golden}: cannot read it ({exc})") from None
    if not isinstance(old, dict) or old.get("schema") != REPORT_SCHEMA:
        found = old.get("schema") if isinstance(old, dict) else type(old).__name__
        raise LogFormatError(f"{golden}: not a {REPORT_SCHEMA} report (found {found!r})")
    try:
        return old, Report.from_dict(old)
    except LogFormatError as exc:
        raise LogFormatError(f"{golden}: {exc}") from None


def run_regression(
    folder: Path,
    analyse_log: Callable[[Path], Report],
    *,
    update: bool = False,
) -> RegressionResult:
    """Re-analyse every log of ``folder`` and compare with its golden report; on
    ``update``, write the goldens that moved or are new (a golden whose values all hold
    stays as it is, so its diff is empty), and only once every log and golden of the
    folder has been read: a bad file leaves every golden untouched. ``analyse_log`` maps
    a log path to its report. The golden's JSON is compared as it was written (its checks
    too) with the new report's :meth:`~pipeline.report.Report.to_dict`. Without
    ``update``, a golden made under other analysis parameters is not compared
    (``other_params``); with it, it is rewritten."""
    result = RegressionResult()
    to_write: list[tuple[Path, dict[str, Any]]] = []
    for log, golden in pair_logs(folder):
        typed = analyse_log(log)
        report = typed.to_dict()
        if golden.exists():
            old, old_typed = _read_golden(golden)
            other = params_differ(old_typed, typed)
            diffs = compare_reports(old, report)
            if other and not update:
                result.other_params[log.name] = other
                continue
            result.differences[log.name] = diffs
            if update and (diffs or other):
                to_write.append((golden, report))
                result.updated.append(golden.name)
        elif update:
            to_write.append((golden, report))
            result.created.append(golden.name)
        else:
            result.missing_goldens.append(log.name)
    for golden, report in to_write:
        # Whole or not at all: a full disk must not leave a golden cut short.
        text = json.dumps(report, indent=2, sort_keys=True) + "\n"
        write_bytes(golden, text.encode("utf-8"), force=True)
    return result
