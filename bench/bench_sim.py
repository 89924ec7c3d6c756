"""Simulator speed and accuracy (printed figures, not a timed test).

1. JIT: time of the first call (numba compiles, or loads its cache) and of a warm call.
2. Accuracy: paper-fig2 (10 s, 2 → 3 bar at 1 s, no sensor noise) at the default step
   against a 1 µs reference (1000 hydraulic sub-steps a tick, exact motor), and at other
   steps: max |Δ pressure| at the sensor.
3. Speed: ×real time of the full plant with the SMC after warm-up, best of 5, one core
   (wall and CPU time; on a shared machine the CPU figure is the one-core speed).
4. The same 10 s run with scipy's solve_ivp (LSODA), restarted at every 1 ms controller
   sample (the SMC's zero-order hold), as a ratio. The LSODA model is the same plant with
   the stick–slip friction regularised (tanh, 10⁻⁴ rad/s) because an ODE solver cannot
   switch a stuck flag; the delayed angle is held over each 1 ms sample.

Run: ``python bench/bench_sim.py`` (about a minute; the LSODA part dominates), or
``python bench/bench_sim.py --speed-only`` for the default row of 3 alone (a few seconds;
with ``PYTHONPATH`` set to another tree it times that tree's kernel, for before/after
comparisons run interleaved).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

import recorder.sim.source as sim_source
from recorder.sim import PlantParams, simulate
from trials.plans import Plan, load_plan

SETS = ["duration_s=10", "setpoint.schedule=[[0.0, 2.0], [1.0, 3.0]]", "noise.pressure_sd_bar=0"]


def _plan(extra: list[str] | None = None) -> Plan:
    return load_plan("paper-fig2", [*SETS, *(extra or [])])


def best_of(plan: Plan, reps: int = 5) -> tuple[float, float]:
    """(best wall s, best CPU s) over ``reps`` runs; CPU time is the one-core figure on a
    shared machine (wall time also counts the time other jobs hold the core)."""
    best_wall = best_cpu = math.inf
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate(plan)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def kernel_args(plan: Plan) -> tuple[Any, ...]:
    """The arguments of the one ``run_ticks`` call that simulates ``plan`` whole.

    Taken from the simulator's own call (its packed parameters, schedules and initial
    state), so that the timing below covers the kernel alone, not the schedules before it
    or the message arrays built after it; the same code times any tree whose ``run_ticks``
    has this signature (``PYTHONPATH`` set to it).
    """
    captured: list[tuple[Any, ...]] = []
    real = sim_source.run_ticks

    def capture(*args: Any) -> int:
        captured.append(tuple(a.copy() for a in args))
        return int(real(*args))

    sim_source.run_ticks = capture
    try:
        simulate(plan)
    finally:
        sim_source.run_ticks = real
    (args,) = captured
    return args


def kernel_best_of(plan: Plan, reps: int) -> tuple[float, float, float]:
    """(best CPU s, median CPU s, best wall s) of the kernel alone over ``reps`` runs.

    The CPU time is the one that holds on a shared machine: wall time also counts the
    time other jobs hold the core, CPU time only the time this process ran (it still
    grows somewhat with load, through shared caches, so compare trees run interleaved).
    Each run starts from a fresh copy of the initial state; copying is not timed.
    """
    args = kernel_args(plan)
    cpus: list[float] = []
    best_wall = math.inf
    for _ in range(reps):
        fresh = [a.copy() for a in args]
        t0, c0 = time.perf_counter(), time.process_time()
        sim_source.run_ticks(*fresh)
        cpus.append(time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - t0)
    return min(cpus), statistics.median(cpus), best_wall


def lsoda_run(plan: Plan) -> tuple[np.ndarray, float]:
    """The full plant + SMC with solve_ivp(LSODA) between samples: (pressure, CPU s)."""
    prm = PlantParams()
    r, ind, inertia = prm.motor_resistance_ohm, prm.motor_inductance_h, prm.inertia_kg_m2
    bl, c, fc = prm.Bl_nm_per_a, prm.damping_nms_per_rad, prm.coulomb_nm
    kp, rn, b, x0 = (
        prm.pump_flow_m3_s,
        prm.nozzle_resistance,
        prm.return_slope_per_deg,
        prm.x1_zero_deg,
    )
    kappa, const = prm.kappa, prm.accumulator_constant
    w, z = 2 * math.pi * prm.duct_freq_hz, prm.duct_damping
    relief_pa, relief_g = prm.relief_bar * 1e5, kp / (prm.relief_full_flow_bar * 1e5)
    omega = 2 * math.pi * 690.0 / 60.0
    km, c0, c1 = prm.Km_deg_per_vs, prm.c0_v, prm.c1_v
    a_, b_, g_ = prm.alpha_sqrt_pa, prm.beta_sqrt_pa_deg, prm.gamma_deg
    E, a_gain, ud = 7.0, 10.0, prm.u_d_deg_s
    deg = math.pi / 180.0
    dt_line = 2e-4
    lag_up, lag_dn = round(prm.delay_up_s / dt_line), round(prm.delay_down_s / dt_line)

    def sq(p: float) -> float:
        return math.sqrt(p) if p >= 1e3 else p / math.sqrt(1e3)

    n = plan.ticks
    x1_0 = prm.angle_for_pressure_deg(2.0)
    p0 = 2e5
    y = np.array([0.0, 0.0, x1_0 * deg, p0, p0, 0.0])  # i, v, x1, x3, d1, d2
    line = np.full(int(0.3 / dt_line) + n * 5 + 10, x1_0)
    li = 1
    direction, ext, lag = 1, x1_0, lag_up
    xhat = x1_0
    out = np.empty(n)
    t0 = time.process_time()
    for k in range(n):
        t = k / 1000.0
        yb = y[4] * 1e-5
        rm = math.sqrt(max(yb, 0.0) * 1e5)
        x1m = (b_ - g_ * rm) / (rm - a_)
        sp = 2.0 if t < 1.0 else 3.0
        rs = math.sqrt(sp * 1e5)
        xd = (b_ - g_ * rs) / (rs - a_)
        s = xhat - xd
        sg = 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)
        corr = x1m - xhat
        u = min(max(-(ud * sg + E * corr + a_gain * s) / km, -14.0), 14.0)
        fd = 0.0 if abs(u) < c1 else u - math.copysign(c0, u)
        xhat += 1e-3 * (km * fd + E * corr)
        out[k] = yb
        xdel = line[li - 1 - lag]

        def rhs(tt: float, q: np.ndarray, u=u, xdel=xdel) -> list[float]:
            i, v, _x, x3, d1, d2 = q
            torque = bl * i - c * v - fc * math.tanh(v / 1e-4)
            f_ret = b * max(xdel - x0, prm.return_min_deg)
            qp = kp * 0.5 * math.pi * abs(math.sin(omega * tt))
            qa = qp - sq(x3) / f_ret - sq(d1) / rn - relief_g * max(x3 - relief_pa, 0.0)
            pabs = max(1e5 + x3, 1e3)
            return [
                (u - r * i - bl * v) / ind,
                torque / inertia,
                v,
                kappa * pabs * (pabs / const) ** (1 / kappa) * qa,
                d2,
                w * w * (x3 - d1) - 2 * z * w * d2,
            ]

        sol = solve_ivp(
            rhs, (t, t + 1e-3), y, method="LSODA", rtol=1e-6, atol=1e-9, dense_output=True
        )
        for j in range(5):
            xa = sol.sol(t + (j + 1) * dt_line)[2] / deg
            line[li] = xa
            li += 1
            if direction > 0:
                ext = max(ext, xa)
                if ext - xa > prm.direction_hysteresis_deg:
                    direction, ext = -1, xa
            else:
                ext = min(ext, xa)
                if xa - ext > prm.direction_hysteresis_deg:
                    direction, ext = 1, xa
            target = lag_up if direction > 0 else lag_dn
            lag = lag + 1 if lag < target else min(lag, target)
        y = sol.y[:, -1]
    return out, time.process_time() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--speed-only", action="store_true", help="only the default step's speed (part 3)"
    )
    parser.add_argument(
        "--reps", type=int, default=30, help="kernel runs for --speed-only (default 30)"
    )
    args = parser.parse_args()
    if args.speed_only:
        plan = _plan()
        simulate(plan)  # compile or load from numba's cache
        best, median, wall = kernel_best_of(plan, args.reps)
        sim_wall, sim_cpu = best_of(plan)
        print(
            f"default step, kernel alone, best of {args.reps}: {best:.5f} s CPU for 10 s "
            f"({10.0 / best:.0f}x real time; median {median:.5f} s, {10.0 / median:.0f}x; "
            f"best wall {wall:.5f} s, {10.0 / wall:.0f}x)"
        )
        print(
            f"default step, simulate() whole, best of 5: {sim_cpu:.5f} s CPU "
            f"({10.0 / sim_cpu:.0f}x real time), {sim_wall:.5f} s wall ({10.0 / sim_wall:.0f}x)"
        )
        return
    t0 = time.perf_counter()
    simulate(_plan(["duration_s=0.01"]))
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(_plan(["duration_s=0.01"]))
    warm_s = time.perf_counter() - t0
    print(
        f"JIT: first call {first_s:.2f} s (compile or cache load), warm call {warm_s * 1e3:.1f} ms"
    )

    ref = simulate(_plan(["plant.substeps_per_tick=1000"])).state["pressure_bar"]
    # the default play's exact motor phases against 1 µs RK2 steps of motor and valve
    ref_rk2 = simulate(_plan(["plant.substeps_per_tick=1000", "plant.motor_integrator=rk2"])).state[
        "pressure_bar"
    ]
    print(
        "\n1 µs references: exact motor against 1 µs RK2 motor steps, max |Δp| "
        f"{float(np.abs(ref - ref_rk2).max()):.5f} bar"
    )
    print(
        f"\naccuracy vs 1 µs reference, paper-fig2 10 s, delay model "
        f"{PlantParams().delay_model.label} (default), and speed (best of 5):"
    )
    print(
        f"{'hydraulic step':>15s} {'max |Δp| bar':>13s} {'wall s':>8s} {'x real (wall)':>14s} "
        f"{'CPU s':>8s} {'x real (CPU)':>13s}"
    )
    default_n = PlantParams().substeps_per_tick
    default_cpu = math.nan
    for n_sub in (20, 10, 5, 4, 2):
        plan = _plan([f"plant.substeps_per_tick={n_sub}"])
        err = float(np.abs(simulate(plan).state["pressure_bar"] - ref).max())
        wall, cpu = best_of(plan)
        mark = "  (default)" if n_sub == default_n else ""
        print(
            f"{1000 / n_sub:12.0f} µs {err:13.5f} {wall:8.4f} {10.0 / wall:14.0f} "
            f"{cpu:8.4f} {10.0 / cpu:13.0f}{mark}"
        )
        if n_sub == default_n:
            default_cpu = cpu

    wall_600, cpu_600 = best_of(load_plan("paper-fig2", ["duration_s=600"]), reps=2)
    print(
        f"\n600 s of paper-fig2 (with noise, all topics built): {wall_600:.2f} s wall, "
        f"{cpu_600:.2f} s CPU ({600 / cpu_600:.0f}x real time on CPU)"
    )

    # the LSODA model implements the pure delay: compare it with the kernel on that model
    pure = ["plant.delay_model=pure"]
    ref_pure = simulate(_plan([*pure, "plant.substeps_per_tick=1000"])).state["pressure_bar"]
    plan_pure = _plan(pure)
    err_pure = float(np.abs(simulate(plan_pure).state["pressure_bar"] - ref_pure).max())
    _wall_pure, cpu_pure = best_of(plan_pure)
    print(
        f"\npure delay model, default step: max |Δp| {err_pure:.5f} bar, "
        f"{10.0 / cpu_pure:.0f}x real time (CPU)"
    )
    print("\nsolve_ivp(LSODA), restarted every 1 ms, same 10 s run, pure delay model ...")
    p_lsoda, wall_lsoda = lsoda_run(plan_pure)
    print(
        f"LSODA: {wall_lsoda:.1f} s CPU ({10.0 / wall_lsoda:.2f}x real time); kernel "
        f"{cpu_pure:.4f} s CPU: ratio {wall_lsoda / cpu_pure:.0f}x "
        f"(default model: {wall_lsoda / default_cpu:.0f}x)"
    )
    dev = np.abs(p_lsoda - ref_pure)
    print(
        f"LSODA vs reference (regularised friction): max |Δp| {dev.max():.4f} bar, "
        f"mean {dev.mean():.4f} bar"
    )


if __name__ == "__main__":
    main()
