"""The demo: the paper's Fig. 2 trial, recorded by ``trial demo`` and analysed here into a
JSON report and a Rerun .rrd beside the log.

It sits above ``pipeline`` (it analyses and draws) and beside the CLI, as
``trials.campaign`` does; the CLI records the log and prints what this module wrote.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from trials.output import replacing, write_bytes

__all__ = ["DEMO_PLAN", "DemoAnalysis", "analyse_demo", "demo_outputs"]

#: The bundled plan the demo records (2 -> 3 -> 2 bar, SMC E = 7).
DEMO_PLAN: Final = "paper-fig2"


@dataclass(frozen=True)
class DemoAnalysis:
    """What :func:`analyse_demo` wrote, and how many checks passed, warned, failed."""

    files: tuple[Path, ...]
    check_counts: Mapping[str, int]

    def line(self) -> str:
        counts = ", ".join(f"{self.check_counts.get(s, 0)} {s}" for s in ("pass", "warn", "fail"))
        return f"analysis: {counts}"


def demo_outputs(log_path: Path, out_dir: Path) -> tuple[Path, Path]:
    """The JSON report and the .rrd the demo writes beside its log."""
    return out_dir / f"{log_path.stem}.report.json", out_dir / f"{log_path.stem}.rrd"


def analyse_demo(log_path: Path, out_dir: Path, *, force: bool = False) -> DemoAnalysis:
    """Analyse the demo log: the JSON report and a Rerun .rrd beside it (each written
    whole or not at all; an existing one is replaced only with ``force``)."""
    from pipeline import analyse, loader, viewer

    log = loader.load(log_path)
    report = analyse.analyse(log)
    json_path, rrd_path = demo_outputs(log_path, out_dir)
    write_bytes(json_path, (report.to_json() + "\n").encode("utf-8"), force=force)
    with replacing(rrd_path, force=force) as tmp:
        viewer.show_analysis(log, report, rrd=tmp)
    files = [json_path, rrd_path]
    counts = {status.value: n for status, n in report.check_counts.items()}
    return DemoAnalysis(files=tuple(files), check_counts=counts)
