"""``plant.toml``: an identified plant as a plan's ``[plant]`` table, and read back.

Written by ``trial identify``; its ``[plant]`` table holds only keys of a plan's
``[plant]`` table (``model = "reduced"``, ``delay_model = "pure"``, ``Km_deg_per_vs``,
``c0_v``, ``c1_v``, ``delay_up_s``, ``delay_down_s`` and, where identified, eq 20's
``alpha_sqrt_pa``, ``beta_sqrt_pa_deg``, ``gamma_deg``), so it can be pasted into a plan
(or given as ``--set plant.KEY=VALUE``) and the identified plant simulated over the log it
came from. Beside it: ``[uncertainty]`` (1σ of each key), ``[fit]`` (the prediction's
fit in %), ``[dead_time.DIRECTION_KIND]`` (h = d0 + d1/(|u| − c0)) and ``[identified]``
(the log, h_max, the bounds on c1, notes). ``trial analyse --plant`` reads the dead
times back for the design check (:func:`read_plant_delay`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.identify import IdentifiedPlant
from pipeline.stages.design import PlantDelay
from trials.errors import PlanError

__all__ = ["plant_toml", "read_plant_delay"]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            return '"nan"' if math.isnan(v) else '"inf"'
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    text = str(v).replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
    return f'"{text}"'


def _table(name: str, rows: Mapping[str, Any]) -> list[str]:
    out = [f"\n[{name}]"]
    out += [f"{k} = {_value(v)}" for k, v in rows.items() if v is not None]
    return out


def plant_toml(plant: IdentifiedPlant) -> str:
    """The text of ``plant.toml`` for ``plant``."""
    lines = [
        f"# The reduced plant identified by `trial identify` from {plant.source}.",
        "# [plant] is a plan's [plant] table: paste it into a plan to simulate this plant.",
    ]
    lines += _table("plant", plant.plant_table())
    lines += _table("uncertainty", plant.uncertainty_table())
    lines += _table(
        "fit",
        {"pressure_fit_pct": plant.pressure_fit_pct, "angle_fit_pct": plant.angle_fit_pct},
    )
    for d in plant.dead_times:
        lines += _table(
            f"dead_time.{d.direction}_{d.kind}",
            {
                "pulses": d.pulses,
                "voltages_v": list(d.voltages_v),
                "d0_s": d.d0_s,
                "d0_sd_s": d.d0_sd_s,
                "d1_vs": d.d1_vs,
                "d1_sd_vs": d.d1_sd_vs,
                "rms_s": d.rms_s,
                "max_s": d.max_s,
            },
        )
    lines += _table(
        "identified",
        {
            "log": plant.source,
            "h_max_s": plant.h_max_s,
            "c1_lower_v": plant.c1_v,
            "c1_upper_v": plant.c1_upper_v,
            "eq20": plant.eq20.reason or f"from {plant.eq20.rests} settled rests",
            "notes": list(plant.notes),
        },
    )
    return "\n".join(lines) + "\n"


def read_plant_delay(path: Path) -> PlantDelay:
    """The dead times of a ``plant.toml`` (its ``[plant]`` ``delay_up_s``,
    ``delay_down_s``); :class:`PlanError` on a missing, malformed or incomplete file."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PlanError(f"{path}: cannot read the plant file ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PlanError(f"{path}: not a TOML file ({exc})") from None
    table = doc.get("plant")
    if not isinstance(table, dict):
        raise PlanError(f"{path}: no [plant] table (write one with trial identify)")
    delays: list[float] = []
    for key in ("delay_up_s", "delay_down_s"):
        v = table.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise PlanError(f"{path}: plant.{key} must be a number ≥ 0 s, got {v!r}")
        delays.append(float(v))
    return PlantDelay(delays[0], delays[1], f"identified: {path.name}")
