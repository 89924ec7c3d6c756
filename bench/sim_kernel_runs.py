"""Run the simulator's kernel alone a few times, for an instruction count under valgrind.

CPU time on a shared machine grows with the other jobs' load; the number of instructions
the kernel executes does not. Under callgrind the interpreter's start (numpy, numba) takes
minutes, so count only the kernel: start with instrumentation off, let this script warm up
(it loads the kernel from numba's cache and prints ``ready``), then switch it on and let
the runs go::

    NUMBA_CACHE_DIR=/tmp/cache valgrind --tool=callgrind --instr-atstart=no \\
        --toggle-collect='*call_cfunc*' python bench/sim_kernel_runs.py --go /tmp/go &
    # after "ready": callgrind_control -i on; touch /tmp/go
    callgrind_annotate callgrind.out.<pid>

``*call_cfunc*`` is numba's dispatcher calling the compiled kernel: only what runs inside
it is counted (the compiled code has no symbols; the C library's ``exp``, ``sin``... do).
valgrind presents its own CPU to numba, so the first run under it compiles into the cache
for that CPU. With ``PYTHONPATH`` set to another tree it runs that tree's kernel (its
``run_ticks`` must take the same arguments), for a before/after count.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench_sim import SETS, kernel_args, sim_source

from trials.plans import load_plan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=1.0, help="simulated s (1)")
    parser.add_argument("--reps", type=int, default=2, help="kernel runs counted (2)")
    parser.add_argument("--go", type=Path, help="wait for this file before the runs")
    args = parser.parse_args()
    plan = load_plan("paper-fig2", [*SETS[1:], f"duration_s={args.duration}"])
    first = kernel_args(plan)
    fresh = [[a.copy() for a in first] for _ in range(args.reps)]
    print("ready", flush=True)
    while args.go is not None and not args.go.exists():
        time.sleep(0.2)
    for run in fresh:
        sim_source.run_ticks(*run)
    ticks = plan.ticks * args.reps
    print(f"{args.reps} kernel runs of {args.duration:g} s: {ticks} ticks", flush=True)


if __name__ == "__main__":
    main()
