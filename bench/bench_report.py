"""Benchmark: the HTML report of a 30 s sample log, of a one-hour 1 kHz log, and of a
campaign store of 5,000 runs.

    python bench/bench_report.py [--hour PATH] [--keep] [--campaign-only]

The hour is recorded with ``trial record --plan paper-fig2 --set duration_s=3600`` unless
``--hour`` names an existing one. Each log is reported in a fresh subprocess (imports
count, as a user meets them): load + analysis, then the page alone (``render_trial``),
and the file size. The limits are on the page: a 30 s log under 3 MB and
3 s, an hour under 15 MB and 15 s. The campaign: 12 simulated logs of 10 s (three gains,
two pump speeds) through ``trial batch``, their rows copied into a store of 5,000 runs
as bench/bench_campaign.py does (each copy its own path and date), then ``trial report
STORE`` in a fresh subprocess: its size (limit 10 MB) and the CPU seconds of reading
the store and rendering (the machine is shared: CPU time, not wall time, is the figure).
Not a timed test; run it once, on a quiet machine.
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


_CAMPAIGN_CHILD = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from trials.campaign.report_page import render_store
t1 = time.perf_counter()
c0 = time.process_time()
text = render_store(Path(sys.argv[1]), Path(sys.argv[2]))
cpu = time.process_time() - c0
t2 = time.perf_counter()
Path(sys.argv[2]).write_text(text, encoding="utf-8")
print(json.dumps({"import_s": t1 - t0, "render_s": t2 - t1, "render_cpu_s": cpu,
                  "size_mb": len(text.encode()) / 1e6}))
"""


def _campaign_store(work: Path, runs: int) -> Path:
    """A store of ``runs`` runs: the rows of 12 real logs, copied with new paths/dates."""
    from datetime import UTC, datetime, timedelta

    sys.path.insert(0, str(ROOT))
    from recorder.record import record
    from recorder.sim import SimSource
    from trials.campaign import Store
    from trials.campaign._rows import LogRows
    from trials.plans import load_plan

    logs = work / "logs"
    logs.mkdir(parents=True)
    for i in range(12):
        overrides = ["duration_s=10", "setpoint.schedule=[[0.0, 2.0], [2.0, 3.0], [6.0, 2.5]]",
                     f"seed={i}", f"controller.E={(5, 6, 7)[i % 3]}",
                     f"pump.schedule=[[0.0, {(500, 690)[i % 2]}.0]]"]  # fmt: skip
        plan = load_plan("paper-fig2", overrides)
        record(SimSource(plan), logs / f"run{i:02d}.mcap", plan_text=plan.to_toml())
    real = work / "real"
    subprocess.run([sys.executable, "-m", "trials", "batch", str(logs), "--store", str(real),
                    "--workers", "2"], cwd=ROOT, check=True, capture_output=True)  # fmt: skip
    src = Store.open(real)
    templates = [r for r in src.read("runs").to_pylist() if r["status"] == "ok"]
    steps, checks = src.read("steps").to_pylist(), src.read("checks").to_pylist()
    out = Store.open(work / "big", create=True)
    start = datetime(2026, 6, 1, 7, tzinfo=UTC)
    rows = []
    for i in range(runs):
        t = templates[i % len(templates)]
        path = f"/mnt/trials/2026/week{i // 500:02d}/field-{i % 7}/run{i:05d}.mcap"
        when = (start + timedelta(minutes=17 * i)).isoformat(timespec="milliseconds")
        mine = [{**s, "path": path} for s in steps if s["path"] == t["path"]]
        theirs = [{**c, "path": path} for c in checks if c["path"] == t["path"]]
        rows.append(LogRows({**t, "path": path, "started_at": when}, mine, theirs))
    out.write_fragment(rows)
    out.compact()
    return out.root


def campaign_figures(work: Path, *, keep: bool) -> None:
    store = _campaign_store(work, 5000)
    page = work / "campaign.html"
    res = subprocess.run([sys.executable, "-c", _CAMPAIGN_CHILD, str(store), str(page)],
                         cwd=ROOT, capture_output=True, text=True, check=True)  # fmt: skip
    f = json.loads(res.stdout.strip().splitlines()[-1])
    print(
        f"campaign report of 5,000 runs: page {f['size_mb']:.2f} MB (limit 10), read + "
        f"render {f['render_cpu_s']:.2f} s CPU ({f['render_s']:.2f} s wall), imports "
        f"{f['import_s']:.2f} s"
    )
    if keep:
        print(f"  kept {page}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hour", type=Path, help="an existing one-hour log")
    ap.add_argument("--keep", action="store_true", help="keep the HTML files (printed)")
    ap.add_argument("--campaign-only", action="store_true", help="only the campaign report")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-report-"))
    campaign_figures(tmp / "campaign", keep=args.keep)
    if args.campaign_only:
        return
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
