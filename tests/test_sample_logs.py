"""The sample logs: their sizes, and determinism. The regression against their goldens
(``trial regress`` passes on them) is tests/trials/cli/test_regress_default.py's first
test: one run, as a process from another directory (it was run twice, once in-process).

Re-recording a simulator sample from the plan attached to it (and the seed in it) must
give the same ``/sprayer/state`` and ``/sprayer/plant`` bit for bit, on this machine or any
other x86-64 (the kernel is strict IEEE: ``recorder/sim/kernel.py``); the killed sample
is a prefix of its plan's run, the CAN sample equals its plan's run within the DBC's
quantisation.
"""

from __future__ import annotations

import tomllib
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from pipeline.loader import load
from pipeline.log import TrialLog
from recorder.sim import SimSource
from tests.support.paths import SAMPLES
from trials.plans import parse_plan
from trials.source import Block

LOGS = sorted(SAMPLES.glob("*.mcap"))
MB = 1_000_000

#: Half a quantisation step of the rig's DBC (trials/rig.dbc) per field.
DBC_HALF_STEP = {
    "pressure_bar": 0.0005 / 2,
    "setpoint_bar": 0.0002 / 2,
    "voltage_v": 0.001 / 2,
    "angle_est_deg": 0.0005 / 2,
    "angle_meas_deg": 0.0005 / 2,
    "sliding_deg": 0.001 / 2,
}


def test_there_are_samples_of_every_kind() -> None:
    names = {p.stem for p in LOGS}
    expected = {"paper-fig2", "paper-fig3", "paper-fig4", "site-specific", "theorem2"}
    assert expected <= names
    assert "theorem2-above" in names
    assert any(n.startswith("killed-") for n in names)
    assert any(n.startswith("can-") for n in names)


def test_sizes_stay_git_friendly() -> None:
    sizes = {p.name: p.stat().st_size for p in LOGS}
    assert all(size <= 5 * MB for size in sizes.values()), sizes
    assert sum(sizes.values()) <= 30 * MB


def test_every_sample_is_documented() -> None:
    readme = (SAMPLES / "README.md").read_text(encoding="utf-8")
    for log in LOGS:
        assert f"`{log.name}`" in readme, log.name


@cache
def _rerun(plan_text: str) -> Block:
    """Record the plan again as ``trial record`` does: SimSource's blocks, in order."""
    blocks = list(SimSource(parse_plan(tomllib.loads(plan_text), origin="attached plan")).blocks())
    return Block(
        state=np.concatenate([b.state for b in blocks]),
        plant=np.concatenate([b.plant for b in blocks]),
    )


def _plan_text(log: TrialLog) -> str:
    assert log.plan_text is not None, f"{log.path}: no plan attached"
    return log.plan_text


@pytest.mark.parametrize("path", LOGS, ids=[p.stem for p in LOGS])
def test_rerecording_reproduces_the_sample(path: Path) -> None:
    log = load(path)
    again = _rerun(_plan_text(log))
    n = len(log.state)
    assert 0 < n <= len(again.state)
    if log.metadata["source"] == "sim":
        if path.stem.startswith("killed-"):
            assert not log.quality.finished
            assert n < len(again.state)
        else:
            assert n == len(again.state)
        for field in log.state.columns:
            np.testing.assert_array_equal(log.state[field], again.state[field][:n], err_msg=field)
        np.testing.assert_array_equal(log.state.time_ns, again.state["time_ns"][:n])
        assert log.plant is not None
        for field in log.plant.columns:
            np.testing.assert_array_equal(log.plant[field], again.plant[field][:n], err_msg=field)
        return
    # over the bus: the same trial tick for tick, within the DBC's quantisation
    ticks = log.state["tick"].astype(np.int64)
    ref = again.state[ticks]
    for field, half_step in DBC_HALF_STEP.items():
        ok = np.isfinite(ref[field])
        np.testing.assert_allclose(
            log.state[field][ok], ref[field][ok], rtol=0, atol=half_step * 1.001, err_msg=field
        )
