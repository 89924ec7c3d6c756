"""``trial report STORE``: the campaign page of a ``trial batch`` store built from real
simulated logs, and the page of a ``trial sweep`` store; read as text, then opened in a
real headless Chromium (Debian's package) as a trial lead would: no console error, no
request to any host, the plots drawn, the outlier's link to an existing report that
opens. Bad input: one line, exit 2, nothing written."""

from __future__ import annotations

import html
import io
import re
import shutil
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from typer.testing import CliRunner

from tests.support import simulated as C
from tests.support.chromium import CHROMIUM, Browser
from trials.campaign import Store
from trials.campaign._rows import LogRows
from trials.campaign.report_page import map_axes, run_report_path
from trials.campaign.summary import summarise
from trials.cli import app

runner = CliRunner()
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium on PATH (apt install chromium)"
)


def invoke(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception  # a traceback is a bug: show it
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store of five runs of one group (gains 6 to 7.5, and 2.5: the outlier) and one
    foreign file (an error row)."""
    root = tmp_path_factory.mktemp("campaign")
    for gain in (6, 6.5, 7, 7.5, 2.5):
        C.record_short(root / "logs" / f"e{gain}.mcap", controller__E=gain)
    (root / "logs" / "foreign.mcap").write_bytes(b"PK\x03\x04 this is a zip, not a log")
    code, _out, err = invoke(
        "batch", str(root / "logs"), "--store", str(root / "store"), "--workers", "1"
    )
    assert code == 0, err
    return root / "store"


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = tmp_path_factory.mktemp("sweep") / "store"
    code, _out, err = invoke(
        "sweep", "theorem2", "--set", "duration_s=6", "--store", str(store), "--workers", "1",
        "--grid", "plant.delay_up_s,plant.delay_down_s=0.1,0.2", "--grid", "controller.E=6,17.5",
    )  # fmt: skip
    assert code == 0, err
    return store


def _links(page: Path) -> list[Path]:
    text = page.read_text(encoding="utf-8")
    section = text[text.index('id="outliers"') : text.index('id="errors"')]
    return [(page.parent / unquote(h)).resolve() for h in re.findall(r'href="([^"]+)"', section)]


def test_the_campaign_page_holds_the_summary_outliers_and_errors(
    campaign: Path, tmp_path: Path
) -> None:
    summary = summarise(Store.open(campaign))
    outliers = [o for g in summary.groups for o in g.outliers]
    assert outliers and {Path(o.path).name for o in outliers} == {"e2.5.mcap"}
    page = tmp_path / "campaign.html"
    code, _out, err = invoke("report", str(campaign), "-o", str(page))
    assert code == 0, err
    text = page.read_text(encoding="utf-8")
    assert "<script src=" not in text and "<link " not in text  # everything inline
    assert "<tr><td>runs</td><td>6</td></tr>" in text
    assert "<tr><td>errors</td><td>1</td></tr>" in text
    ok = next(g for g in summary.groups if g.runs == 5)
    assert f"{ok.metrics[0].median:.4g} / {ok.metrics[0].p90:.4g}" in text
    table = text[text.index('id="outliers"') : text.index('id="errors"')]
    assert table.count("<tr>") == len(outliers) + 1  # a row each, and the head
    assert _links(page) == []  # no run report exists yet: no link
    runs = Store.open(campaign).read("runs").to_pandas()
    (message,) = runs.loc[runs["status"] == "error", "error"]
    errors = text[text.index('id="errors"') : text.index('id="trend0"')]
    assert html.escape(message) in errors and errors.count("<tr>") == 2


def test_outliers_link_to_the_run_report_beside_the_log_or_in_the_store(
    campaign: Path, tmp_path: Path
) -> None:
    run = next(p for p in (campaign.parent / "logs").glob("e2.5.mcap"))
    beside = run.with_suffix(".html")
    code, _out, err = invoke("report", str(run), "-o", str(beside))
    assert code == 0, err
    page = tmp_path / "out" / "campaign.html"
    page.parent.mkdir()
    code, _out, err = invoke("report", str(campaign), "-o", str(page))
    assert code == 0, err
    assert set(_links(page)) == {beside.resolve()}
    assert not (campaign / "reports").exists()
    beside.unlink()
    code, _out, err = invoke("report", str(campaign), "-o", str(page), "--force", "--run-reports")
    assert code == 0, err
    store = Store.open(campaign)
    runs = store.read("runs").to_pandas().set_index("path")
    written = run_report_path(
        store, str(run.resolve()), runs.loc[str(run.resolve()), "content_hash"]
    )
    assert written.is_file() and written.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert sorted(p.name for p in (campaign / "reports").iterdir()) == [written.name]
    assert set(_links(page)) == {written.resolve()}
    # a store moved elsewhere: its reports are found, and linked relative to the page
    moved = tmp_path / "moved"
    shutil.copytree(campaign, moved / "store")
    code, _out, err = invoke("report", str(moved / "store"), "-o", str(moved / "again.html"))
    assert code == 0, err
    assert {p.relative_to(moved) for p in _links(moved / "again.html")} == {
        Path("store") / "reports" / written.name
    }
    assert 'href="store/reports/' in (moved / "again.html").read_text(encoding="utf-8")


def test_run_reports_warns_of_a_log_changed_or_gone_and_still_writes_the_page(
    campaign: Path, tmp_path: Path
) -> None:
    """The store's rows, copied to name copies of the logs (the project's own store
    writer); then the outlier's copy changes, and then it is gone."""
    source = Store.open(campaign)
    runs, steps = source.read("runs").to_pylist(), source.read("steps").to_pylist()
    checks = source.read("checks").to_pylist()
    copied = Store.open(tmp_path / "store", create=True)
    rows = []
    for run in (r for r in runs if r["status"] == "ok"):
        log = tmp_path / "logs" / Path(run["path"]).name
        log.parent.mkdir(exist_ok=True)
        shutil.copy(run["path"], log)
        mine = [{**x, "path": str(log)} for x in steps if x["path"] == run["path"]]
        theirs = [{**x, "path": str(log)} for x in checks if x["path"] == run["path"]]
        rows.append(LogRows({**run, "path": str(log)}, mine, theirs))
    copied.write_fragment(rows)
    copied.compact()
    outlier = tmp_path / "logs" / "e2.5.mcap"
    with outlier.open("ab") as fh:
        fh.write(b"\0")
    page = tmp_path / "page.html"
    code, _out, err = invoke("report", str(copied.root), "-o", str(page), "--run-reports")
    assert code == 0, err
    assert f"warning: {outlier}: changed since the batch; no report written" in err
    assert not (copied.root / "reports").exists() and _links(page) == []
    outlier.unlink()
    code, _out, err = invoke(
        "report", str(copied.root), "-o", str(page), "--run-reports", "--force"
    )
    assert code == 0, err
    assert f"warning: {outlier}: no report written" in err and "No such file" in err
    assert page.read_text(encoding="utf-8").count(str(outlier)) >= 1


def test_the_sweep_page_holds_the_map_and_the_boundary(sweep: Path, tmp_path: Path) -> None:
    page = tmp_path / "sweep.html"
    code, _out, err = invoke("report", str(sweep), "-o", str(page))
    assert code == 0, err
    text = page.read_text(encoding="utf-8")
    assert "Stability: controller.E against plant.delay_up_s" in text
    assert "(Theorem 2)" in text and "(Theorem 1)" in text and "h = 3/2" in text  # the curves
    boundary = text[text.index("controller.E max stable") :]
    # h = 0.1: stable at 6, unstable at 17.5 (π/0.2 = 15.71 lies between); h = 0.2: none stable
    assert re.search(r"<td>0\.1</td>\s*<td>6</td>\s*<td>17\.5</td>\s*<td>15\.71</td>", boundary)
    assert re.search(r"<td>0\.2</td>\s*<td>–</td>\s*<td>6</td>", boundary)


def test_a_sweep_of_one_key_plots_the_settling_time_against_it(tmp_path: Path) -> None:
    store = tmp_path / "store"
    code, _out, err = invoke(
        "sweep", "theorem2", "--set", "duration_s=3", "--store", str(store), "--workers", "1",
        "--grid", "controller.E=6,17.5",
    )  # fmt: skip
    assert code == 0, err
    page = tmp_path / "one.html"
    code, _out, err = invoke("report", str(store), "-o", str(page))
    assert code == 0, err
    text = page.read_text(encoding="utf-8")
    assert "Verdicts: settling_time_s against controller.E" in text
    assert "max stable" not in text  # no boundary without a second key


def test_the_map_axes_are_the_delay_and_the_gain_else_the_first_two_keys() -> None:
    grid = pd.DataFrame(
        {"controller.a": [1.0, 1.0, 2.0, 2.0], "plant.delay_up_s": [0.1, 0.2, 0.1, 0.2],
         "plant.delay_down_s": [0.1, 0.2, 0.1, 0.2], "controller.E": [5.0, 5.0, 6.0, 6.0]}
    )  # fmt: skip
    keys = list(grid.columns)
    assert map_axes(keys, grid) == ("plant.delay_up_s", "controller.E", True)
    assert map_axes(["controller.a", "controller.E"], grid) == (
        "controller.a",
        "controller.E",
        False,
    )
    joined = ["plant.delay_up_s", "plant.delay_down_s", "controller.a"]
    assert map_axes(joined, grid) == ("plant.delay_up_s", "controller.a", False)
    assert map_axes(["plant.delay_up_s", "plant.delay_down_s"], grid) == (
        "plant.delay_up_s",
        None,
        False,
    )


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_bad_input_is_one_line_exit_2_and_nothing_written(
    campaign: Path, sweep: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out.html"
    logs = campaign.parent / "logs"
    (tmp_path / "empty").mkdir()
    Store.open(tmp_path / "new", create=True)  # a store before its first batch
    notes = tmp_path / "notes.txt"
    notes.write_text("not a log\n")
    cases = {
        str(logs): "not a campaign or sweep store",
        str(tmp_path / "empty"): "not a campaign or sweep store",
        str(tmp_path / "new"): "no runs yet",
        str(tmp_path / "missing"): "no such file",
        str(notes): "notes.txt",
    }
    for path, words in cases.items():
        code, _o, err = invoke("report", path, "-o", str(out))
        assert code == 2 and words in _one_line(err), (path, err)
        assert not out.exists()
    code, _o, err = invoke("report", str(logs / "e7.mcap"), "-o", str(out), "--run-reports")
    assert code == 2 and "--run-reports is for a store" in _one_line(err)
    code, _o, err = invoke("report", str(sweep), "-o", str(out), "--run-reports")
    assert code == 2 and "a sweep store, not a campaign store" in _one_line(err)
    out.write_text("keep me")
    code, _o, err = invoke("report", str(campaign), "-o", str(out))
    assert code == 2 and "exists" in _one_line(err)
    assert out.read_text() == "keep me"
    code, _o, err = invoke("report", str(campaign), "-o", str(out), "--force")
    assert code == 0, err
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")


# -- in a real browser -------------------------------------------------------------------


def _pixels(browser: Browser, element_id: str) -> np.ndarray:
    import base64

    x, y, w, h = browser.evaluate(
        f"(() => {{ const e = document.getElementById('{element_id}'); e.scrollIntoView();"
        " const r = e.getBoundingClientRect();"
        " return [r.left + scrollX, r.top + scrollY, r.width, r.height]; })()"
    )
    shot = browser.call(
        "Page.captureScreenshot",
        format="png",
        clip={"x": x, "y": y, "width": w, "height": h, "scale": 1},
        captureBeyondViewport=True,
    )
    image = Image.open(io.BytesIO(base64.b64decode(shot["data"]))).convert("RGB")
    return np.asarray(image).astype(int)


def _share(px: np.ndarray, rgb: tuple[int, int, int]) -> int:
    return int((np.abs(px - np.array(rgb)).sum(axis=2) < 60).sum())


@needs_chromium
def test_the_campaign_page_in_a_browser(campaign: Path, tmp_path: Path, browser: Browser) -> None:
    page = tmp_path / "campaign.html"
    code, _out, err = invoke("report", str(campaign), "-o", str(page), "--run-reports")
    assert code == 0, err
    browser.open(page)
    assert browser.errors() == []
    assert browser.requests() == []  # no host at all
    assert browser.files_requested() == [page.resolve().as_uri()]
    # four metrics against pump speed, gain and date; three step metrics against the set point
    assert browser.evaluate("Bokeh.documents[0].roots().length") == 15
    n = browser.evaluate("Bokeh.documents[0].get_model_by_name('trend0_source').data.path.length")
    assert n == 5  # the ok runs, once in the page for all twelve plots
    px = _pixels(browser, "plot-trend0-settling_time_s-E")
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 20  # not blank
    # the controller's dots: Category10's first (#1f77b4) at alpha 0.7 on white
    assert _share(px, (98, 160, 202)) > 20
    href = browser.evaluate("document.querySelector('#outliers ~ table a').href")
    linked = Path(unquote(urlparse(href).path))
    assert linked.is_file()
    browser.open(linked)  # the run's own report, a trial page
    assert browser.errors() == []
    assert browser.evaluate("Bokeh.documents[0].roots().length") >= 8


@needs_chromium
def test_the_sweep_page_in_a_browser_shows_the_map(
    sweep: Path, tmp_path: Path, browser: Browser
) -> None:
    page = tmp_path / "sweep.html"
    code, _out, err = invoke("report", str(sweep), "-o", str(page))
    assert code == 0, err
    browser.open(page)
    assert browser.errors() == [] and browser.requests() == []
    drawn = browser.evaluate(
        "['stable', 'off_setpoint', 'limit_cycle', 'not_settled', 'error'].map(k => {"
        " const s = Bokeh.documents[0].get_model_by_name('map0_' + k);"
        " return s ? s.data.x.length : 0; })"
    )
    assert sum(drawn) == 4 and drawn[0] >= 1 and drawn[2] >= 1
    px = _pixels(browser, "plot-map0")
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 20
    assert _share(px, (0, 0, 0)) > 200  # the bound curves
