"""A store's rows follow the analysis code, not only the software version
(``docs/campaigns.md``, "What the store holds"): a batch run with a changed module of
``pipeline`` analyses its logs again; a module only touched (same bytes, new
modification time) analyses nothing. Real ``trial batch`` processes, run on a copy of
the ``pipeline`` package placed first on ``PYTHONPATH``, whose source the test edits."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.support import simulated as C
from tests.support.paths import ROOT


def _batch(code: Path, log: Path, store: Path) -> str:
    """``trial batch LOG --store STORE --workers 1`` with ``code`` first on the path:
    its summary line."""
    done = subprocess.run(
        [sys.executable, "-m", "trials", "batch", str(log), "--store", str(store)]
        + ["--workers", "1"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(code), str(ROOT)])},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("batch:")]
    return line


def test_a_change_to_the_analysis_code_analyses_the_logs_again(tmp_path: Path) -> None:
    code = tmp_path / "code"
    shutil.copytree(
        ROOT / "pipeline", code / "pipeline", ignore=shutil.ignore_patterns("__pycache__")
    )
    log, store = tmp_path / "run.mcap", tmp_path / "store"
    C.record_short(log)
    assert "1 analysed, 0 unchanged" in _batch(code, log, store)
    assert "0 analysed, 1 unchanged" in _batch(code, log, store)

    stage = code / "pipeline" / "stages" / "steps.py"
    assert stage.exists(), "the copy has no steps stage: the test needs another module"
    mtime_ns = stage.stat().st_mtime_ns
    os.utime(stage, ns=(mtime_ns + 10**9, mtime_ns + 10**9))  # touched: same bytes
    assert "0 analysed, 1 unchanged" in _batch(code, log, store)

    stage.write_text(stage.read_text() + "\n# a changed line of the analysis\n")
    assert "1 analysed, 0 unchanged" in _batch(code, log, store)
    assert "0 analysed, 1 unchanged" in _batch(code, log, store)
