"""Benchmark: load and analyse one hour of 1 kHz log (3.6 M ticks on state AND plant).

    python bench/bench_analyse.py [--log PATH] [--keep] [--skip-baseline]

Writes the hour with the project's writer (unless ``--log`` names an existing one), then
in fresh subprocesses (so imports, page faults and peak memory count as a user sees
them): ``pipeline.loader.load`` alone, ``load`` + every stage (``analyse``), and the
baseline — a plain loop over mcap + mcap-ros2-support's decoded messages of the same two
topics into numpy arrays. Prints wall times, peak RSS and the load speed-up over the
baseline. Not a timed test; run it once, on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

TICKS = 3_600_000
BLOCK = 1000

_CHILD_LOAD = """
import json, resource, sys, time
t0 = time.perf_counter()
from pipeline.loader import load
t1 = time.perf_counter()
log = load(sys.argv[1])
t2 = time.perf_counter()
assert len(log.state) == len(log.plant) == {ticks}
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

_CHILD_ANALYSE = """
import json, resource, sys, time
t0 = time.perf_counter()
from pipeline.analyse import analyse
from pipeline.loader import load
t1 = time.perf_counter()
log = load(sys.argv[1])
t2 = time.perf_counter()
report = analyse(log)
doc = report.to_dict()
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1, "stages_s": t3 - t2,
                  "stage_seconds": doc["analysis"]["stage_seconds"], "errors": doc["errors"],
                  "steps": len(doc["steps"]),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

_CHILD_BASELINE = """
import json, resource, sys, time
import numpy as np
t0 = time.perf_counter()
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
cols = {"/sprayer/state": {}, "/sprayer/plant": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _s, ch, m, d in reader.iter_decoded_messages(topics=list(cols)):
        c = cols[ch.topic]
        c.setdefault("time_ns", []).append(m.log_time)
        for name in d.__slots__:
            if name != "stamp":
                c.setdefault(name, []).append(getattr(d, name))
arrays = {t: {k: np.asarray(v) for k, v in c.items()} for t, c in cols.items()}
t1 = time.perf_counter()
assert len(arrays["/sprayer/state"]["time_ns"]) == {ticks}
print(json.dumps({"load_s": t1 - t0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _blocks() -> Iterator[object]:
    """An hour of a plausible trial: a step every 10 s, 23 Hz pump ripple, a switching u."""
    from trials.contract import PLANT_DTYPE, STATE_DTYPE
    from trials.source import Block

    rng = np.random.default_rng(1)
    t0 = 1_750_000_000_000_000_000
    from scipy.signal import lfilter

    level = 2.0
    zi = np.array([2.0 * (1 - 1e-3 / 0.15)])
    for start in range(0, TICKS, BLOCK):
        k = np.arange(start, start + BLOCK)
        t = k * 1e-3
        sp = np.where((k // 10_000) % 2 == 0, 2.0, 3.0)
        st = np.zeros(BLOCK, STATE_DTYPE)
        st["time_ns"] = t0 + k * 1_000_000
        st["tick"] = k
        # a first-order lag of 0.15 s, carried across blocks
        a = 1e-3 / 0.15
        pressure, zi = lfilter([a], [1.0, a - 1.0], sp, zi=zi)
        level = sp[-1]
        st["pressure_bar"] = pressure + 0.05 * np.sin(2 * np.pi * 23 * t)
        st["pressure_bar"] += 0.003 * rng.standard_normal(BLOCK)
        st["setpoint_bar"] = sp
        st["voltage_v"] = np.where(k % 2 == 0, 10.0, -10.0)
        st["angle_est_deg"] = 65 + 2 * pressure
        st["angle_meas_deg"] = 65 + 2 * pressure - 0.01
        st["sliding_deg"] = st["angle_est_deg"] - 65 - 2 * level
        pl = np.zeros(BLOCK, PLANT_DTYPE)
        pl["time_ns"] = st["time_ns"]
        pl["valve_angle_deg"] = st["angle_est_deg"]
        pl["delay_s"] = 0.15
        pl["valve_pressure_bar"] = pressure
        pl["motor_current_a"] = 0.1 * st["voltage_v"]
        pl["pump_flow_lpm"] = 20 + np.sin(2 * np.pi * 23 * t)
        pl["return_flow_lpm"] = 10.0
        pl["nozzle_flow_lpm"] = 10.0
        yield Block(state=st, plant=pl)


def _metadata() -> dict[str, str]:
    return {
        "source": "sim", "plan": "bench-hour", "plant": "full", "controller": "smc",
        "E": "7", "a": "10", "h_hat_s": "0", "u_d_deg_s": "10", "Km_deg_per_vs": "2",
        "c0_v": "1", "c1_v": "2", "h_min_s": "0.15", "h_max_s": "0.2",
        "sample_rate_hz": "1000", "seed": "1",
    }  # fmt: skip


def _child(code: str, log: Path) -> dict[str, object]:
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code.replace("{ticks}", str(TICKS)), str(log)],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        sys.exit(f"benchmark child failed:\n{out.stderr}")
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    result["process_wall_s"] = time.perf_counter() - t0
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, help="use (or create) this log")
    ap.add_argument("--keep", action="store_true", help="keep the generated log")
    ap.add_argument("--skip-baseline", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-analyse-"))
    log = args.log or tmp / "hour.mcap"
    if not log.exists():
        from recorder.writer import write_log

        t0 = time.perf_counter()
        write_log(log, _blocks(), metadata=_metadata(), plan_text="duration_s = 3600\n")
        print(
            f"wrote {log} ({log.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t0:.1f} s"
        )
    size_mb = log.stat().st_size / 1e6
    load = _child(_CHILD_LOAD, log)
    print(
        f"load only: {load['load_s']:.2f} s (+{load['import_s']:.2f} s imports), "
        f"peak RSS {load['peak_rss_mb']:.0f} MB, file {size_mb:.0f} MB"
    )
    full = _child(_CHILD_ANALYSE, log)
    total = float(full["load_s"]) + float(full["stages_s"])  # type: ignore[arg-type]
    stages = ", ".join(f"{k} {v:.2f}" for k, v in full["stage_seconds"].items())  # type: ignore[union-attr]
    print(
        f"load + every stage: {total:.2f} s (load {full['load_s']:.2f} s, stages "
        f"{full['stages_s']:.2f} s: {stages}), +{full['import_s']:.2f} s imports, "
        f"peak RSS {full['peak_rss_mb']:.0f} MB, {full['steps']} steps, errors {full['errors']}"
    )
    if not args.skip_baseline:
        base = _child(_CHILD_BASELINE, log)
        ratio = float(base["load_s"]) / float(load["load_s"])  # type: ignore[arg-type]
        print(
            f"baseline mcap + mcap-ros2-support loop: {base['load_s']:.1f} s, "
            f"peak RSS {base['peak_rss_mb']:.0f} MB; loader speed-up {ratio:.0f}x"
        )
    if args.log is None and not args.keep:
        log.unlink()
    elif args.log is None:
        print(f"kept {log}")
    if not any(tmp.iterdir()):
        tmp.rmdir()


if __name__ == "__main__":
    main()
