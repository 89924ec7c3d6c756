"""The HTML reports as a person meets them: opened in a real headless Chromium (Debian's
package), offline. Each page loads with no console error and no request to any host, its
pressure trace is drawn, a 0.5 s zoom shows every sample (the 23 Hz pump ripple), and it
prints to PDF. Skipped, saying why, only when there is no Chromium."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.support.chromium import CHROMIUM, Browser
from tests.support.paths import SAMPLES
from trials.cli import app

pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium on PATH (apt install chromium)"
)


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The report of a 30 s sample log and the comparison of two, rendered once."""
    from typer.testing import CliRunner

    d = tmp_path_factory.mktemp("html")
    runner = CliRunner()
    one = d / "fig2.html"
    res = runner.invoke(app, ["report", str(SAMPLES / "paper-fig2.mcap"), "-o", str(one)])
    assert res.exit_code == 0, res.output
    both = d / "compare.html"
    res = runner.invoke(
        app,
        ["compare", str(SAMPLES / "paper-fig2.mcap"), str(SAMPLES / "paper-fig4.mcap"),
         "--html", str(both)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return {"trial": one, "compare": both}


@pytest.mark.parametrize("name", ["trial", "compare"])
def test_a_report_loads_offline_without_errors(
    pages: dict[str, Path], browser: Browser, name: str
) -> None:
    browser.open(pages[name])
    assert browser.errors() == []
    assert browser.requests() == []  # no host at all, not even localhost
    assert browser.files_requested() == [pages[name].resolve().as_uri()]
    # every plot has a view drawn (Bokeh keeps its canvases in shadow roots)
    n_roots = browser.evaluate("Bokeh.documents[0].roots().length")
    assert n_roots >= (8 if name == "trial" else 2)
    assert browser.evaluate("Bokeh.index.size ?? Object.keys(Bokeh.index).length") >= n_roots


def _plot_pixels(browser: Browser, element_id: str) -> np.ndarray:
    box = browser.evaluate(
        f"(() => {{ const e = document.getElementById('{element_id}'); e.scrollIntoView();"
        " const r = e.getBoundingClientRect();"
        " return [r.left + scrollX, r.top + scrollY, r.width, r.height]; })()"
    )
    x, y, w, h = box
    shot = browser.call(
        "Page.captureScreenshot",
        format="png",
        clip={"x": x, "y": y, "width": w, "height": h, "scale": 1},
        captureBeyondViewport=True,
    )
    import base64

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(shot["data"]))).convert("RGB"))


def test_the_pressure_trace_is_drawn(pages: dict[str, Path], browser: Browser) -> None:
    browser.open(pages["trial"])
    px = _plot_pixels(browser, "plot-pressure").astype(int)
    assert px.shape[0] > 100 and px.shape[1] > 300
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 20  # not blank
    # the pressure line's colour (#1f77b4), give or take anti-aliasing
    trace = (np.abs(px - np.array([0x1F, 0x77, 0xB4])).sum(axis=2) < 40).sum()
    assert trace > 0.02 * px.shape[0] * px.shape[1]


def _source(browser: Browser, name: str) -> tuple[np.ndarray, np.ndarray]:
    x, y = browser.evaluate(
        f"(() => {{ const s = Bokeh.documents[0].get_model_by_name('{name}');"
        " return [Array.from(s.data.x), Array.from(s.data.y)]; })()"
    )
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)


def test_a_half_second_zoom_shows_every_sample_and_the_ripple(
    pages: dict[str, Path], browser: Browser
) -> None:
    browser.open(pages["trial"])
    x, _y = _source(browser, "pressure_source")
    n_samples = 30_000
    assert len(x) < n_samples / 5  # the first view is decimated
    browser.evaluate(
        "Bokeh.documents[0].get_model_by_name('main_x_range').setv({start: 14.0, end: 14.5})"
    )
    browser.wait_for(
        "the full data in the zoomed window",
        "(() => { const x = Bokeh.documents[0].get_model_by_name('pressure_source').data.x;"
        " return x.length > 0 && x[0] > 13 && x[x.length - 1] < 15.5; })()",
    )
    x, y = _source(browser, "pressure_source")
    inside = (x >= 14.0) & (x <= 14.5)
    assert 500 <= inside.sum() <= 502  # every 1 kHz sample of the 0.5 s
    np.testing.assert_allclose(np.diff(x[inside]), 1e-3, atol=2e-6)
    seg = y[inside] - y[inside].mean()
    f = np.fft.rfftfreq(seg.shape[0], 1e-3)
    spectrum = np.abs(np.fft.rfft(seg * np.hanning(seg.shape[0])))
    assert 21.0 <= f[np.argmax(spectrum[1:]) + 1] <= 25.0  # the pump's 23 Hz
    # and back: the whole log is the overview again
    browser.evaluate(
        "Bokeh.documents[0].get_model_by_name('main_x_range').setv({start: 0.0, end: 30.0})"
    )
    browser.wait_for(
        "the overview again",
        "Bokeh.documents[0].get_model_by_name('pressure_source').data.x.length > 2000",
    )
    assert browser.errors() == []


def test_each_step_plot_opens_at_full_resolution(pages: dict[str, Path], browser: Browser) -> None:
    browser.open(pages["trial"])
    browser.wait_for(
        "the step plot's full data",
        "Bokeh.documents[0].get_model_by_name('step_source_1').data.x.length > 5000",
    )
    x, _y = _source(browser, "step_source_1")
    np.testing.assert_allclose(np.median(np.diff(x)), 1e-3, atol=2e-6)


@pytest.mark.parametrize("name", ["trial", "compare"])
def test_a_report_prints_to_pdf(pages: dict[str, Path], browser: Browser, name: str) -> None:
    browser.open(pages[name])
    pdf = browser.pdf()
    assert pdf.startswith(b"%PDF-")
    assert pdf.count(b"/Type /Page\n") + pdf.count(b"/Type /Page ") + pdf.count(b"/Type/Page") >= 2
    assert browser.errors() == []
