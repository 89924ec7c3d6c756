"""The paper over populations: the sweeps of docs/simulator.md ("Sweeps"), regenerated.

Runs the named ``trial sweep`` / ``trial robustness`` / ``trial stability`` commands into
OUT (one store each, ``--workers 1`` under ``nice -n 19``; an interrupted run resumes
where it stopped, a finished store is not run again) and prints the markdown tables the
docs quote:

1. **Populations** (``pop-*``): 200 plants drawn by one Latin hypercube (the same
   ``--random`` ranges and plan seed, so the same 200 plants and the same sensor noise)
   under the SMC with E = 7 (the paper's design, a = 10, ĥ = 0; once designed for each
   plant drawn, once with its design model fixed at Table II), the SMC with E = 30 and
   the PID baseline (``paper-fig4``'s gains), all on paper-fig2's set-point schedule,
   2 → 3 bar at 10 s and 3 → 2 bar at 20 s, 30 s, every run starting at rest at 2 bar.
   The plant: c0 = c1 ±20 % (together: Table II has c1 = c0; and the same friction felt
   by the motor alone in the play, ``gap_friction_v``), Km ±20 %, the play ±20 %,
   the extra damping of the crossing after an upward motion (the slow direction's dead
   time) ±20 %, the pump 540–900 rpm, one to three of seven sections shut.
2. **Full-plant maps** (``map-full-*``) of E against each delay model's own size: the
   constant delay h (``pure``, up = down), the play (``backlash``), the support stiffness
   (``compliance``: the wind-up after a reversal is (Fc + Fs)/k), on ``paper-fig3`` as it
   is (2 → 3 bar at 5 s, 20 s); the same grids on the reduced plant (``map-reduced-*``) but
   for the pure delay, whose reduced map is the Theorem 2 sweep of the docs (40 s trials).
   Beside each x the open-loop dead times of the full plant, measured as
   ``bench/sim_delay_models.py`` does (±8 V after a reversal).

Run from the repository root: ``python bench/sweep_science.py OUT`` (``--tables`` only
prints the tables of an OUT already made). About 2,400 points, 0.15–0.3 s of CPU each:
537 s CPU in all, 1361 s wall at a load of 6–9 (2026-12-17), before the fixed-design
population (200 points, 31 s CPU of its own sweep at a load of 1.5); about 10 minutes on
two quiet cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sim_delay_models import dead_times_s  # bench/, the script's own folder

from trials.campaign.stability import Verdict, verdict

#: paper-fig2's own steps, for the PID too. Not sooner after the start: the response
#: depends on how long the loop has run (E = 7, default plant: 22 % overshoot on a step at
#: 1 s, 12 % at 5 s, 0.3 % at 10 s; measured with trial analyse), so a shorter lead-in
#: would not be Fig. 2's case.
POP_SETS = [
    "--set", "seed=1", "--set", "duration_s=30",
    "--set", "setpoint.schedule=[[0.0,2.0],[10.0,3.0],[20.0,2.0]]",
]  # fmt: skip
#: The population's keys and ranges (``--random KEY=LOW:HIGH``).
POP_RANDOM = {
    # the motor and gearbox's Coulomb friction: in contact (c0, c1) and in the play alike
    "plant.c0_v,plant.c1_v,plant.gap_friction_v": (2.176, 3.264),
    "plant.Km_deg_per_vs": (1.368, 2.052),
    "plant.backlash_deg": (0.72, 1.08),
    "plant.gap_damping_after_up_nms_per_rad": (89.6, 134.4),
    "pump.rpm": (540.0, 900.0),
    "nozzles.shut": (0.5, 3.5),
}
POP_SAMPLES = 200
#: The SMC's design model fixed at Table II (recorder/sim/params.py PlantParams), so that
#: the controller does not follow the plant drawn (controller.design_*).
FIXED_DESIGN = [
    "--set", "controller.design_Km_deg_per_vs=1.71", "--set", "controller.design_c0_v=2.72",
    "--set", "controller.design_c1_v=2.72", "--set", "controller.design_u_d_deg_s=6.84",
]  # fmt: skip
POPULATIONS = {
    "pop-smc-e7": ("paper-fig2", ["--set", "controller.E=7"]),
    "pop-smc-e7-fixed": ("paper-fig2", ["--set", "controller.E=7", *FIXED_DESIGN]),
    "pop-smc-e30": ("paper-fig2", ["--set", "controller.E=30"]),
    # the PID plan starts with the valve open; here at rest at 2 bar like the SMC
    "pop-pid": ("paper-fig4", ["--set", "plant.initial_angle_deg=nan"]),
}
DESIGNS = {
    "pop-smc-e7": "SMC E = 7",
    "pop-smc-e7-fixed": "SMC E = 7, fixed design",
    "pop-smc-e30": "SMC E = 30",
    "pop-pid": "PID (Fig. 4)",
}

#: paper-fig3 as it is (2 → 3 bar at 5 s, 20 s), E and the delay model's size swept
MAP_SETS: list[str] = []
E_GRID = "controller.E=4:100:40:log"  # an 8.6 % step
#: model: (x key(s) to --grid, the x key of the map, grid spec, plant models)
MAPS: dict[str, tuple[str, str, str, tuple[str, ...]]] = {
    "pure": ("plant.delay_up_s,plant.delay_down_s", "plant.delay_up_s", "0.05:0.4:8", ("full",)),
    "backlash": ("plant.backlash_deg", "plant.backlash_deg", "0.3:2.4:8", ("full", "reduced")),
    "compliance": (
        "plant.support_stiffness_nm_per_rad",
        "plant.support_stiffness_nm_per_rad",
        "125:2000:8:log",
        ("full", "reduced"),
    ),
}


def trial(args: Sequence[str]) -> None:
    cmd = ["nice", "-n", "19", "trial", *args]
    print("$ " + " ".join(a if " " not in a and "[" not in a else repr(a) for a in cmd[3:]))
    sys.stdout.flush()
    subprocess.run(cmd, check=True)


def run(out: Path) -> None:
    t0 = time.perf_counter()
    randoms = [a for k, (lo, hi) in POP_RANDOM.items() for a in ("--random", f"{k}={lo}:{hi}")]
    for name, (plan, sets) in POPULATIONS.items():
        store = out / name
        trial(["sweep", plan, *POP_SETS, *sets, *randoms, "--samples", str(POP_SAMPLES),
               "--store", str(store), "--workers", "1"])  # fmt: skip
        trial(["robustness", str(store), "--json", str(out / f"{name}.json"), "--force"])
    for model, (keys, xkey, spec, plants) in MAPS.items():
        for plant in plants:
            store = out / f"map-{plant}-{model}"
            trial(["sweep", "paper-fig3", *MAP_SETS, "--set", f"plant.model={plant}",
                   "--set", f"plant.delay_model={model}", "--grid", f"{keys}={spec}",
                   "--grid", E_GRID, "--store", str(store), "--workers", "1"])  # fmt: skip
            trial(["stability", str(store), "--x", xkey, "--y", "controller.E",
                   "-o", str(out / f"map-{plant}-{model}.png"),
                   "--json", str(out / f"map-{plant}-{model}.json"), "--force"])  # fmt: skip
    cpu = os.times()
    print(
        f"(all sweeps: {time.perf_counter() - t0:.0f} s wall, "
        f"{cpu.children_user + cpu.children_system:.0f} s CPU of the trial processes)"
    )


# --- the tables ------------------------------------------------------------------------
def _f(x: float | None, digits: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _rows(store: Path) -> list[dict[str, Any]]:
    return pq.read_table(store / "points.parquet").to_pylist()


def population_tables(out: Path) -> None:
    docs = {name: json.loads((out / f"{name}.json").read_text()) for name in POPULATIONS}
    all_axes = [k for joined in POP_RANDOM for k in joined.split(",")]
    off = {name: _recheck(out, name, all_axes) for name in POPULATIONS}
    print("| design | settled | of which off the set point | limit cycle | not settled "
          "| errors | settling time median / p90 [s] | overshoot median / p90 [%] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, d in docs.items():
        ran = d["points"] - d["errors"]
        rest = ran - d["settled"] - d["limit_cycles"]
        t, o = d["settling_time_s"], d["overshoot_pct"]
        share = f"{d['settled']}/{ran} ({100 * d['fraction_settled']:.0f} %)"
        times = f"{_f(t['median'])} / {_f(t['p90'])}"
        if d["off_setpoint"] != off[name]:  # trial robustness's count against the re-analysis
            print(f"({DESIGNS[name]}: robustness counts {d['off_setpoint']} off the set point, "
                  f"the re-recorded logs {off[name]})")  # fmt: skip
        print(f"| {DESIGNS[name]} | {share} | {d['off_setpoint']} | {d['limit_cycles']} | {rest} | "
              f"{d['errors']} | {times} | {_f(o['median'], 1)} / {_f(o['p90'], 1)} |")  # fmt: skip
    print()
    # a joined key (c0 and c1 move together) is one column of ρ, under its first name
    keys = [k.split(",")[0] for k in POP_RANDOM]
    head = " | ".join(f"{DESIGNS[n]}: ρ settled / ρ settling time" for n in docs)
    print(f"| key | {head} |")
    print("|---|" + "---|" * len(docs))
    for key in sorted(keys):
        cells = []
        for d in docs.values():
            s = next(s for s in d["sensitivity"] if s["key"] == key)
            cells.append(f"{_f(s['rho_settled'])} / {_f(s['rho_settling_time'])}")
        joined = next(k for k in POP_RANDOM if k.split(",")[0] == key)
        print(f"| `{joined}` | " + " | ".join(cells) + " |")
    print()
    _paired(out)


def _paired(out: Path) -> None:
    """E = 7 against E = 30 and the PID, plant by plant (the same draws)."""
    axes = [k.split(",")[0] for k in POP_RANDOM]
    stable: dict[str, dict[tuple[float, ...], bool]] = {}
    for name in POPULATIONS:
        stable[name] = {tuple(r[a] for a in axes): verdict(r).settles for r in _rows(out / name)}
    plants = sorted(set.intersection(*(set(s) for s in stable.values())))
    e7, e30, pid = stable["pop-smc-e7"], stable["pop-smc-e30"], stable["pop-pid"]
    fixed = stable["pop-smc-e7-fixed"]
    print(f"{len(plants)} plants in all populations (same draws).")
    for label, other in (("E = 30", e30), ("the PID", pid), ("the fixed design", fixed)):
        both = sum(e7[p] and other[p] for p in plants)
        only7 = sum(e7[p] and not other[p] for p in plants)
        only_o = sum(other[p] and not e7[p] for p in plants)
        print(f"- E = 7 against {label}: both settle {both}, only E = 7 {only7}, "
              f"only {label} {only_o}, neither {len(plants) - both - only7 - only_o}")  # fmt: skip
    print()
    for name in POPULATIONS:
        bad = [r for r in _rows(out / name) if not verdict(r).settles]
        print(f"{DESIGNS[name]}: {len(bad)} plants not settled" + (":" if bad else ""))
        for r in bad[:6]:
            what = ", ".join(f"{a.split('.')[1]} {r[a]:.3g}" for a in axes)
            lc = f", limit cycle {r['limit_cycle_pp_bar']:.3f} bar p-p" if r["limit_cycle"] else ""
            print(f"  - {verdict(r).value}{lc}: {what}")
    print()
    _fixed_design(out)
    _amplitude(out, axes)
    print("E = 30 settles, by thirds of each key's range (the lower / middle / upper third):")
    print()
    print("| key | E = 30 settled: low / mid / high third | E = 7 | PID |")
    print("|---|---|---|---|")
    for i, key in enumerate(POP_RANDOM):
        lo, hi = POP_RANDOM[key]
        cells = []
        for pop in (e30, e7, pid):
            parts = []
            for third in range(3):
                a, b = lo + (hi - lo) * third / 3, lo + (hi - lo) * (third + 1) / 3
                here = [p for p in plants if a <= p[i] < b or (third == 2 and p[i] == hi)]
                parts.append(f"{sum(pop[p] for p in here)}/{len(here)}")
            cells.append(" / ".join(parts))
        print(f"| `{key}` [{lo:g}, {hi:g}] | " + " | ".join(cells) + " |")
    print()


def _in_third(x: float, lo: float, hi: float, third: int) -> bool:
    """x in the lower (0), middle (1) or upper (2) third of [lo, hi]."""
    a, b = lo + (hi - lo) * third / 3, lo + (hi - lo) * (third + 1) / 3
    return a <= x < b or (third == 2 and x == hi)


def _fixed_design(out: Path) -> None:
    """E = 7 designed for each plant against E = 7 designed for Table II: the overshoot and
    settling time by thirds of the plant's Km and c0 (the design's errors), over the
    settled points of each population, and the change plant by plant (the points that
    settle in both)."""
    axes = [k.split(",")[0] for k in POP_RANDOM]
    names = ("pop-smc-e7", "pop-smc-e7-fixed")
    settled = [
        {tuple(r[a] for a in axes): r for r in _rows(out / name) if verdict(r).settles}
        for name in names
    ]
    both = sorted(set(settled[0]) & set(settled[1]))
    change = [
        settled[1][p]["settling_time_max_s"] - settled[0][p]["settling_time_max_s"] for p in both
    ]
    faster = sum(c < 0 for c in change)
    print(f"E = 7 fixed against redesigned, {len(both)} plants settled by both: settling time "
          f"change median {statistics.median(change):+.2f} s, {faster} faster")  # fmt: skip
    print()
    for key in ("plant.Km_deg_per_vs", "plant.c0_v"):
        joined = next(k for k in POP_RANDOM if k.split(",")[0] == key)
        lo, hi = POP_RANDOM[joined]
        i = axes.index(key)
        print(f"Overshoot / settling time median (points) by thirds of `{key}` [{lo:g}, {hi:g}]:")
        print()
        print(f"| design | low third | mid third | high third | ρ({key}, overshoot) |")
        print("|---|---|---|---|---|")

        for name, rows in zip(names, settled, strict=True):
            cells = []
            for third in range(3):
                here = [r for p, r in rows.items() if _in_third(p[i], lo, hi, third)]
                ovs = statistics.median(r["overshoot_pct"] for r in here)
                st = statistics.median(r["settling_time_max_s"] for r in here)
                cells.append(f"{ovs:.1f} % / {st:.2f} s ({len(here)})")
            rho = _spearman([p[i] for p in rows], [r["overshoot_pct"] for r in rows.values()])
            print(f"| {DESIGNS[name]} | " + " | ".join(cells) + f" | {_f(rho)} |")
        diffs = []
        for third in range(3):
            d = [settled[1][p]["overshoot_pct"] - settled[0][p]["overshoot_pct"] for p in both]
            d = [x for p, x in zip(both, d, strict=True) if _in_third(p[i], lo, hi, third)]
            diffs.append(f"{statistics.median(d):+.1f}")
        print(f"| fixed − redesigned, plant by plant (overshoot, median) | {' | '.join(diffs)} | |")
        print()


def _spearman(x: list[float], y: list[float]) -> float:
    """Spearman's ρ (no ties in a Latin hypercube's draws or in an overshoot)."""

    def ranks(v: list[float]) -> list[int]:
        order = sorted(range(len(v)), key=v.__getitem__)
        out = [0] * len(v)
        for rank, i in enumerate(order):
            out[i] = rank
        return out

    rx, ry = ranks(x), ranks(y)
    return statistics.correlation([float(r) for r in rx], [float(r) for r in ry])


def _recheck(out: Path, name: str, axes: list[str]) -> int:
    """The points of a population that "settled" (the verdict's band is about the final
    value y∞) yet failed a check: recorded again with ``trial record`` (the same plan and
    values) and analysed, to name the check and the set-point error."""
    plan, sets = POPULATIONS[name]
    rows = [r for r in _rows(out / name) if r["checks_failed"] and not r["limit_cycle"]]
    print(f"{DESIGNS[name]}: {len(rows)} points with a failed check and no limit cycle")
    off_setpoint = 0
    for r in rows:
        log = out / "recheck" / f"{r['point']}.mcap"
        log.parent.mkdir(exist_ok=True)
        values = [a for k in axes for a in ("--set", f"{k}={r[k]!r}")]
        if not log.exists():
            subprocess.run(["nice", "-n", "19", "trial", "record", "--plan", plan, *POP_SETS, *sets,
                            *values, "-o", str(log)], check=True, capture_output=True)  # fmt: skip
        report = log.with_suffix(".json")
        if not report.exists():
            cmd = ["nice", "-n", "19", "trial", "analyse", str(log), "--json", str(report)]
            subprocess.run(cmd, check=True, capture_output=True)
        d = json.loads(report.read_text())
        failed = [c["name"] for c in d["checks"] if c["status"] == "fail"]
        off = [s.get("setpoint_error_bar") for s in d["steps"]]
        what = ", ".join(f"{a.split('.')[1]} {r[a]:.3g}" for a in axes)
        print(f"  - {'; '.join(failed)}; SP − y∞ {' / '.join(_f(e, 3) for e in off)} bar: {what}")
        off_setpoint += any(s.get("on_setpoint") is False for s in d["steps"])
    print()
    return off_setpoint


def _amplitude(out: Path, axes: list[str]) -> None:
    """What sets the size of E = 30's limit cycle: Spearman's ρ over the population."""
    from scipy.stats import spearmanr

    rows = [r for r in _rows(out / "pop-smc-e30") if r["limit_cycle"]]
    amp = [r["limit_cycle_pp_bar"] for r in rows]
    freq = [r["limit_cycle_hz"] for r in rows]
    span = f"{min(amp):.3f}–{max(amp):.3f}"
    print(f"E = 30, {len(rows)} limit cycles: p-p median {statistics.median(amp):.3f} bar "
          f"(range {span}), {statistics.median(freq):.2f} Hz median")  # fmt: skip
    print()
    print("| key | ρ with the p-p amplitude | ρ with the frequency |")
    print("|---|---|---|")
    for a in axes:
        xs = [r[a] for r in rows]
        rho_a, rho_f = spearmanr(xs, amp).statistic, spearmanr(xs, freq).statistic
        print(f"| `{a}` | {rho_a:+.2f} | {rho_f:+.2f} |")
    print()


def _first_limit_cycle(rows: list[dict[str, Any]], xkey: str, x: float) -> float | None:
    es = [r["controller.E"] for r in rows if r[xkey] == x and verdict(r) is Verdict.LIMIT_CYCLE]
    return min(es) if es else None


def _smallest_settled(rows: list[dict[str, Any]], xkey: str, x: float) -> float | None:
    es = [r["controller.E"] for r in rows if r[xkey] == x and verdict(r).settles]
    return min(es) if es else None


def map_tables(out: Path) -> None:
    for model, (_keys, xkey, _spec, plants) in MAPS.items():
        maps = {p: json.loads((out / f"map-{p}-{model}.json").read_text()) for p in plants}
        rows = {p: _rows(out / f"map-{p}-{model}") for p in plants}
        print(f"**{model}** (x = `{xkey}`)")
        print()
        head = " | ".join(
            f"{p}: E stable from / largest stable / smallest unstable / first limit cycle"
            for p in plants
        )
        print(f"| x | dead time down / up [s] | π/(2·h_down) | {head} |")
        print("|---|---|---|" + "---|" * len(plants))
        for i, b in enumerate(maps["full"]["boundary"]):
            x = b["x"]
            sets = [f"plant.delay_model={model}", f"{xkey}={x!r}"]
            if model == "pure":
                sets.append(f"plant.delay_down_s={x!r}")
            down, up = dead_times_s(sets)
            cells = []
            for p in plants:
                bp = maps[p]["boundary"][i]
                cells.append(
                    f"{_f(_smallest_settled(rows[p], xkey, x))} / {_f(bp['y_max_stable'])} / "
                    f"{_f(bp['y_min_unstable'])} / {_f(_first_limit_cycle(rows[p], xkey, x))}"
                )
            print(f"| {x:.4g} | {down:.3f} / {up:.3f} | {math.pi / (2 * down):.2f} | "
                  + " | ".join(cells) + " |")  # fmt: skip
        print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--tables", action="store_true", help="only print the tables of OUT")
    ap.add_argument("--quick", action="store_true", help="a few points each (checks the script)")
    ns = ap.parse_args()
    if ns.quick:
        global POP_SAMPLES, E_GRID
        POP_SAMPLES, E_GRID = 6, "controller.E=4:100:3:log"
        for model, (keys, xkey, spec, plants) in MAPS.items():
            lo, hi, *log = spec.split(":")[:2] + spec.split(":")[3:]
            MAPS[model] = (keys, xkey, ":".join([lo, hi, "2", *log]), plants)
    ns.out.mkdir(parents=True, exist_ok=True)
    if not ns.tables:
        run(ns.out)
    population_tables(ns.out)
    map_tables(ns.out)


if __name__ == "__main__":
    main()
