"""Benchmark: `trial analyse LOG --rrd OUT` on one hour of 1 kHz log. Prints its figures.

    python bench/bench_viewer_rrd.py [--log PATH] [--duration 3600] [--tree DIR ...]
                                     [--convert] [--analyse-only] [--keep DIR]

The log (unless ``--log`` names one): the simulator runs the paper-fig2 plan for
``--duration`` s through the project's recorder (3.6 M ticks on ``/sprayer/state`` and on
``/sprayer/plant``). Then each command runs as a fresh process, as a user runs it, and
``os.wait4`` gives its own resource use: wall time, CPU seconds (user + system, every
thread) and peak RSS. The figures are:

- ``trial analyse LOG --rrd OUT`` with the code of each ``--tree`` (default: this
  repository; give an older checkout to compare), and the .rrd's size against the MCAP's;
- with ``--analyse-only``, ``trial analyse LOG`` (no .rrd): what the analysis costs alone;
- with ``--convert``, Rerun's own ``rerun mcap convert LOG -o OUT`` for reference.

The load average is printed before and after: on a shared machine, compare CPU seconds.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _measure(
    cmd: list[str], *, env: dict[str, str] | None = None, quiet: bool = False
) -> dict[str, float]:
    """Run ``cmd`` to its end; its wall, CPU and peak RSS (its own, not this process's)."""
    stderr = subprocess.DEVNULL if quiet else None  # rerun's CLI logs its progress there
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
    _, status, usage = os.wait4(proc.pid, 0)
    wall_s = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited with {proc.returncode}")
    return {
        "wall_s": wall_s,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_gb": usage.ru_maxrss / 1024**2,  # KiB on Linux
    }


def _make_log(path: Path, duration_s: float) -> None:
    sys.path.insert(0, str(ROOT))
    from recorder.record import record
    from recorder.sim import SimSource
    from trials.plans import load_plan

    record(SimSource(load_plan("paper-fig2", [f"duration_s={duration_s}"])), path, force=True)


def _line(what: str, m: dict[str, float], extra: str = "") -> None:
    print(
        f"{what:<48} wall {m['wall_s']:6.1f} s  CPU {m['cpu_s']:6.1f} s  "
        f"peak RSS {m['peak_rss_gb']:5.2f} GB{extra}",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, help="an existing log (else one is simulated)")
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated seconds")
    ap.add_argument("--tree", type=Path, action="append", help="code to run (repeatable)")
    ap.add_argument("--convert", action="store_true", help="also `rerun mcap convert`")
    ap.add_argument("--analyse-only", action="store_true", help="also `trial analyse` alone")
    ap.add_argument("--keep", type=Path, help="keep the files in this folder")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        out = args.keep or Path(scratch)
        out.mkdir(parents=True, exist_ok=True)
        print(f"load average before: {os.getloadavg()[0]:.1f} ({os.cpu_count()} CPUs)")
        log = args.log
        if log is None:
            log = out / "hour.mcap"
            t0 = time.perf_counter()
            _make_log(log, args.duration)
            print(f"simulated {args.duration:.0f} s of log in {time.perf_counter() - t0:.1f} s")
        mcap_bytes = log.stat().st_size
        print(f"{log.name}: {mcap_bytes / 1e6:.1f} MB")
        for k, tree in enumerate(args.tree or [ROOT]):
            env = os.environ | {"PYTHONPATH": str(tree.resolve())}
            rrd = out / f"out{k}.rrd"
            cmd = [sys.executable, "-m", "trials", "analyse", str(log), "--rrd", str(rrd)]
            m = _measure([*cmd, "--force"], env=env)
            ratio = rrd.stat().st_size / mcap_bytes
            size = f"  .rrd {rrd.stat().st_size / 1e6:.1f} MB = {ratio:.3f}x the MCAP"
            _line(f"trial analyse --rrd ({tree.name})", m, size)
        if args.analyse_only:
            env = os.environ | {"PYTHONPATH": str(ROOT)}
            cmd = [sys.executable, "-m", "trials", "analyse", str(log)]
            _line("trial analyse (no .rrd)", _measure(cmd, env=env))
        if args.convert:
            import rerun_cli

            exe = str(Path(rerun_cli.__file__).with_name("rerun"))
            rrd = out / "convert.rrd"
            m = _measure([exe, "mcap", "convert", str(log), "-o", str(rrd)], quiet=True)
            ratio = rrd.stat().st_size / mcap_bytes
            _line("rerun mcap convert", m, f"  .rrd {ratio:.3f}x the MCAP")
        print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
