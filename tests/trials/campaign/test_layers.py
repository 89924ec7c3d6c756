"""Where the campaign code sits: above ``pipeline`` (which never imports it, nor
``recorder``), and only ``trials/campaign/_rows.py`` reads a report."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.support.paths import ROOT


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


def test_pipeline_imports_neither_campaign_nor_recorder() -> None:
    for path in sorted((ROOT / "pipeline").rglob("*.py")):
        bad = {m for m in _imports(path) if m.startswith(("trials.campaign", "recorder"))}
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_only_rows_reads_a_report() -> None:
    readers = []
    for path in sorted((ROOT / "trials" / "campaign").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if re.search(r"\breport\.(to_dict|results|checks|steps_dicts|log|metadata)\b", text):
            readers.append(path.name)
    assert readers == ["_rows.py"]


def test_docs_name_every_column() -> None:
    from trials.campaign._schema import TABLES

    doc = (ROOT / "docs" / "campaigns.md").read_text(encoding="utf-8")
    for table, columns in TABLES.items():
        assert f"### `{table}`" in doc
        for name, _kind in columns:
            assert f"`{name}`" in doc, f"docs/campaigns.md does not describe {table}.{name}"


def test_only_the_sweep_task_imports_the_simulator() -> None:
    """The sweep simulates through ``recorder.sim``'s public API, in one module; the
    in-memory log (``_memlog``) takes the contract's blocks, not the simulator."""
    users = []
    for path in sorted((ROOT / "trials" / "campaign").rglob("*.py")):
        found = {m for m in _imports(path) if m.startswith("recorder")}
        if found:
            users.append(path.name)
            assert found <= {"recorder.sim", "recorder.writer"}, f"{path.name} imports {found}"
    assert users == ["_sweepwork.py"]
