"""The PID baseline's tuning on the default full plant (docs/simulator.md, Controllers).

    python bench/pid_tuning.py            # the three steps and the chosen gains (~20 s)
    python bench/pid_tuning.py --search   # also the hand-tuning grids (411 sets, ~3 min)

Settling is the last exit from the 2 % band of the ripple-free pressure in the 10 s after
a step (the metric of tests/support/sim_metrics.py).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from recorder.sim import simulate
from tests.support.sim_metrics import oscillation_rad_s, ripple_free, step_metrics
from trials.plans import load_plan

RATE_HZ = 1000.0
STEPS_232 = "[[0.0, 2.0], [10.0, 3.0], [20.0, 2.0]]"
#: name → overrides of the fixture (2 → 3 → 2 bar, 690 rpm, all sections unless said)
FIXTURES: dict[str, dict[str, Any]] = {
    "2-3-2": {},
    "1-2-1": {"sched": "[[0.0, 1.0], [10.0, 2.0], [20.0, 1.0]]"},
    "1.5-2.5": {"sched": "[[0.0, 1.5], [10.0, 2.5], [20.0, 1.5]]"},
    "3-5-3": {"sched": "[[0.0, 3.0], [10.0, 5.0], [20.0, 3.0]]"},
    "540rpm": {"rpm": 540.0},
    "760rpm": {"rpm": 760.0},
    "900rpm": {"rpm": 900.0},
    "1closed": {"extra": ("nozzles.schedule=[[0.0, 126]]",)},
    "2closed": {"extra": ("nozzles.schedule=[[0.0, 124]]",)},
    "plan": {"sched": "[[0.0, 3.0], [20.0, 2.0]]", "duration_s": 40.0, "init": "67.0"},
}
Gains = tuple[float, float, float, float]  # K_θ V/°, kp V/bar, ki V/(bar·s), kd V·s/bar


def run(
    gains: Gains,
    *,
    sched: str = STEPS_232,
    duration_s: float = 30.0,
    rpm: float = 690.0,
    init: str = "nan",
    extra: tuple[str, ...] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Ripple-free pressure and set point of paper-fig4 with these gains and this fixture."""
    k_theta, kp, ki, kd = gains
    overrides = [
        f"setpoint.schedule={sched}",
        f"duration_s={duration_s}",
        f"plant.initial_angle_deg={init}",
        f"pump.schedule=[[0.0, {rpm}]]",
        f"controller.inner_kp_v_per_deg={k_theta}",
        f"controller.kp_v_per_bar={kp}",
        f"controller.ki_v_per_bar_s={ki}",
        f"controller.kd_v_s_per_bar={kd}",
        *extra,
    ]
    blk = simulate(load_plan("paper-fig4", overrides))
    y = ripple_free(blk.state["pressure_bar"], pump_rpm=rpm, rate_hz=RATE_HZ)
    return y, blk.state["setpoint_bar"]


def steps(gains: Gains, **fixture: Any) -> list[tuple[float, float, float, float]]:
    """(settling s, overshoot %, last-2-s p-p bar, window s) of every set-point step."""
    y, sp = run(gains, **fixture)
    starts = [*(np.flatnonzero(np.diff(sp)) + 1), len(sp)]
    out = []
    for s, k, end in zip(step_metrics(y, sp, rate_hz=RATE_HZ), starts, starts[1:], strict=False):
        window = y[k : min(end, k + round(10 * RATE_HZ))]
        overshoot = max(0.0, float(np.max(np.sign(s.size_bar) * (window - sp[k]))))
        window_s = (end - k) / RATE_HZ
        out.append((s.settling_s, 100 * overshoot / abs(s.size_bar), s.tail_ptp_bar, window_s))
    return out


def failed(step: tuple[float, float, float, float], size_bar: float) -> bool:
    settling_s, _, ptp_bar, window_s = step
    return settling_s >= window_s - 0.02 or ptp_bar > 0.02 * size_bar


def survey(
    gains: Gains,
) -> tuple[int, float, dict[str, list[tuple[float, float, float, float]]]]:
    """Failed steps and the median settling over all fixtures."""
    res = {name: steps(gains, **fx) for name, fx in FIXTURES.items()}
    fails = sum(
        failed(st, 2.0 if name == "3-5-3" else 1.0) for name, sts in res.items() for st in sts
    )
    median_s = float(np.median([st[0] for sts in res.values() for st in sts]))
    return fails, median_s, res


def show(res: dict[str, list[tuple[float, float, float, float]]]) -> str:
    return "  ".join(
        f"{n} " + "/".join(f"{s:.1f}s{'!' if p > 0.02 else ''}" for s, _, p, _ in sts)
        for n, sts in res.items()
    )


def inner_loop() -> None:
    print("1. proportional angle loop alone: offset bar / overshoot % per step, last 5 s p-p")
    for k_theta in (1.0, 3.0, 6.0, 7.0, 8.0, 10.0, 20.0, 30.0):
        row = []
        for name in ("2-3-2", "1-2-1", "760rpm"):
            fx = FIXTURES[name]
            y, sp = run((k_theta, 0.0, 0.0, 0.0), **fx)
            sts = steps((k_theta, 0.0, 0.0, 0.0), **fx)
            off = y[19000] - sp[19000]
            tail = y[25000:]
            w = oscillation_rad_s(tail, rate_hz=RATE_HZ) if np.ptp(tail) > 0.05 else float("nan")
            osh = "/".join(f"{o:.0f}" for _, o, _, _ in sts)
            row.append(f"{name} off {off:+.2f} osh {osh} p-p {np.ptp(tail):.2f} w {w:.1f}")
        print(f"  K_θ {k_theta:4.0f} V/°: " + " | ".join(row))


def ziegler_nichols(k_theta: float) -> tuple[float, float]:
    print(f"2. kp alone around K_θ = {k_theta:g} V/°: p-p over 10 s windows, 60 s at each level")
    sched = "[[0.0, 2.0], [10.0, 3.0], [70.0, 2.0]]"
    ku = tu = float("nan")
    for kp in (28.0, 29.0, 30.0, 30.5, 31.0, 32.0, 32.5):
        y, _ = run((k_theta, kp, 0.0, 0.0), sched=sched, duration_s=130.0)
        p3 = [np.ptp(y[a : a + 10000]) for a in (20000, 40000, 60000)]
        p2 = [np.ptp(y[a : a + 10000]) for a in (80000, 100000, 120000)]
        w = oscillation_rad_s(y[100000:130000], rate_hz=RATE_HZ)
        print(f"  kp {kp:5.1f}: 3 bar {np.round(p3, 3)}  2 bar {np.round(p2, 3)}  w {w:.2f} rad/s")
        if np.isnan(ku) and min(p2) > 0.2:
            ku, tu = (
                kp - 0.25,
                2 * np.pi / w,
            )  # midway between the last quiet and this one
    return ku, tu


def main() -> None:
    inner_loop()
    k_theta = 7.0
    ku, tu = ziegler_nichols(k_theta)
    zn: Gains = (k_theta, 0.6 * ku, 1.2 * ku / tu, 0.075 * ku * tu)
    print(
        f"  Ku = {ku:.2f} V/bar, Tu = {tu:.3f} s → "
        f"ZN kp {zn[1]:.2f}, ki {zn[2]:.1f}, kd {zn[3]:.2f}"
    )
    for gains in (
        zn,
        (4.0, 2.0, 10.0, 0.0),
        (4.0, 2.0, 5.0, 0.0),
        (1.0, 2.0, 1.5, 0.1),
    ):
        fails, median_s, res = survey(gains)
        print(
            f"3. {np.round(gains, 2)}: {fails}/19 failed, median {median_s:.2f} s\n   {show(res)}"
        )
    if "--search" in sys.argv:
        grid = itertools.chain(
            itertools.product([1, 2, 4, 7], [0, 2, 5, 10], [1, 2, 5, 10, 20], [0, 0.2, 0.5]),
            itertools.product([3, 4, 5], [1, 2, 3], [7, 10, 14], [0, 0.05, 0.1]),
            itertools.product([2, 3, 4], [2, 3, 4, 5], [5, 6, 7, 8], [0, 0.05]),
        )
        seen = sorted({tuple(float(v) for v in g) for g in grid})
        ranked = sorted((*survey(g)[:2], g) for g in seen)  # type: ignore[arg-type]
        print(f"grid: {len(seen)} sets; best by (failed steps, median settling):")
        for fails, median_s, g in ranked[:10]:
            print(f"  {g}: {fails}/19 failed, median {median_s:.2f} s")


if __name__ == "__main__":
    main()
