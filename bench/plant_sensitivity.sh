#!/usr/bin/env bash
# The sensitivity of the paper's two designs (E = 7: paper-fig2, E = 30: paper-fig3) to
# the plant choices the paper does not pin down (docs/simulator.md, "How much the default
# plant decides"). Records each variant with `trial record` and analyses it with
# `trial analyse --json`, then prints one row per run. Run from the repository root:
#   bash bench/plant_sensitivity.sh [OUT_DIR]     (about 32 short runs, a few minutes)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-$(mktemp -d)}
mkdir -p "$out"
slow="plant.motor_inductance_h=2e-3 plant.inertia_kg_m2=1.0"   # the prototype's motor
declare -A variant=(
  [default]=""
  [slow-motor]="$slow"
  [compliance]="plant.delay_model=compliance"
  [pure]="plant.delay_model=pure"
  [pure-paper]="plant.delay_model=pure plant.delay_up_s=0.15 plant.delay_down_s=0.23"
  [acc-0.12L]="plant.accumulator_gas_l=0.12"
  [slow-motor-compliance]="$slow plant.delay_model=compliance"
  [none]="plant.delay_model=none"
)
for name in default slow-motor compliance pure pure-paper acc-0.12L slow-motor-compliance none; do
  # `none` reads no direction hysteresis (trial record refuses the key there): one run
  hysts="0.01 0"; [[ $name == none ]] && hysts=default
  for hyst in $hysts; do
    for plan in paper-fig2 paper-fig3; do
      log="$out/$plan-$name-h$hyst.mcap"
      sets=()
      hset=plant.direction_hysteresis_deg=$hyst; [[ $hyst == default ]] && hset=
      for s in ${variant[$name]} $hset; do sets+=(--set "$s"); done
      trial record --plan "$plan" "${sets[@]}" -o "$log" --force >/dev/null 2>&1
      trial analyse "$log" --json "${log%.mcap}.json" --force >/dev/null 2>&1
    done
  done
done
python - "$out" <<'PY'
import json, sys
from pathlib import Path

def fmt(x, p=2):
    return "-" if x is None else f"{x:.{p}f}"

def row(path: Path) -> str:
    d = json.loads(path.read_text())
    plant = d["log"]["plant"]
    given = {k: v for k, v in plant["plan_plant"].items() if k != "delay_model"}
    what = plant["delay_model"] + "".join(f" {k}={v:g}" for k, v in given.items())
    steps = d["steps"]
    err = [None if s.get("final_bar") is None else abs(s["to_bar"] - s["final_bar"]) for s in steps]
    settle = [s.get("settling_time_s") for s in steps]
    osh = [s.get("overshoot_pct") for s in steps]
    lc = d["limit_cycle"]
    return (
        f"{d['metadata']['plan']:11s} {d['metadata']['E']:>3s} {what:70s} "
        f"{' / '.join(fmt(e, 3) for e in err):>13s} {' / '.join(fmt(s) for s in settle):>12s} "
        f"{' / '.join(fmt(o, 0) for o in osh):>9s} "
        f"{fmt(lc['amplitude_pp_bar'], 3):>6s} {fmt(lc['frequency_hz']):>5s}"
    )

print(f"{'plan':11s} {'E':>3s} {'delay model, plan [plant] keys':70s} "
      f"{'|SP-y_end| bar':>13s} {'settling s':>12s} {'osh %':>9s} {'LC pp':>6s} {'LC Hz':>5s}")
for p in sorted(Path(sys.argv[1]).glob("*.json")):
    print(row(p))
PY
