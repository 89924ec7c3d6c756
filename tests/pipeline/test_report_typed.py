"""The typed Report and its JSON edge: from_dict(to_dict()) on real logs and goldens, and
the consumers reading typed fields, not keys."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from pipeline.analyse import analyse
from pipeline.loader import load
from pipeline.report import RESULT_NAMES, Report
from pipeline.report_table import _COMPARED_STEP_METRICS, _METRICS, compare_rows, render_report
from pipeline.stages._result import StageResult
from pipeline.stages.steps import StepWindows
from tests.support import written_logs as L
from tests.support.paths import SAMPLES
from trials.errors import LogFormatError

GOLDENS = sorted(SAMPLES.glob("*.golden.json"))


def _json(doc: Any) -> Any:
    """``doc`` as it comes back from a file."""
    return json.loads(json.dumps(doc, allow_nan=False))


def _golden(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc


@pytest.fixture(scope="module")
def gapped(tmp_path_factory: pytest.TempPathFactory) -> Report:
    """A real log with a gap inside a step and one across a step's onset (tick 4000)."""
    path = tmp_path_factory.mktemp("typed") / "gapped.mcap"
    L.write(path, L.Truth(drop=((3990, 4010), (5000, 5100))))
    return analyse(load(path), raise_errors=True)


@pytest.fixture(scope="module")
def fig2() -> Report:
    return analyse(load(SAMPLES / "paper-fig2.mcap"), raise_errors=True)


@pytest.mark.parametrize("golden", GOLDENS, ids=lambda p: p.name.split(".")[0])
def test_every_golden_rebuilds_into_the_same_json(golden: Path) -> None:
    doc = _golden(golden)
    assert _json(Report.from_dict(doc).to_dict()) == doc


def test_a_fresh_report_round_trips_with_every_stage(fig2: Report, gapped: Report) -> None:
    for report in (fig2, gapped):
        doc = _json(report.to_dict())
        rebuilt = Report.from_dict(doc)
        assert _json(rebuilt.to_dict()) == doc
        assert rebuilt.checks() == report.checks()
        for name in RESULT_NAMES:
            result: StageResult | None = getattr(report, name)
            assert result is not None, name
            again = getattr(rebuilt, name)
            assert type(again) is type(result)
            assert _json(again.to_dict()) == _json(result.to_dict()), name
            assert list(again.to_dataframe().columns) == list(result.to_dataframe().columns)


def test_each_stage_result_rebuilds_from_its_own_json(fig2: Report, gapped: Report) -> None:
    for report in (fig2, gapped):
        for name, result in report.results.items():
            doc = _json(result.to_dict())
            assert _json(type(result).from_dict(doc).to_dict()) == doc, name


def test_gaps_of_a_step_come_back_with_their_lost_ticks(gapped: Report) -> None:
    steps = gapped.steps
    assert steps is not None
    assert [w.onset_in_gap for w in steps] == [True, False]
    # the gap across the onset starts before the window: only the one at 5 s is inside
    assert [len(w.gaps) for w in steps] == [1, 0]
    rebuilt = Report.from_dict(_json(gapped.to_dict())).steps
    assert isinstance(rebuilt, StepWindows)
    assert [w.gaps for w in rebuilt] == [w.gaps for w in steps]
    assert [g.missing_ticks for g in rebuilt[0].gaps] == [100]
    assert gapped.log.lost_ticks == 120


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"schema": "trial-report/2"},
            "not a trial-report/1 report (found schema 'trial-report/2')",
        ),
        ({"schema": None}, "not a trial-report/1 report (found schema None)"),
        ({"log": {"path": "x.mcap"}}, "cannot read (no key 'file_size_bytes')"),
        ({"pump": {"fundamental_hz": 23.0}}, "cannot read (no key 'fundamental_range_hz')"),
    ],
)
def test_a_document_of_another_schema_or_shape_is_one_line(
    change: dict[str, Any], message: str
) -> None:
    doc = {**_golden(SAMPLES / "paper-fig2.golden.json"), **change}
    with pytest.raises(LogFormatError) as caught:
        Report.from_dict(doc)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_results_is_what_the_fields_hold(gapped: Report) -> None:
    bare = dataclasses.replace(gapped, pump=None, design=None)
    assert set(bare.results) == set(RESULT_NAMES) - {"pump", "design"}
    assert bare.results["delay"] is gapped.delay


# -- consumers ----------------------------------------------------------------------------


@pytest.mark.parametrize("golden", GOLDENS, ids=lambda p: p.name.split(".")[0])
def test_the_tables_show_the_values_of_the_json(golden: Path) -> None:
    """Every metric and step value the table and compare show is the value the JSON has
    under the same name: a consumer that read a name the result does not have fails here
    (an AttributeError, or a None where the JSON has a number)."""
    doc = _golden(golden)
    report = Report.from_dict(doc)
    rows = dict(compare_rows([report]))
    for label, section, name, unit, _digits in _METRICS:
        shown = rows[f"{label}{(' ' + unit.strip()) if unit else ''}"][0]
        assert shown == (None if doc[section] is None else doc[section][name]), label
    if doc["steps"]:  # the first step: its pair of set points has no "#n" suffix
        step = doc["steps"][0]
        head = f"step {round(step['from_bar'], 3):g}→{round(step['to_bar'], 3):g} bar"
        assert rows[f"{head} at s"] == [step["time_s"]]
        for name, label, _digits in _COMPARED_STEP_METRICS:
            assert rows[f"{head} {label}"] == [step[name]], label
    failed = sum(c["status"] == "fail" for c in doc["checks"])
    assert rows["failed checks"] == [failed]
    console = Console(width=200, record=True)
    console.print(render_report(report))
    text = console.export_text()
    for check in doc["checks"]:
        assert check["name"] in text


def test_every_metric_the_table_lists_has_a_number_in_some_golden() -> None:
    """The check above cannot pass on a metric that is None everywhere."""
    docs = [_golden(g) for g in GOLDENS]
    for label, section, name, _unit, _digits in _METRICS:
        assert any(d[section] is not None and d[section][name] is not None for d in docs), label
