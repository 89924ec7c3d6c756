"""`trial regress` without a folder: the clone's sample logs, from any directory (the
suite's one regression of the sample logs against their goldens); an installation without
them says so in one line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.support.paths import ROOT


def _run(cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run(
        [sys.executable, "-m", "trials", "regress"],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_regress_finds_the_clone_s_sample_logs_from_any_directory(tmp_path: Path) -> None:
    res = _run(tmp_path, ROOT)
    assert res.returncode == 0, res.stderr
    n_logs = len(list((ROOT / "sample_logs").glob("*.mcap")))
    assert res.stdout.splitlines()[-1] == (
        f"{ROOT / 'sample_logs'}: {n_logs} logs, 0 metrics moved beyond tolerance"
    )


def test_regress_without_sample_logs_is_one_line(tmp_path: Path) -> None:
    """The packages alone, as a wheel installs them: no sample_logs/ beside them."""
    site = tmp_path / "site"
    for package in ("trials", "recorder", "pipeline"):
        shutil.copytree(
            ROOT / package, site / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    res = _run(tmp_path, site)
    assert res.returncode == 2
    (line,) = res.stderr.splitlines()
    assert line.startswith("error: no sample logs in this installation") and res.stdout == ""
