"""The campaign page (a ``trial batch`` store) and the sweep page (a ``trial sweep`` store).

Drawn from the plain records of :mod:`pipeline.html._campaign_model` into the same
self-contained document as the trial page (:func:`pipeline.html._page._document`: BokehJS
and every byte of data inline, no request to any host). A trend's points share one
column source across its plots, so 5,000 runs are in the page once, not once a plot.
"""

from __future__ import annotations

import math
from typing import Any, Final
from urllib.parse import quote

import numpy as np
from bokeh.models import ColumnDataSource, HoverTool, LinearColorMapper, Range1d
from bokeh.models.annotations import ColorBar
from bokeh.palettes import Category10_10, OrRd9, Viridis256
from bokeh.transform import factor_cmap

from pipeline.html._campaign_model import CampaignPage, Scatter, SweepMap, SweepPage
from pipeline.html._page import _document, _e, _plot, _table
from pipeline.html._plots import Binder, page_figure

__all__ = ["campaign_html", "sweep_html"]

_TOOLS: Final = "pan,wheel_zoom,box_zoom,reset,save"
_GRID: Final = (
    "<style>.trends { display: grid; grid-template-columns: repeat(auto-fill, "
    "minmax(360px, 1fr)); gap: .4em 1em; } .trends .plot { margin: 0; }</style>\n"
)
#: (marker, colour, legend) per verdict; stable and limit-cycle points are coloured by
#: their settling time and amplitude instead.
_VERDICTS: Final = {
    "stable": ("circle", "#1a7f37", "stable (colour: settling time, s)"),
    "off_setpoint": ("diamond", "#9a6700", "settled off a set point"),
    "limit_cycle": ("x", "#cf222e", "limit cycle (colour: amplitude, bar p-p)"),
    "not_settled": ("triangle", "#8250df", "not settled"),
    "error": ("square", "#999999", "error"),
}


def _figure(title: str, x_label: str, y_label: str, **kw: Any) -> Any:
    kw.setdefault("height", 300)
    return page_figure(title, x_label, y_label, tools=_TOOLS, active_scroll="wheel_zoom", **kw)


def _trend_figures(scatter: Scatter, prefix: str) -> dict[str, Any]:
    data: dict[str, Any] = {**scatter.columns, **scatter.text}
    source = ColumnDataSource(data, name=f"{prefix}_source")
    factors = sorted(set(scatter.text[scatter.colour_by]))
    palette = [Category10_10[i % len(Category10_10)] for i in range(len(factors))]
    colour = factor_cmap(scatter.colour_by, palette=palette, factors=factors)
    out: dict[str, Any] = {}
    for metric in scatter.metrics:
        for x in scatter.xs:
            if not np.isfinite(scatter.columns[x.key]).any():
                continue  # no run has this x (a PID has no E): no empty plot
            p = _figure(
                f"{metric.label} against {x.label}",
                x.label,
                metric.label,
                x_axis_type="datetime" if x.is_date else "linear",
            )
            dot = p.scatter(
                x.key,
                metric.key,
                source=source,
                color=colour,
                legend_field=scatter.colour_by,
                size=6,
                alpha=0.7,
            )
            field = f"@{{{x.key}}}"
            x_fmt = field + ("{%F %T}" if x.is_date else "{0.[000]}")
            p.add_tools(
                HoverTool(
                    renderers=[dot],
                    tooltips=[
                        ("run", "@path"),
                        (scatter.colour_by, f"@{{{scatter.colour_by}}}"),
                        (x.label, x_fmt),
                        (metric.label, f"@{{{metric.key}}}" + "{0.[0000]}"),
                    ],
                    formatters={field: "datetime"} if x.is_date else {},
                )
            )
            p.legend.location = "top_right"
            p.legend.label_text_font_size = "8pt"
            out[f"{prefix}-{metric.key}-{x.key}"] = p
    return out


def _padded(values: np.ndarray) -> Range1d:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return Range1d(start=0.0, end=1.0)
    lo, hi = float(finite.min()), float(finite.max())
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi) * 0.05, 1e-3)
    return Range1d(start=lo - pad, end=hi + pad)


def _map_figure(m: SweepMap, name: str) -> Any:
    one_dim = m.y_key == "settling_time_s"
    title = (
        f"{m.y_key} against {m.x_key}: {len(m.verdict)} points"
        if one_dim
        else f"stability map: {len(m.verdict)} points"
    )
    p = _figure(title, m.x_key, m.y_key, height=520)
    # padded ranges of the points alone: the bound curves go to infinity at h = 0
    p.x_range, p.y_range = _padded(m.x), _padded(m.y)
    verdicts = np.asarray(m.verdict, dtype=object)
    for kind, (marker, colour, legend) in _VERDICTS.items():
        idx = np.flatnonzero(verdicts == kind)
        if not idx.size:
            continue
        src = ColumnDataSource(
            {
                "x": m.x[idx],
                "y": m.y[idx],
                "settling_time_s": m.settling_time_s[idx],
                "limit_cycle_pp_bar": m.limit_cycle_pp_bar[idx],
                "verdict": [kind] * idx.size,
                "label": [m.label[i] for i in idx],
            },
            name=f"{name}_{kind}",
        )
        fill: Any = colour
        column = {"stable": "settling_time_s", "limit_cycle": "limit_cycle_pp_bar"}.get(kind)
        if column is not None and np.isfinite(src.data[column]).any():
            values = np.asarray(src.data[column], dtype=float)
            values = values[np.isfinite(values)]
            palette = Viridis256 if kind == "stable" else tuple(reversed(OrRd9))
            span = _padded(values)
            low, high = float(values.min()), float(values.max())
            if high - low < 1e-6 * max(abs(high), 1.0):  # one value: a readable scale
                low, high = float(span.start), float(span.end)  # type: ignore[arg-type]
            mapper = LinearColorMapper(palette=palette, low=low, high=high, nan_color=colour)
            fill = {"field": column, "transform": mapper}
            bar_title = "settling time (s)" if kind == "stable" else "limit cycle (bar p-p)"
            p.add_layout(ColorBar(color_mapper=mapper, title=bar_title, width=10), "right")
        dots = p.scatter(
            "x",
            "y",
            source=src,
            marker=marker,
            size=10 if kind == "limit_cycle" else 8,
            fill_color=fill,
            line_color=fill if kind == "limit_cycle" else "#333333",
            line_width=2 if kind == "limit_cycle" else 0.5,
            legend_label=legend,
        )
        p.add_tools(
            HoverTool(
                renderers=[dots],
                tooltips=[
                    (m.x_key, "@x{0.[0000]}"),
                    (m.y_key, "@y{0.[0000]}"),
                    ("verdict", "@verdict"),
                    ("settling time", "@settling_time_s{0.000} s"),
                    ("limit cycle", "@limit_cycle_pp_bar{0.000} bar p-p"),
                    ("point", "@label"),
                ],
            )
        )
    xs = m.x[np.isfinite(m.x)]
    if m.bounds and xs.size and float(xs.min()) > 0:
        h = np.linspace(float(xs.min()), float(xs.max()), 200)
        p.line(h, math.pi / (2 * h), color="black", legend_label="E = π/(2h) (Theorem 2)")
        p.line(h, 1 / h, color="black", line_dash="dashed", legend_label="E = 1/h (Theorem 1)")
        p.line(h, 1.5 / h, color="black", line_dash="dotted", legend_label="E·h = 3/2")
    p.legend.location = "top_right"
    p.legend.label_text_font_size = "8pt"
    p.legend.click_policy = "hide"
    return p


def _link(path: str, href: str | None) -> str:
    if href is None:
        return _e(path)
    return f'<a href="{_e(quote(href))}">{_e(path)}</a>'


def _errors(rows: Any) -> str:
    if not rows:
        return '<p class="note">none</p>\n'
    return _table([(_e(r.path), _e(r.message)) for r in rows], ("run", "error"))


def campaign_html(page: CampaignPage) -> str:
    """The standalone page of a campaign store."""
    models: dict[str, Any] = {}
    for i, trend in enumerate(page.trends):
        models.update(_trend_figures(trend, f"trend{i}"))
    passed = sum(g.checks[0] for g in page.groups)
    warned = sum(g.checks[1] for g in page.groups)
    failed = sum(g.checks[2] for g in page.groups)
    body: list[Any] = [
        _GRID,
        f"<h1>{_e(page.title)}</h1>\n",
        _table([("store", _e(page.store)), ("runs", str(page.runs)), ("errors", str(page.errors))]),
        f'<p class="verdict"><span class="pass">{passed} checks passed</span>'
        f'<span class="warn">{warned} warned</span><span class="fail">{failed} failed</span>'
        f'<span class="{"fail" if page.errors else "skip"}">{page.errors} runs with errors'
        "</span></p>\n",
        '<h2 id="groups">Groups</h2>\n',
        '<p class="note">Each metric: median / 90th percentile over the runs of the group '
        "that have it; checks summed over its runs.</p>\n",
        _table(
            [
                (
                    *(_e(k) for k in g.key),
                    str(g.runs),
                    str(g.errors),
                    *(f"{_e(med)} / {_e(p90)}" for med, p90 in g.metrics),
                    f'<span class="pass">{g.checks[0]}</span> / '
                    f'<span class="warn">{g.checks[1]}</span> / '
                    f'<span class="fail">{g.checks[2]}</span>',
                )
                for g in page.groups
            ],
            (*page.group_by, "runs", "errors", *page.metric_names, "checks ✔ / ! / ✘"),
        ),
        '<h2 id="outliers">Outliers</h2>\n',
        f'<p class="note">{_e(page.outlier_rule)} {_e(page.report_rule)}</p>\n',
        _table(
            [
                (
                    _e(o.group),
                    _e(o.metric),
                    _e(o.value),
                    _e(o.group_median),
                    f"{o.robust_z:+.1f}",
                    _link(o.path, o.href),
                )
                for o in page.outliers
            ],
            ("group", "metric", "value", "group median", "z", "run"),
        )
        if page.outliers
        else '<p class="note">no outliers</p>\n',
        '<h2 id="errors">Runs with errors</h2>\n',
        _errors(page.error_rows),
    ]
    for i, trend in enumerate(page.trends):
        body.append(f'<h2 id="trend{i}">{_e(trend.title)}</h2>\n')
        if trend.note:
            body.append(f'<p class="note">{_e(trend.note)}</p>\n')
        prefix = f"trend{i}-"
        body.append(
            lambda d, prefix=prefix: (
                '<div class="trends">'
                + "".join(_plot(d, k) for k in d if k.startswith(prefix))
                + "</div>\n"
            )
        )
    return _document(page.title, body, models, Binder())


def sweep_html(page: SweepPage) -> str:
    """The standalone page of a sweep store."""
    models = {f"map{i}": _map_figure(m, f"map{i}") for i, m in enumerate(page.maps)}
    body: list[Any] = [
        f"<h1>{_e(page.title)}</h1>\n",
        _table([("store", _e(page.store)), ("plan", _e(page.plan)), ("points", str(page.points))]),
        '<h2 id="points">Points</h2>\n',
        _table([(_e(k), _e(t), _e(v)) for k, t, v in page.axes], ("swept key", "type", "values")),
        _table([(_e(v), str(n)) for v, n in page.counts], ("verdict", "points")),
        _table(
            [tuple(_e(c) for c in row) for row in page.metrics],
            ("metric", "points", "median", "p90"),
        ),
    ]
    if page.note:
        body.append(f'<p class="note">{_e(page.note)}</p>\n')
    for i, m in enumerate(page.maps):
        what = "Verdicts" if m.y_key == "settling_time_s" else "Stability"  # one key: no map
        body.append(f'<h2 id="map{i}">{what}: {_e(m.y_key)} against {_e(m.x_key)}</h2>\n')
        body.append(
            '<p class="note">Stable: every step settled within the 2 % band and no limit '
            "cycle; limit cycle: the limit-cycle stage found a sustained oscillation; not "
            "settled: no limit cycle, but a step still outside the band at the end.</p>\n"
        )
        body.append(lambda d, key=f"map{i}": _plot(d, key))
        if m.boundary:
            body.append(
                _table(
                    [tuple(_e(c) for c in row) for row in m.boundary],
                    (m.x_key, f"{m.y_key} max stable", f"{m.y_key} min unstable", "π/(2x)"),
                )
            )
    body += ['<h2 id="errors">Points with errors</h2>\n', _errors(page.error_rows)]
    return _document(page.title, body, models, Binder())
