"""The HTML report without a browser: what the page is made of, the packed full data
decoded as the page decodes it, and the commands' outputs (one line and exit 2 on bad
input, no overwrite without --force), the commands run in-process (``run_in_process``: what
they refuse is the subject, not the process). The browser side is
tests/pipeline/html/test_browser.py."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from pipeline.analyse import analyse
from pipeline.html import compare_page, render_trial, trial_page
from pipeline.html._series import Packed, overview_indices, pack
from pipeline.loader import load
from tests.support.cli import run_in_process
from tests.support.paths import DOCS


def _unpack(p: Packed) -> np.ndarray:
    """What _zoom.js does: inflate, unshuffle the four byte planes, cumulative sum."""
    planes = np.frombuffer(zlib.decompress(base64.b64decode(p.data)), dtype=np.uint8)
    deltas = planes.reshape(4, -1).T.copy().view("<i4").ravel()
    out = (p.first + np.cumsum(deltas.astype(np.int64))) * p.quantum
    out[list(p.nan_at)] = np.nan
    return out


def test_packed_columns_decode_to_the_samples_within_half_a_quantum() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(20_000) * 1e-3
    x = 2.0 + 0.08 * np.sin(2 * np.pi * 23 * t) + rng.normal(0, 0.005, t.shape)
    x[[5, 6, 7, 19_999]] = np.nan
    got = _unpack(pack(x, quantum=1e-4))
    assert np.array_equal(np.isnan(got), np.isnan(x))
    ok = np.isfinite(x)
    assert np.abs(got[ok] - x[ok]).max() <= 0.5e-4 + 1e-12
    np.testing.assert_allclose(_unpack(pack(t, quantum=1e-6)), t, atol=0.5e-6)


def test_a_jump_beyond_int32_quanta_is_refused() -> None:
    with pytest.raises(ValueError, match="int32"):
        pack(np.array([0.0, 1e6]), quantum=1e-4)


def test_the_overview_keeps_every_extreme() -> None:
    t = np.arange(200_000) * 1e-3
    y = np.sin(2 * np.pi * 23 * t)
    y[123_457] = 5.0  # one spike among 200 000 samples
    y[7] = -5.0
    idx = overview_indices(t, [y], 4000)
    assert len(idx) <= 4100
    assert 123_457 in idx and 7 in idx and 0 in idx and len(t) - 1 in idx


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory, short_log: Path) -> Path:
    """The session's 4 s recording (one step), in a folder of this module's own: the
    tests write their pages beside it."""
    path = tmp_path_factory.mktemp("html") / "run.mcap"
    shutil.copy(short_log, path)
    return path


def test_the_page_shows_the_stages_numbers_not_its_own(log: Path) -> None:
    loaded = load(log)
    report = analyse(loaded)
    page = trial_page(loaded, report)
    (step,) = page.steps
    settling = report.settling[0]
    assert step.reaction_s == pytest.approx(settling.time_s + settling.reaction_time_s)
    assert step.settled_s == pytest.approx(settling.time_s + settling.settling_time_s)
    pump = report.pump
    assert page.spectrum is not None
    assert [f for _o, f, _a in page.spectrum.lines] == [h.freq_hz for h in pump.harmonics]
    assert page.delay_s == report.delay.loop_delay_s
    assert [c.name for c in page.checks] == [c.name for c in report.checks()]
    text = render_trial(loaded, report)
    assert f"settling {settling.settling_time_s:.3f} s" in text
    assert "Theorem 2: E &lt;" in text
    # everything inline: no script or style fetched from anywhere
    assert not re.search(r"<script[^>]+src=|<link[^>]+href=", text)
    packed = json.loads(re.search(r'id="trial-packed">(.*?)</script>', text, re.S)[1])
    assert packed["pressure_bar"]["length"] == len(loaded.state)
    # each section links to a heading that docs/analysis.md has (GitHub's anchor slugs)
    doc = (DOCS / "analysis.md").read_text("utf-8")
    slugs = {
        re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
        for h in re.findall(r"^#+ (.*)$", doc, re.M)
    }
    assert {s.key for s in page.sections} >= {"settling", "delay", "pump", "design"}
    for section in page.sections:
        assert section.anchor in slugs, section.anchor
    cmp = compare_page([(loaded, report), (loaded, report)], ["a", "b"])
    assert cmp.steps[0][0] == 1 and all(xy is not None for xy in cmp.steps[0][2])


def _trial(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return run_in_process(*args, cwd=cwd)


def _one_error_line(res: subprocess.CompletedProcess[str], *parts: str) -> None:
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for part in parts:
        assert part in lines[0], lines[0]


def test_report_writes_once_and_overwrites_only_with_force(log: Path) -> None:
    out = log.parent / "run.html"
    res = _trial("report", str(log), "-o", str(out), cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == f"wrote {out}"
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    out.write_text("mine")
    _one_error_line(_trial("report", str(log), "-o", str(out), cwd=log.parent), "exists")
    assert out.read_text() == "mine"
    res = _trial("report", str(log), "-o", str(out), "--force", cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert "</html>" in out.read_text(encoding="utf-8")
    assert [p.name for p in log.parent.iterdir() if p.name.startswith(".run.html")] == []


@pytest.mark.parametrize(
    "args",
    [
        ["report", "{log}", "-o", "{log}", "--force"],
        ["analyse", "{log}", "--html", "{log}", "--force"],
        ["compare", "{log}", "{log}", "--html", "{log}", "--force"],
    ],
)
def test_the_input_log_is_never_the_html_output(log: Path, args: list[str]) -> None:
    before = log.read_bytes()
    _one_error_line(_trial(*(a.format(log=log) for a in args), cwd=log.parent),
                    "is the log being read")  # fmt: skip
    assert log.read_bytes() == before


def test_analyse_and_compare_write_html(log: Path) -> None:
    one = log.parent / "analysed.html"
    res = _trial("analyse", str(log), "--html", str(one), cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert "Pressure and set point" in one.read_text(encoding="utf-8")
    both = log.parent / "compared.html"
    res = _trial("compare", str(log), str(log), "--html", str(both), cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert "overlaid from each onset" in both.read_text(encoding="utf-8")


@pytest.mark.parametrize(
    ("content", "says"),
    [(None, "no such file"), (b"not a log at all", "not an MCAP file")],
)
def test_a_bad_log_is_one_line_and_no_file(
    tmp_path: Path, content: bytes | None, says: str
) -> None:
    bad = tmp_path / "bad.mcap"
    if content is not None:
        bad.write_bytes(content)
    out = tmp_path / "bad.html"
    res = _trial("report", str(bad), "-o", str(out), cwd=tmp_path)
    _one_error_line(res, says)
    assert not out.exists()


def test_a_long_log_keeps_every_pressure_sample_and_thins_the_rest() -> None:
    from bokeh.models import Range1d

    from pipeline.html._model import Trace
    from pipeline.html._plots import FULL_SAMPLES_MAX, THIN_FACTOR, Binder

    n = FULL_SAMPLES_MAX + 200_000
    t = np.arange(n) * 1e-3
    pressure = Trace("pressure_bar", "bar", t, 2 + 0.1 * np.sin(2 * np.pi * 23 * t))
    voltage = Trace("voltage_v", "V", t, np.where(np.arange(n) % 2, 4.0, -4.0))
    voltage.values[777_777] = 14.0  # a spike the thinned level must keep
    binder = Binder()
    xr = Range1d(start=0, end=float(t[-1]), name="x")
    binder.source("p", pressure, {"y": pressure}, xr)
    binder.source("v", voltage, {"y": voltage}, xr, thin=True)
    lengths = {k: p.length for k, p in binder.packed.items()}
    assert lengths["pressure_bar"] == lengths["t"] == n
    assert lengths["voltage_v@v"] == lengths["t@v"] <= n // THIN_FACTOR + 10
    thinned = _unpack(binder.packed["voltage_v@v"])
    assert thinned.max() == pytest.approx(14.0) and thinned.min() == pytest.approx(-4.0)
    (spec,) = [b["spec"] for b in binder.bindings if b["source"] == "v"]
    assert spec["thinned"] and spec["time"] == "t@v"
    # a log under the limit keeps every sample of every column
    few = Binder()
    short = Trace("voltage_v", "V", t[:5000], voltage.values[:5000])
    few.source("s", short, {"y": short}, xr, thin=True)
    assert {k: p.length for k, p in few.packed.items()} == {"t": 5000, "voltage_v": 5000}
