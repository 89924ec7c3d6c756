"""Which model of the paper's direction-dependent "delay" reproduces which claim.

Prints one row per model variant (docs/simulator.md quotes this table):

- dead time up/down: an open-loop identification as one would run it on the rig. From
  rest at 1.5 bar, ±8 V for 1 s with rests between, so that each motion reverses the last;
  the dead time is where a line fitted to the pressure ramp (0.05 → 0.3 bar of change)
  meets the level at the voltage step. The paper reports 0.15 s / 0.23 s.
- E = 7 (paper-fig2, 2 → 3 → 2 bar), each step: 5 % reaction time, settling time (2 %
  band, pump ripple removed), overshoot; over the last 2 s of the steps the largest
  peak-to-peak and the largest mean offset. The paper: settles, reaction 0.7 s.
- E = 30 (paper-fig3): peak-to-peak of the last 5 s and the 5 % reaction time ("cycle":
  a limit cycle). The rig: stable, closed-loop delay ≈ 0.15 s.
- robustness: E = 7 on paper-fig2 at 540 / 760 / 900 rpm, 1 → 2 → 1 and 3 → 5 → 3 bar,
  one or two of seven sections closed: how many of the 16 steps settle (5 s, 2 %, no
  sustained oscillation), the worst settling time, the largest overshoot; and E = 30 at
  900 rpm.

Run: ``python bench/sim_delay_models.py`` (about 30 s after the JIT warm-up).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from recorder.sim import simulate
from tests.support.sim_metrics import StepMetrics, plan_from, ripple_free, step_metrics
from trials.plans import load_plan

_OLD_PLAY = [
    "plant.backlash_deg=2.6",
    "plant.gap_friction_v=0",
    "plant.gap_damping_after_up_nms_per_rad=0",
    "plant.accumulator_gas_l=0.12",
]
VARIANTS: dict[str, list[str]] = {
    "backlash 0.9°, 1.8× slower after up (default)": [],
    "  same, symmetric crossing": ["plant.gap_damping_after_up_nms_per_rad=0"],
    "  same, accumulator 0.12 L": ["plant.accumulator_gas_l=0.12"],
    "  symmetric + 0.09 s transport delay down": [
        "plant.gap_damping_after_up_nms_per_rad=0",
        "plant.transport_delay_down_extra_s=0.09",
    ],
    "backlash 2.6°, frictionless, 0.12 L (before)": _OLD_PLAY,
    "backlash 1.5°, frictionless, 0.12 L (before)": [*_OLD_PLAY, "plant.backlash_deg=1.5"],
    "pure, paper text 0.15 / 0.23 s": [
        "plant.delay_model=pure",
        "plant.delay_up_s=0.15",
        "plant.delay_down_s=0.23",
    ],
    "pure, calibrated 0.106 / 0.182 s": ["plant.delay_model=pure"],
    "pure, 0.098 / 0.173 s, 0.12 L (before)": [
        "plant.delay_model=pure",
        "plant.delay_up_s=0.098",
        "plant.delay_down_s=0.173",
        "plant.accumulator_gas_l=0.12",
    ],
    "compliance, k 500, c_r 30": ["plant.delay_model=compliance"],
    "compliance, k 500, c_r 30, 0.12 L (before)": [
        "plant.delay_model=compliance",
        "plant.accumulator_gas_l=0.12",
    ],
    "compliance, viscoelastic k 500, c_r 300": [
        "plant.delay_model=compliance",
        "plant.support_damping_nms_per_rad=300",
    ],
    "none (hydraulic lag only)": ["plant.delay_model=none"],
}

#: The robustness cases: paper-fig2 (E = 7) with one thing changed (pump speed, step
#: levels, closed sections from t = 0), as users will run it.
CASES: dict[str, tuple[float, list[str]]] = {
    "2-3-2": (690.0, []),
    "540rpm": (540.0, ["pump.schedule=[[0.0, 540.0]]"]),
    "760rpm": (760.0, ["pump.schedule=[[0.0, 760.0]]"]),
    "900rpm": (900.0, ["pump.schedule=[[0.0, 900.0]]"]),
    "1-2-1": (690.0, ["setpoint.schedule=[[0.0, 1.0], [10.0, 2.0], [20.0, 1.0]]"]),
    "3-5-3": (690.0, ["setpoint.schedule=[[0.0, 3.0], [10.0, 5.0], [20.0, 3.0]]"]),
    "1closed": (690.0, ["nozzles.schedule=[[0.0, 63]]"]),
    "2closed": (690.0, ["nozzles.schedule=[[0.0, 31]]"]),
}


def dead_times_s(overrides: list[str], *, volts: float = 8.0) -> tuple[float, float]:
    """(down after up, up after down) open-loop dead time from voltage to pressure."""
    sched = [
        [0.0, 0.0],
        [0.5, volts],
        [1.5, 0.0],
        [2.5, -volts],
        [3.5, 0.0],
        [4.5, volts],
        [5.5, 0.0],
    ]
    plan = plan_from(
        {
            "duration_s": 6.5,
            "plant": {"model": "full"},
            "controller": {"kind": "open_loop", "voltage_schedule": sched},
            "setpoint": {"schedule": [[0.0, 1.5]]},
        },
        overrides,
    )
    y = ripple_free(simulate(plan).state["pressure_bar"], pump_rpm=690.0, rate_hz=1000.0)
    out = []
    for t0_s, sign in ((2.5, -1.0), (4.5, 1.0)):
        k = int(t0_s * 1000)
        rise = (y[k : k + 1000] - y[k]) * sign
        lo = np.flatnonzero(rise > 0.05)
        hi = np.flatnonzero(rise > 0.3)
        if len(lo) == 0 or len(hi) == 0:
            out.append(float("nan"))
            continue
        t = np.arange(lo[0], hi[0]) / 1000.0
        slope, icpt = np.polyfit(t, rise[lo[0] : hi[0]], 1)
        out.append(-icpt / slope)
    return out[0], out[1]


def closed_loop(
    plan: str, overrides: list[str], *, rpm: float = 690.0
) -> tuple[list[StepMetrics], np.ndarray]:
    blk = simulate(load_plan(plan, overrides))
    y = ripple_free(blk.state["pressure_bar"], pump_rpm=rpm, rate_hz=1000.0)
    sp = blk.state["setpoint_bar"]
    steps = step_metrics(y, sp, rate_hz=1000.0)
    return steps, y - sp


def overshoot_pct(steps: list[StepMetrics], err: np.ndarray) -> list[float]:
    out = []
    for s in steps:
        k0 = int(s.start_s * 1000)
        seg = err[k0 : k0 + 10_000] * np.sign(s.size_bar)
        out.append(100.0 * float(seg.max()) / abs(s.size_bar))
    return out


def robustness(overrides: list[str]) -> str:
    """Steps (of 16) that settle within 5 s into 2 % without a sustained oscillation,
    the worst settling time and the largest overshoot, over :data:`CASES`; and E = 30 at
    900 rpm (peak-to-peak of the last 5 s)."""
    ok, worst, osh = 0, 0.0, 0.0
    failed = []
    for name, (rpm, extra) in CASES.items():
        steps, err = closed_loop("paper-fig2", [*overrides, *extra], rpm=rpm)
        for s, o in zip(steps, overshoot_pct(steps, err), strict=True):
            good = s.settling_s < 5.0 and s.tail_ptp_bar < 0.02 * abs(s.size_bar)
            ok += good
            worst = max(worst, s.settling_s)
            osh = max(osh, o)
            if not good and name not in failed:
                failed.append(name)
    _, e30 = closed_loop("paper-fig3", [*overrides, "pump.schedule=[[0.0, 900.0]]"], rpm=900.0)
    worst_txt = f"{worst:.1f}" if worst < 9.9 else ">10"
    return f"{ok:2d}/16 {worst_txt:>6s} {osh:6.0f}  {float(np.ptp(e30[-5000:])):7.3f}  " + (
        ",".join(failed) or "-"
    )


def main() -> None:
    simulate(load_plan("paper-fig2", ["duration_s=0.1"]))  # JIT warm-up
    head = (
        f"{'model':46s} {'dead time':>14s} {'E=7 react':>10s} {'settle':>9s} {'overshoot':>10s} "
        f"{'p-p':>6s} {'offset':>7s} {'E=30 p-p':>9s} {'react':>7s}"
    )
    units = (
        f"{'':46s} {'down / up s':>14s} {'s':>10s} {'s':>9s} {'%':>10s} "
        f"{'bar':>6s} {'bar':>7s} {'bar':>9s} {'s':>7s}"
    )
    print(head)
    print(units)
    print("-" * len(head))
    for name, ov in VARIANTS.items():
        dn, up = dead_times_s(ov)
        s7, e7 = closed_loop("paper-fig2", ov)
        s30, e30 = closed_loop("paper-fig3", ov)
        offsets = []
        for s in s7:
            k_end = int(s.start_s * 1000) + 10_000
            offsets.append(float(np.abs(e7[k_end - 2000 : k_end].mean())))
        react = "/".join(f"{s.reaction_s:.2f}" for s in s7)
        settle = "/".join(f"{s.settling_s:.1f}" if s.settling_s < 9.9 else ">10" for s in s7)
        osh = "/".join(f"{o:.0f}" for o in overshoot_pct(s7, e7))
        ptp7 = max(s.tail_ptp_bar for s in s7)
        ptp30 = float(np.ptp(e30[-5000:]))
        r30 = f"{s30[0].reaction_s:.3f}" if ptp30 < 0.1 else "cycle"
        print(
            f"{name:46s} {dn:6.3f} / {up:5.3f} {react:>10s} {settle:>9s} {osh:>10s} "
            f"{ptp7:6.3f} {max(offsets):7.3f} {ptp30:9.3f} {r30:>7s}"
        )
    print()
    print("robustness of E = 7 over: " + ", ".join(CASES))
    print(f"{'model':46s} {'ok':>5s} {'worst':>6s} {'osh %':>6s}  {'E30@900':>7s}  failing")
    for name, ov in VARIANTS.items():
        print(f"{name:46s} {robustness(ov)}")


if __name__ == "__main__":
    main()
