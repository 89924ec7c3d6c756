"""Inside the campaign code: only ``trials/campaign/_rows.py`` reads a report, and the docs
name every column. Where it sits (above ``pipeline``, which never imports it, and the one
module that simulates) is tests/test_layers.py's."""

from __future__ import annotations

import re

from pipeline.report import RESULT_NAMES
from tests.support.paths import ROOT


def test_only_rows_reads_a_report() -> None:
    readers = []
    for path in sorted((ROOT / "trials" / "campaign").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        fields = "|".join(RESULT_NAMES)
        if re.search(
            rf"\breport\.(to_dict|results|checks|check_counts|step_rows|steps_dicts|log|metadata"
            rf"|{fields})\b",
            text,
        ):
            readers.append(path.name)
    assert readers == ["_rows.py"]


def test_docs_name_every_column() -> None:
    from trials.campaign._schema import TABLES

    doc = (ROOT / "docs" / "campaigns.md").read_text(encoding="utf-8")
    for table, columns in TABLES.items():
        assert f"### `{table}`" in doc
        for name, _kind in columns:
            assert f"`{name}`" in doc, f"docs/campaigns.md does not describe {table}.{name}"
