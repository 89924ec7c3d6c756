"""Every ```python block of README.md and docs/*.md runs as shown, and prints what it says.

Each block runs on its own in a fresh interpreter (this tree's code on ``PYTHONPATH``), in
an empty folder holding only ``sample_logs/`` (a link to the repository's), so a snippet
can use nothing its reader would not have. When a ```text block follows it directly, that
is the snippet's output, and the run must print exactly that. A snippet must not write
into ``sample_logs/``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.paths import ROOT, SAMPLES

DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
#: A python block, and the text block right after it (a blank line between them at most).
FENCE = re.compile(r"^```python\n(.*?)^```\n(?:\n?```text\n(.*?)^```\n)?", re.S | re.M)


def _snippets() -> list[tuple[str, str, str | None]]:
    """(where, code, expected output or None) of every python block, in document order."""
    out = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 2  # the first line of code
            out.append((f"{doc.relative_to(ROOT)}:{line}", m.group(1), m.group(2)))
    return out


SNIPPETS = _snippets()


def _state(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def test_the_documents_that_show_code_are_all_found() -> None:
    # guards the pattern above: a fence it missed would silently leave a snippet untested
    where = {w.split(":")[0] for w, _code, _out in SNIPPETS}
    assert {"README.md", "docs/analysis.md", "docs/simulator.md"} <= where
    fences = sum(d.read_text(encoding="utf-8").count("```python\n") for d in DOCS)
    assert fences == len(SNIPPETS)
    assert all(out is not None for _w, _code, out in SNIPPETS), "every snippet shows its output"


@pytest.mark.parametrize(
    ("code", "expected"), [s[1:] for s in SNIPPETS], ids=[s[0] for s in SNIPPETS]
)
def test_snippet_runs_and_prints_what_the_document_shows(
    code: str, expected: str | None, tmp_path: Path
) -> None:
    (tmp_path / "sample_logs").symlink_to(SAMPLES, target_is_directory=True)
    before = _state(SAMPLES)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    run = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,  # a bound on a hang, not a speed check
        check=False,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    if expected is not None:
        shown = [ln.rstrip() for ln in expected.splitlines()]
        assert [ln.rstrip() for ln in run.stdout.splitlines()] == shown, run.stderr[-3000:]
    assert _state(SAMPLES) == before, "a snippet wrote into sample_logs/"
