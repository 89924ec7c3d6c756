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
    args = ["batch", str(log), "--store", str(store), "--workers", "1"]
    done = subprocess.run(
        [sys.executable, "-m", "trials", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=code,  # `python -m` puts the working folder first on the path, before PYTHONPATH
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


def test_a_sweep_point_also_follows_the_simulator_code() -> None:
    from trials.campaign._work import (
        ANALYSIS_PACKAGES,
        SWEEP_PACKAGES,
        _analysis_sources,
        params_hash,
    )

    sweep = {path.relative_to(ROOT).as_posix() for _f, path in _analysis_sources(SWEEP_PACKAGES)}
    batch = {path.relative_to(ROOT).as_posix() for _f, path in _analysis_sources(ANALYSIS_PACKAGES)}
    assert "recorder/sim/kernel.py" in sweep and "pipeline/stages/steps.py" in sweep
    assert not any(name.startswith("recorder/") for name in batch)
    assert "trials/campaign/_rows.py" in batch
    assert params_hash(SWEEP_PACKAGES) != params_hash(ANALYSIS_PACKAGES)
