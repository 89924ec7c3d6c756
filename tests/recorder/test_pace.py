"""``--speed``: a paced simulator releases blocks at wall-clock time, data unchanged."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from recorder.pace import PacedSource
from recorder.sim import SimSource
from trials.cli import app
from trials.plans import load_plan


def test_paced_source_waits_for_the_wall_clock_and_changes_nothing() -> None:
    plan = load_plan("paper-fig2", ["duration_s=0.6"])
    flat = [b.state.copy() for b in SimSource(plan).blocks()]
    start = time.monotonic()
    paced = [b.state.copy() for b in PacedSource(SimSource(plan), speed=2.0).blocks()]
    elapsed_s = time.monotonic() - start
    # the last block ends 0.599 s after the first block's first sample: 0.2995 s at 2x
    assert elapsed_s >= 0.29
    np.testing.assert_array_equal(np.concatenate(flat), np.concatenate(paced))


def test_speed_must_be_positive_and_only_for_the_simulator(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "x.mcap"
    result = runner.invoke(app, ["record", "--plan", "paper-fig2", "--speed", "0", "-o", str(out)])
    assert result.exit_code == 2 and "--speed" in result.output
    result = runner.invoke(
        app, ["record", "--source", "can", "--interface", "virtual", "--speed", "1", "-o", str(out)]
    )
    assert result.exit_code == 2 and "--speed" in result.output
    assert not out.exists()
