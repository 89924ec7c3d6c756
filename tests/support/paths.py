"""Where the repository's own files are, for tests at any depth of the test tree."""

from __future__ import annotations

from pathlib import Path

#: The repository root: tests/support/paths.py is two folders below it.
ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
DOCS = ROOT / "docs"
