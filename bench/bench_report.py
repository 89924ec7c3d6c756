"""Benchmark: the HTML report of a 30 s sample log and of a one-hour 1 kHz log.

    python bench/bench_report.py [--hour PATH] [--keep]

The hour is recorded with ``trial record --plan paper-fig2 --set duration_s=3600`` unless
``--hour`` names an existing one. Each log is reported in a fresh subprocess (imports
count, as a user meets them): load + analysis, then the page alone (``render_trial``),
and the file size. The limits are on the page: a 30 s log under 3 MB and
3 s, an hour under 15 MB and 15 s. Not a timed test; run it once, on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = """
import json, resource, sys, time
t0 = time.perf_counter()
from pipeline.analyse import analyse_file
from pipeline.html import render_trial
t1 = time.perf_counter()
log, report = analyse_file(sys.argv[1])
t2 = time.perf_counter()
c0 = time.process_time()
text = render_trial(log, report)
t3 = time.perf_counter()
cpu = time.process_time() - c0
open(sys.argv[2], "w", encoding="utf-8").write(text)
print(json.dumps({"import_s": t1 - t0, "analyse_s": t2 - t1, "render_s": t3 - t2,
                  "render_cpu_s": cpu, "size_mb": len(text.encode()) / 1e6,
                  "ticks": len(log.state),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run(log: Path, out: Path) -> dict[str, float]:
    res = subprocess.run([sys.executable, "-c", _CHILD, str(log), str(out)], cwd=ROOT,
                         capture_output=True, text=True, check=True)  # fmt: skip
    figures: dict[str, float] = json.loads(res.stdout.strip().splitlines()[-1])
    return figures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hour", type=Path, help="an existing one-hour log")
    ap.add_argument("--keep", action="store_true", help="keep the HTML files (printed)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-report-"))
    hour = args.hour
    if hour is None:
        hour = tmp / "hour.mcap"
        plan = ["--plan", "paper-fig2", "--set", "duration_s=3600"]
        subprocess.run([sys.executable, "-m", "trials", "record", *plan, "-o", str(hour)],
                       cwd=ROOT, check=True)  # fmt: skip
    for name, log, limit_mb, limit_s in (
        ("30 s sample log", ROOT / "sample_logs" / "paper-fig2.mcap", 3.0, 3.0),
        ("one hour at 1 kHz", hour, 15.0, 15.0),
    ):
        out = tmp / f"{log.stem}.html"
        f = _run(log, out)
        print(
            f"{name}: {f['ticks']:,.0f} ticks; page {f['size_mb']:.2f} MB (limit {limit_mb:g}), "
            f"render {f['render_s']:.2f} s wall / {f['render_cpu_s']:.2f} s CPU (limit "
            f"{limit_s:g} s); load + analysis {f['analyse_s']:.2f} s, imports "
            f"{f['import_s']:.2f} s, peak RSS {f['peak_rss_mb']:.0f} MB"
        )
        if args.keep:
            print(f"  kept {out}")
        else:
            out.unlink()


if __name__ == "__main__":
    main()
