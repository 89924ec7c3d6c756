"""The kernel gives the same bits whatever CPU it is compiled for, and whether numba
compiled it in the process or loaded it from its cache.

A real second compile in a child process, into an empty cache, for a baseline x86-64
without FMA or AVX (``NUMBA_CPU_NAME=generic``, which runs on any x86-64): the nearest this
machine comes to another CPU's code generation, and a fresh compile against this
process's kernel (which may come from the cache). With numba's ``fastmath``
(reassociation, contraction into fused multiply-adds) this test failed (in longer runs the
controller's state differed as well as the plant truth).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recorder.sim import SimSource
from tests.support.paths import ROOT
from trials.plans import load_plan, parse_plan

STEP = ["duration_s=2", "setpoint.schedule=[[0.0, 2.0], [0.5, 3.0], [1.3, 2.5]]"]
OPEN_LOOP = {
    "name": "open-loop",
    "duration_s": 1.5,
    "controller": {"kind": "open_loop", "voltage_schedule": [[0.0, 8.0], [0.5, -8.0], [1.0, 3.0]]},
}

#: Every delay model, both motor integrators, both plants, every controller kind.
CASES: dict[str, tuple[str | dict, list[str]]] = {
    "backlash-exact": ("paper-fig2", STEP),
    "backlash-rk2": ("paper-fig2", [*STEP, "duration_s=0.6", "plant.motor_integrator=rk2"]),
    "pure": ("paper-fig2", [*STEP, "plant.delay_model=pure"]),
    "compliance": ("paper-fig2", [*STEP, "plant.delay_model=compliance"]),
    "none": ("paper-fig2", [*STEP, "plant.delay_model=none"]),
    "e30-noise": ("paper-fig3", ["duration_s=2", "noise.pressure_sd_bar=0.005"]),
    "reduced": ("paper-fig2", [*STEP, "plant.model=reduced"]),
    "pid": ("paper-fig4", ["duration_s=2"]),
    "open-loop": (OPEN_LOOP, []),
}


def run_cases() -> dict[str, np.ndarray]:
    """Every column of every case, recorded as ``trial record`` does (blocks of 100)."""
    out: dict[str, np.ndarray] = {}
    for name, (plan, sets) in CASES.items():
        src = SimSource(parse_plan(plan) if isinstance(plan, dict) else load_plan(plan, sets))
        blocks = list(src.blocks())
        for topic in ("state", "plant"):
            table = np.concatenate([getattr(b, topic) for b in blocks])
            for field in table.dtype.names or ():
                out[f"{name}/{topic}/{field}"] = table[field]
    return out


def _bits(column: np.ndarray) -> np.ndarray:
    # bit for bit: NaN equals NaN, and -0.0 differs from 0.0
    return column.view(np.uint64) if column.dtype == np.float64 else column


def _in_a_child(tmp_path: Path, label: str, **env: str) -> dict[str, np.ndarray]:
    target = tmp_path / f"{label}.npz"
    code = (
        "import sys, numpy as np\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from tests.recorder.sim.test_reproducible import run_cases\n"
        f"np.savez({str(target)!r}, **run_cases())\n"
    )
    child_env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / f"cache-{label}"), **env}
    subprocess.run([sys.executable, "-c", code], env=child_env, check=True, timeout=900)
    with np.load(target) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.slow
def test_the_same_plan_gives_the_same_bits_on_another_cpu(tmp_path: Path) -> None:
    here = run_cases()
    there = _in_a_child(tmp_path, "generic-cpu", NUMBA_CPU_NAME="generic")
    assert set(there) == set(here)
    differ = [key for key, col in here.items() if not np.array_equal(_bits(col), _bits(there[key]))]
    assert not differ, f"{len(differ)} of {len(here)} columns differ: {differ[:8]}"
