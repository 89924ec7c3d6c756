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

Run: ``python bench/sim_delay_models.py`` (about 10 s after the JIT warm-up).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _sim_metrics import plan_from, ripple_free, step_metrics

from recorder.sim import simulate
from trials.plans import load_plan

VARIANTS: dict[str, list[str]] = {
    "pure, paper text 0.15 / 0.23 s": ["plant.delay_up_s=0.15", "plant.delay_down_s=0.23"],
    "pure, Table II 0.10 / 0.20 s": ["plant.delay_up_s=0.1", "plant.delay_down_s=0.2"],
    "pure, calibrated 0.098 / 0.173 s (default)": [],
    "pure, default, slow motor (L/R 0.5 ms, I 1)": [
        "plant.motor_inductance_h=0.002",
        "plant.inertia_kg_m2=1.0",
    ],
    "compliance, spring k 500, c_r 5": [
        "plant.delay_model=compliance",
        "plant.support_stiffness_nm_per_rad=500",
        "plant.support_damping_nms_per_rad=5",
    ],
    "compliance, k 500, c_r 30": [
        "plant.delay_model=compliance",
        "plant.support_stiffness_nm_per_rad=500",
        "plant.support_damping_nms_per_rad=30",
    ],
    "compliance, k 800, c_r 30": [
        "plant.delay_model=compliance",
        "plant.support_stiffness_nm_per_rad=800",
        "plant.support_damping_nms_per_rad=30",
    ],
    "compliance, viscoelastic k 500, c_r 300": [
        "plant.delay_model=compliance",
        "plant.support_stiffness_nm_per_rad=500",
        "plant.support_damping_nms_per_rad=300",
    ],
    "backlash 2.6°": ["plant.delay_model=backlash"],
    "backlash 1.5°": ["plant.delay_model=backlash", "plant.backlash_deg=1.5"],
    "none (hydraulic lag only)": ["plant.delay_model=none"],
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


def closed_loop(plan: str, overrides: list[str]) -> tuple[list, np.ndarray]:
    blk = simulate(load_plan(plan, overrides))
    y = ripple_free(blk.state["pressure_bar"], pump_rpm=690.0, rate_hz=1000.0)
    sp = blk.state["setpoint_bar"]
    steps = step_metrics(y, sp, rate_hz=1000.0)
    return steps, y - sp


def main() -> None:
    simulate(load_plan("paper-fig2", ["duration_s=0.1"]))  # JIT warm-up
    head = (
        f"{'model':44s} {'dead time':>14s} {'E=7 react':>10s} {'settle':>9s} {'overshoot':>10s} "
        f"{'p-p':>6s} {'offset':>7s} {'E=30 p-p':>9s} {'react':>7s}"
    )
    units = (
        f"{'':44s} {'down / up s':>14s} {'s':>10s} {'s':>9s} {'%':>10s} "
        f"{'bar':>6s} {'bar':>7s} {'bar':>9s} {'s':>7s}"
    )
    print(head)
    print(units)
    print("-" * len(head))
    for name, ov in VARIANTS.items():
        dn, up = dead_times_s(ov)
        s7, e7 = closed_loop("paper-fig2", ov)
        s30, e30 = closed_loop("paper-fig3", ov)
        offsets, overshoot = [], []
        for s in s7:
            k0 = int(s.start_s * 1000)
            k_end = k0 + 10_000
            offsets.append(float(np.abs(e7[k_end - 2000 : k_end].mean())))
            overshoot.append(
                100.0 * float((e7[k0:k_end] * np.sign(s.size_bar)).max()) / abs(s.size_bar)
            )
        react = "/".join(f"{s.reaction_s:.2f}" for s in s7)
        settle = "/".join(f"{s.settling_s:.1f}" if s.settling_s < 9.9 else ">10" for s in s7)
        osh = "/".join(f"{o:.0f}" for o in overshoot)
        ptp7 = max(s.tail_ptp_bar for s in s7)
        ptp30 = float(np.ptp(e30[-5000:]))
        r30 = f"{s30[0].reaction_s:.3f}" if ptp30 < 0.1 else "cycle"
        print(
            f"{name:44s} {dn:6.3f} / {up:5.3f} {react:>10s} {settle:>9s} {osh:>10s} "
            f"{ptp7:6.3f} {max(offsets):7.3f} {ptp30:9.3f} {r30:>7s}"
        )


if __name__ == "__main__":
    main()
