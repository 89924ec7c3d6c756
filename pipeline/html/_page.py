"""The HTML around the figures: header, verdicts, checks, sections, and the inline scripts.

BokehJS, the styles, the zoom script and every byte of data are inline
(``bokeh.resources`` in inline mode, core and GL only: no widgets are used), so the page
makes no request to any host when it is opened.
"""

from __future__ import annotations

import dataclasses
import html
import json
from collections import Counter
from collections.abc import Sequence
from importlib import resources
from typing import Any, Final

from bokeh.document import Document
from bokeh.embed import components
from bokeh.resources import Resources

from pipeline.html._model import DOCS, ComparePage, TrialPage
from pipeline.html._plots import Binder, compare_figures, trial_figures
from pipeline.stages._check import Status

__all__ = ["compare_html", "trial_html"]

_MARKS: Final = {
    Status.PASS: ("✔ pass", "pass"),
    Status.WARN: ("! warn", "warn"),
    Status.FAIL: ("✘ fail", "fail"),
    Status.SKIP: ("– skip", "skip"),
}

_CSS: Final = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; margin-bottom: .2em; } h2 { margin-top: 1.6em; border-bottom: 1px solid
#ddd; } table { border-collapse: collapse; margin: .5em 0; } td, th { padding: .2em .7em;
text-align: left; vertical-align: top; border-bottom: 1px solid #eee; }
.pass { color: #1a7f37; } .warn { color: #9a6700; } .fail { color: #cf222e; font-weight: bold; }
.skip { color: #777; } .verdict span { margin-right: 1.2em; font-size: 1.15em; }
.def { color: #666; font-size: .9em; } .note { color: #444; margin: .3em 0 .6em; }
.plot { margin: .6em 0 1.2em; } .warnings { color: #9a6700; }
@media print { body { max-width: none; margin: 0; font-size: 11px; }
  .plot, table, h2 { break-inside: avoid; } .bk-toolbar { display: none !important; } }
"""


def _e(text: Any) -> str:
    return html.escape(str(text))


def _head(title: str) -> str:
    bokeh = Resources(mode="inline", components=["bokeh", "bokeh-gl"])
    zoom = resources.files("pipeline.html").joinpath("_zoom.js").read_text(encoding="utf-8")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_e(title)}</title>\n<style>{_CSS}</style>\n"
        f"{bokeh.render_js()}\n{bokeh.render_css()}\n<script>{zoom}</script>\n</head>\n"
    )


def _json_script(element_id: str, value: Any) -> str:
    # "</" cannot end the element early once escaped (JSON allows the \/ escape)
    text = json.dumps(value, separators=(",", ":")).replace("</", "<\\/")
    return f'<script type="application/json" id="{element_id}">{text}</script>\n'


def _plot(divs: dict[str, str], key: str) -> str:
    return f'<div class="plot" id="plot-{key}">{divs[key]}</div>\n' if key in divs else ""


def _document(title: str, body: list[str], models: dict[str, Any], binder: Binder) -> str:
    script, divs = "", dict[str, str]()
    if models:
        doc = Document()
        with doc.models.freeze():  # one walk of the model graph, not one per figure
            for model in models.values():
                doc.add_root(model)
        script, divs = components(models)
    text = "".join(part(divs) if callable(part) else part for part in body)
    packed = {k: dataclasses.asdict(v) for k, v in binder.packed.items()}
    return (
        _head(title)
        + "<body>\n"
        + text
        + _json_script("trial-packed", packed)
        + _json_script("trial-bindings", binder.bindings)
        + script
        + "\n</body>\n</html>\n"
    )


def _table(rows: Sequence[tuple[str, ...]], head: tuple[str, ...] = ()) -> str:
    out = ["<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>")
    out += ["<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows]
    return "\n".join([*out, "</table>\n"])


def trial_html(page: TrialPage) -> str:
    """The standalone page of one trial."""
    binder = Binder()
    figures = trial_figures(page, binder)
    counts = Counter(c.status for c in page.checks)
    verdict = "".join(
        f'<span class="{_MARKS[s][1]}">{counts.get(s, 0)} {s.value}</span>' for s in Status
    )
    body: list[Any] = [
        f"<h1>{_e(page.title)}</h1>\n",
        _table([(_e(k), _e(v)) for k, v in page.identity]),
        f'<p class="verdict">{verdict}</p>\n',
    ]
    if page.warnings:
        body.append("".join(f'<p class="warnings">warning: {_e(w)}</p>\n' for w in page.warnings))
    body.append("<h2>Checks</h2>\n")
    body.append(
        _table(
            [
                (
                    f'<span class="{_MARKS[c.status][1]}">{_MARKS[c.status][0]}</span>',
                    _e(c.name),
                    _e(c.detail),
                )
                for c in page.checks
            ],
            ("status", "check", "detail"),
        )
    )
    body.append("<h2>Pressure and set point</h2>\n")
    body.append(
        '<p class="note">Green bands: the settling band of each step; diamonds: reaction, end '
        "of rise (90 %) and settled; shaded red: a sustained limit cycle. Zoom in (wheel, box) "
        "for every sample.</p>\n"
    )
    body.append(lambda d: _plot(d, "pressure"))
    by_key = {s.key: s for s in page.sections}
    for section in page.sections:
        body.append(_section(section))
        if section.key == "settling":
            body.append(lambda d: "".join(_plot(d, k) for k in d if k.startswith("step")))
        elif section.key == "delay":
            body.append(lambda d: _plot(d, "angle"))
        elif section.key == "pump":
            body.append(lambda d: _plot(d, "spectrum") + _plot(d, "spectrogram"))
        elif section.key == "chattering":
            body.append(lambda d: "".join(_plot(d, k) for k in d if k.startswith("voltage")))
        elif section.key == "design":
            body.append(lambda d: _plot(d, "design"))
    if "chattering" not in by_key:
        body.append(lambda d: "".join(_plot(d, k) for k in d if k.startswith("voltage")))
    return _document(page.title, body, figures, binder)


def _section(section: Any) -> str:
    link = (
        f' <a class="def" href="{DOCS}#{section.anchor}">definitions</a>' if section.anchor else ""
    )
    rows = [
        (_e(m.label), _e(m.value), f'<span class="def">{_e(m.definition)}</span>')
        for m in section.metrics
    ]
    note = f'<p class="note">{_e(section.note)}</p>\n' if section.note else ""
    return f'<h2 id="{_e(section.key)}">{_e(section.title)}{link}</h2>\n{note}{_table(rows)}'


def compare_html(page: ComparePage) -> str:
    """The standalone page comparing several trials."""
    figures = compare_figures(page)
    title = "Trial comparison: " + ", ".join(page.names)
    body: list[Any] = [f"<h1>{_e(title)}</h1>\n", "<h2>Steps, overlaid from each onset</h2>\n"]
    body.append(lambda d: "".join(_plot(d, k) for k in d))
    body.append("<h2>Metrics</h2>\n")
    body.append(
        _table(
            [(_e(label), *(_e(v) for v in values)) for label, values in page.rows],
            ("metric", *page.names),
        )
    )
    return _document(title, body, figures, Binder())
