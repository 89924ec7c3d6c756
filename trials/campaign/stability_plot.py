"""The stability map as a PNG (matplotlib, the Agg canvas: no display, no pyplot state).

It draws what :func:`trials.campaign.stability.stability_map` found and computes nothing
else but the three bound curves over the map's x range when x is the delay h (s) and y
the gain E (1/s) (``StabilityMap.bounds``): E = π/(2h) (Theorem 2, constant delay),
E = 1/h (Theorem 1, conservative) and E·h = 3/2 (the classical bound for a time-varying
delay).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trials.campaign.stability import StabilityMap, Verdict
from trials.output import replacing

__all__ = ["draw_map", "map_figure"]

#: (marker, colour map or colour, label) per verdict.
_STYLE = {
    Verdict.STABLE: ("o", "viridis", "stable (colour: settling time, s)"),
    Verdict.OFF_SETPOINT: ("D", "tab:olive", "settled off a set point"),
    Verdict.LIMIT_CYCLE: ("X", "autumn_r", "limit cycle (colour: amplitude, bar p-p)"),
    Verdict.NOT_SETTLED: ("^", "tab:purple", "not settled"),
    Verdict.ERROR: ("s", "0.6", "error"),
}


def draw_map(result: StabilityMap, path: Path) -> None:
    """Write the map of ``result`` to ``path`` (PNG), over a file there, whole or not at
    all (:func:`trials.output.replacing`); :class:`OutputWriteError` if it cannot be."""
    fig = map_figure(result)
    with replacing(path, force=True) as tmp:
        fig.savefig(tmp, format="png")


def map_figure(result: StabilityMap) -> Any:
    """The map of ``result`` as a matplotlib Figure (on the Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for kind, (marker, colour, label) in _STYLE.items():
        pts = [p for p in result.points if p.verdict is kind]
        if not pts:
            continue
        xs = np.array([p.x for p in pts])
        ys = np.array([p.y for p in pts])
        if kind in (Verdict.STABLE, Verdict.LIMIT_CYCLE):
            raw = [
                p.settling_time_s if kind is Verdict.STABLE else p.limit_cycle_pp_bar for p in pts
            ]
            values = np.array([np.nan if v is None else v for v in raw], dtype=float)
            art = ax.scatter(xs, ys, c=values, cmap=colour, marker=marker, s=36, label=label)
            fig.colorbar(art, ax=ax, label=label.split("colour: ")[1].rstrip(")"), pad=0.01)
        else:
            ax.scatter(xs, ys, color=colour, marker=marker, s=36, label=label)
    xs_all = np.array([p.x for p in result.points])
    lo, hi = float(xs_all.min()), float(xs_all.max())
    if result.bounds and lo > 0:
        h = np.linspace(lo, hi, 200)
        ax.plot(h, np.pi / (2 * h), "k-", label="E = π/(2h)  (Theorem 2)")
        ax.plot(h, 1 / h, "k--", label="E = 1/h  (Theorem 1)")
        ax.plot(h, 1.5 / h, "k:", label="E·h = 3/2  (time-varying delay)")
    ys_all = [p.y for p in result.points]
    ax.set_ylim(min(ys_all) * 0.95, max(ys_all) * 1.05)
    ax.set_xlabel(result.x)
    ax.set_ylabel(result.y)
    ax.set_title(f"stability map: {len(result.points)} points")
    ax.legend(loc="upper right", fontsize="small")
    fig.tight_layout()
    return fig
