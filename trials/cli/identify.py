"""``trial identify``: the reduced plant (Km, dead zone, dead times, eq 20) from an
open-loop pulse log, written as ``plant.toml`` (see :mod:`pipeline.identify`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from trials.cli._common import ForceOption, check_outputs
from trials.errors import TrialError

__all__ = ["identify"]


def identify(
    log: Annotated[
        Path, typer.Argument(help="An open-loop pulse log (record the plan 'identify').")
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="The plant file to write.")],
    force: ForceOption = False,
) -> None:
    """Identify the reduced plant from open-loop pulses and write it as a plan's [plant].

    Km and the dead zone c0 / c1 (eqs 16, 17), the dead time per direction as a function
    of the voltage, eq 20 where the log has a valve angle, each with its uncertainty, and
    the fit of the model's prediction of the logged pressure. Use the file with
    `trial analyse LOG --plant FILE`. Exit 0 identified, 2 bad input.
    """
    from pipeline.identify import identify as identify_plant
    from pipeline.loader import load
    from pipeline.plant_file import plant_toml

    check_outputs([output], inputs=[log], force=force)
    plant = identify_plant(load(log))
    try:
        output.write_text(plant_toml(plant), encoding="utf-8")
    except OSError as exc:
        raise TrialError(f"{output}: cannot write the plant file ({exc.strerror})") from None
    sd = plant.uncertainty_table()
    print(
        f"Km = {plant.Km_deg_per_vs:.4g} ± {sd['Km_deg_per_vs']:.2g} °/(V·s), "
        f"c0 = {plant.c0_v:.4g} ± {sd['c0_v']:.2g} V, "
        f"c1 in [{plant.c1_v:.3g}, {plant.c1_upper_v:.3g}] V"
    )
    print(
        f"dead time up {plant.delay_up_s:.3f} s, down {plant.delay_down_s:.3f} s "
        f"(the slowest of each direction); pressure fit {plant.pressure_fit_pct:.1f} %"
    )
    for check in plant.checks():
        print(f"{check.status.value}: {check.name}: {check.detail}")
    print(f"wrote {output}")
