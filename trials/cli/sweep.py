"""``trial sweep`` and ``trial stability``: a plan simulated over a grid into a sweep
store, and the stability map of one (``trials.campaign.sweep``, ``trials.campaign.stability``;
``docs/simulator.md``)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from trials.cli._common import SetOption
from trials.cli._plans import complete_plan
from trials.cli.campaign import _Bar
from trials.errors import OutputExistsError, TrialError
from trials.output import write_bytes

__all__ = ["stability", "sweep"]


def _validate(sweep: Any) -> None:
    """Build the first point's plan and simulator (no simulation): an unknown key or a
    bad value is one line and exit 2 before a store is made."""
    from recorder.sim import SimSource
    from trials.plans import plan_from_text

    first = next(sweep.points())
    plan = plan_from_text(first.plan_text, origin=first.plan_name, overrides=first.overrides)
    SimSource(plan)


def sweep(
    plan: Annotated[
        str,
        typer.Argument(
            metavar="PLAN", autocompletion=complete_plan, help="Bundled plan name or TOML file."
        ),
    ],
    store_dir: Annotated[Path, typer.Option("--store", metavar="DIR", help="The sweep store.")],
    grid: Annotated[
        list[str] | None,
        typer.Option(
            "--grid",
            metavar="KEY=SPEC",
            help="Swept key(s) and values: 1,2,5 | 1:30:59 | 0.05:0.4:8:log (repeat).",
        ),
    ] = None,
    random: Annotated[
        list[str] | None,
        typer.Option("--random", metavar="KEY=LOW:HIGH", help="Latin-hypercube key(s) (repeat)."),
    ] = None,
    samples: Annotated[int, typer.Option("--samples", help="Latin-hypercube samples.")] = 0,
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per point (seed, seed+1, …).")] = 1,
    set_: SetOption = None,
    keep_logs: Annotated[
        bool, typer.Option("--keep-logs", help="Also write each point's MCAP to STORE/logs/.")
    ] = False,
    stages: Annotated[
        str | None,
        typer.Option(
            "--stages",
            metavar="all|LIST",
            help="Analysis stages to run (default: those the verdicts need; all; or a list).",
        ),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Local worker processes (default: cores).")
    ] = None,
    dask: Annotated[
        str | None,
        typer.Option("--dask", metavar="ADDRESS", help="A dask scheduler (tcp://host:8786)."),
    ] = None,
    yes: Annotated[bool, typer.Option("--yes", help="Run a sweep over a million points.")] = False,
    flush_every: Annotated[int, typer.Option("--flush-every", hidden=True)] = 32,
) -> None:
    """Simulate PLAN at every point of a grid and analyse each in memory, into a store.

    One row per point in STORE/points.parquet: the swept keys, the seed, every headline
    metric, the verdicts, the status. Only the stages the verdicts need run (steps, pump,
    settling, limit_cycle, design): the other metrics are null unless --stages all (or a
    comma-separated list) asks for them. A point already in the store is not run again (an
    interrupted sweep resumes); a point that fails is a row with its error. Exit 0 when
    the sweep ran, 2 bad input, 3 the store could not be written or a worker died (what
    was done is kept), 130 interrupted by Ctrl-C, 143 by SIGTERM.
    """
    from pipeline.analyse import select_stages
    from trials.campaign import DaskEngine, Engine, LocalEngine, Store
    from trials.campaign._sweepwork import POINT_TASK
    from trials.campaign.grid import Sweep, check_size, parse_grid, parse_random
    from trials.campaign.sweep import kind_of, run_sweep
    from trials.cli._plans import resolve_plan

    if dask is not None and workers is not None:
        raise TrialError("give --workers or --dask, not both (dask workers are the cluster's)")
    if not grid and not random:
        raise TrialError("give at least one --grid KEY=SPEC or --random KEY=LOW:HIGH")
    base = resolve_plan(plan, set_ or [])
    spec = Sweep(
        plan_name=base.name,
        plan_text=base.to_toml(),
        seed=base.seed,
        grid=tuple(parse_grid(g) for g in grid or []),
        random=tuple(parse_random(r) for r in random or []),
        samples=samples,
        seeds=seeds,
    )
    check_size(spec, yes=yes)
    _validate(spec)
    chosen = None if stages is None else [n.strip() for n in stages.split(",")]
    if chosen is not None:  # an unknown stage is bad input before a store is made
        select_stages(chosen, origin=f"--stages {stages}")
    engine: Engine
    if dask is not None:
        engine = DaskEngine(dask, task=POINT_TASK)
    else:
        engine = LocalEngine(
            workers if workers is not None else (os.cpu_count() or 1), task=POINT_TASK
        )
    store = Store.open(store_dir, create=True, kind=kind_of(spec))
    with store.writing():
        try:
            if isinstance(engine, DaskEngine):
                engine.connect()
            kwargs: dict[str, Any] = {
                "keep_logs": keep_logs,
                "stages": chosen,
                "flush_every": flush_every,
            }
            if sys.stderr.isatty():
                with _Bar(f"sweep ({engine.describe()})", unit="points") as bar:
                    summary = run_sweep(spec, store, engine, progress=bar, **kwargs)
            else:
                summary = run_sweep(spec, store, engine, **kwargs)
        finally:
            engine.close()
    print(summary.line(store_dir), file=sys.stderr)
    if summary.interrupted:
        raise typer.Exit(128 + summary.stopped_by)  # 130 Ctrl-C, 143 SIGTERM


def stability(
    store_dir: Annotated[Path, typer.Argument(metavar="STORE", help="A sweep store.")],
    x: Annotated[str, typer.Option("--x", metavar="KEY", help="Swept key on the x axis.")],
    y: Annotated[str, typer.Option("--y", metavar="KEY", help="Swept key on the y axis.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The map (PNG).")],
    json_path: Annotated[
        Path | None, typer.Option("--json", metavar="FILE", help="Write the boundary as JSON.")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing outputs.")] = False,
) -> None:
    """Draw the stability map of a sweep store and find its boundary per x.

    Each point is stable, a limit cycle or not settled (error points are grey); over
    them the curves y = π/(2x) (Theorem 2), y = 1/x (Theorem 1) and x·y = 3/2 (a
    time-varying delay). The boundary per x of the grid (largest stable y, smallest
    unstable y: the grid step is its uncertainty) is printed, and written with --json.
    """
    from trials.campaign.render import boundary_table
    from trials.campaign.stability import stability_map
    from trials.campaign.stability_plot import draw_map
    from trials.campaign.sweep import open_sweep_store

    for path in (output, json_path):
        if path is not None and path.exists() and not force:
            raise OutputExistsError(f"{path}: exists; give --force to overwrite it")
    result = stability_map(open_sweep_store(store_dir), x=x, y=y)
    draw_map(result, output)
    if json_path is not None:
        _write_text(json_path, json.dumps(result.boundary_dict(), indent=2) + "\n")
    from rich.console import Console

    Console(soft_wrap=False, width=160).print(boundary_table(result))
    print(f"stability: {len(result.points)} points; map {output}", file=sys.stderr)


def _write_text(path: Path, text: str) -> None:
    # Over a file there: the callers checked --force first.
    write_bytes(path, text.encode("utf-8"), force=True)
