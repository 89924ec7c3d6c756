"""``trial robustness``: a sweep store over a population of plants summarised
(``trials.campaign.robustness``; ``docs/simulator.md``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from trials.errors import OutputExistsError

__all__ = ["robustness"]


def _num(value: float | None, fmt: str = ".3g") -> str:
    return "null" if value is None else format(value, fmt)


def robustness(
    store_dir: Annotated[Path, typer.Argument(metavar="STORE", help="A sweep store.")],
    json_path: Annotated[
        Path | None, typer.Option("--json", metavar="FILE", help="Write the summary as JSON.")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --json.")] = False,
) -> None:
    """Summarise a sweep over random plants: the fraction that settles, the settling time
    and overshoot (median, p90) of those that do, and each swept key's Spearman rank
    correlation with settling (which parameters drive failure), ranked."""
    from trials.campaign.robustness import robustness as summarise
    from trials.campaign.sweep import open_sweep_store
    from trials.cli.sweep import _write_text

    if json_path is not None and json_path.exists() and not force:
        raise OutputExistsError(f"{json_path}: exists; give --force to overwrite it")
    r = summarise(open_sweep_store(store_dir))
    ran = r.points - r.errors
    print(
        f"points {r.points} (errors {r.errors}); settled {r.settled}/{ran} = "
        f"{_num(r.fraction_settled, '.1%')} (of which off a set point {r.off_setpoint}); "
        f"limit cycles {r.limit_cycles}"
    )
    for name, d in (("settling_time_s", r.settling_time_s), ("overshoot_pct", r.overshoot_pct)):
        print(f"{name}: median {_num(d.median)}, p90 {_num(d.p90)} (of {d.count})")
    print(f"{'key':<28} {'rho(settled)':>13} {'rho(settling_time)':>19}")
    for s in r.sensitivity:
        print(
            f"{s.key:<28} {_num(s.rho_settled, '+.2f'):>13} {_num(s.rho_settling_time, '+.2f'):>19}"
        )
    if json_path is not None:
        _write_text(json_path, json.dumps(r.to_dict(), indent=2) + "\n")
    print(f"robustness: {r.points} points of {store_dir}", file=sys.stderr)
