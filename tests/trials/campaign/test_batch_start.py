"""How a pool batch starts (``docs/campaigns.md``, "Engines"): every worker starts at
once, before the first task; the analysis parameters' hash of a new store is computed
in a worker, so the ``trial`` process never imports the stages; the largest logs go
first, so that the batch does not end on one worker analysing a long log alone."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from collections.abc import Generator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support import simulated as C
from tests.support.paths import ROOT
from trials.campaign import LocalEngine, Store, run_batch

#: Generous: two workers importing the pipeline on a machine whose cores are busy.
_START_TIMEOUT_S = 300.0


def test_start_starts_every_worker_and_call_runs_in_one() -> None:
    engine = LocalEngine(2)
    try:
        engine.start()
        deadline = time.monotonic() + _START_TIMEOUT_S
        while len(multiprocessing.active_children()) < 2:  # no task submitted yet
            assert time.monotonic() < deadline, "the pool never started its two workers"
            time.sleep(0.05)
        children = {p.pid for p in multiprocessing.active_children()}
        assert len(children) == 2
        assert engine.call(os.getpid) in children
    finally:
        engine.close()
    assert LocalEngine(1).call(os.getpid) == os.getpid()  # one worker: this process


_NEW_STORE_ON_A_POOL = """
import sys
from pathlib import Path
from trials.campaign import LocalEngine, Store, run_batch
summary = run_batch([Path(sys.argv[1])], Store.open(sys.argv[2], create=True), LocalEngine(2))
print(summary.analysed, "pipeline.analyse" in sys.modules, "scipy" in sys.modules)
"""


def _batch_two_new_logs(script: str, tmp_path: Path) -> list[str]:
    """``script`` in a fresh interpreter with a folder of two new logs and a new store's
    path as its arguments: the words it printed."""
    logs = tmp_path / "logs"
    C.record_short(logs / "a.mcap")
    C.record_short(logs / "b.mcap", controller__E=5)
    done = subprocess.run(
        [sys.executable, "-c", script, str(logs), str(tmp_path / "store")],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.split()


def test_a_pool_batch_into_a_new_store_imports_no_stage_here(tmp_path: Path) -> None:
    assert _batch_two_new_logs(_NEW_STORE_ON_A_POOL, tmp_path) == ["2", "False", "False"]
    # and the hash a worker computed is the one this process computes
    from trials.campaign._work import code_fingerprint, params_hash

    store = Store.open(tmp_path / "store")
    assert store.known_params_hash(code_fingerprint()) == params_hash()
    assert set(store.read("runs", ["params_hash"]).column(0).to_pylist()) == {params_hash()}


_NEW_STORE_ON_DASK = """
import sys
from pathlib import Path
from distributed import LocalCluster
from trials.campaign import DaskEngine, Store, run_batch
if __name__ == "__main__":
    with LocalCluster(
        n_workers=1, threads_per_worker=1, dashboard_address="127.0.0.1:0", host="127.0.0.1"
    ) as cluster:
        engine = DaskEngine(cluster.scheduler_address)
        engine.connect()
        store = Store.open(sys.argv[2], create=True)
        summary = run_batch([Path(sys.argv[1])], store, engine)
    print(summary.analysed, "pipeline.analyse" in sys.modules, "scipy" in sys.modules)
"""


def test_a_dask_batch_into_a_new_store_imports_no_stage_here(tmp_path: Path) -> None:
    """The parameters' hash comes from a dask worker too (it imported the stages 0.35 s
    here, before the first task went out)."""
    pytest.importorskip("distributed")
    assert _batch_two_new_logs(_NEW_STORE_ON_DASK, tmp_path) == ["2", "False", "False"]
    from trials.campaign._work import code_fingerprint, params_hash

    store = Store.open(tmp_path / "store")
    assert store.known_params_hash(code_fingerprint()) == params_hash()


_WHAT_THE_START_WAITED_FOR = """
import sys
from pathlib import Path
from trials.campaign import LocalEngine, Store, run_batch

class Noting(LocalEngine):
    def start(self, keys=None):
        print("pandas" in sys.modules, "pipeline.analyse" in sys.modules)
        super().start(keys)

run_batch([Path(sys.argv[1])], Store.open(sys.argv[2], create=True), Noting(2))
"""


def test_a_pool_batch_starts_its_workers_before_importing_pandas(tmp_path: Path) -> None:
    """The workers start as soon as the store says there is work: reading a new store
    (an empty table) does not wait for pandas (0.4 s, which pyarrow's pandas shim imports
    on the first array it builds; the parent's first fragment does, later)."""
    assert _batch_two_new_logs(_WHAT_THE_START_WAITED_FOR, tmp_path) == ["False", "False"]


class _Recording(LocalEngine):
    """The local engine, keeping the order its keys came in."""

    def __init__(self, workers: int) -> None:
        super().__init__(workers)
        self.sizes: list[int] = []

    def run(self, keys: Sequence[Any], provenance: dict[str, Any]) -> Generator[Any, None, None]:
        self.sizes = [k.size_bytes for k in keys]
        yield from super().run(keys, provenance)


def test_the_largest_logs_go_first(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    # named so that path order is not size order
    C.record_short(logs / "a.mcap", duration_s=2.0)
    C.record_short(logs / "b.mcap", duration_s=6.0)
    C.record_short(logs / "c.mcap", duration_s=4.0)
    engine = _Recording(1)
    summary = run_batch([logs], Store.open(tmp_path / "store", create=True), engine)
    assert summary.analysed == 3
    by_name = {p.name: p.stat().st_size for p in logs.iterdir()}
    assert by_name["b.mcap"] > by_name["c.mcap"] > by_name["a.mcap"]
    assert engine.sizes == [by_name["b.mcap"], by_name["c.mcap"], by_name["a.mcap"]]


def _reads_ahead() -> bool:
    from pipeline import loader

    return loader._read_ahead


def test_a_pool_on_every_core_decompresses_inline_and_loads_the_same(tmp_path: Path) -> None:
    """The loader's read-ahead thread uses an idle core; a pool with a worker on every
    core has none, so its workers decompress inline (the same log either way)."""
    from pipeline.loader import load, use_read_ahead
    from trials.campaign._local import _cores

    engine = LocalEngine(max(2, _cores()))
    try:
        engine.start()
        assert engine.call(_reads_ahead) is False
    finally:
        engine.close()
    assert LocalEngine(1).call(_reads_ahead) is True  # this process: a core may be idle
    log = C.record_short(tmp_path / "a.mcap")
    ahead = load(log)
    use_read_ahead(False)
    try:
        inline = load(log)
    finally:
        use_read_ahead(True)
    for topic in ("state", "plant"):
        a, b = getattr(ahead, topic), getattr(inline, topic)
        assert a is not None and b is not None and list(a.columns) == list(b.columns)
        np.testing.assert_array_equal(a.time_ns, b.time_ns)
        for name in a.columns:
            np.testing.assert_array_equal(a[name], b[name])


_WHEN_THE_CLI_STARTS = """
import sys
import trials.campaign._local as local

real = local.LocalEngine.start

def start(self, keys=None):
    print("pyarrow" in sys.modules, "trials.campaign.store" in sys.modules, keys, flush=True)
    real(self, keys)

local.LocalEngine.start = start
from trials.cli import main

sys.argv = ["trial", "batch", sys.argv[1], "--store", sys.argv[2], "--workers", "2"]
main()
"""


def test_trial_batch_into_a_new_store_starts_its_workers_before_the_store_loads(
    tmp_path: Path,
) -> None:
    """Every log of a new store is to analyse: ``trial batch`` starts the pool before it
    imports the store and pyarrow under it (0.25 s of the ``trial`` process that the
    workers' start no longer waits for); the pool has no more workers than logs."""
    words = _batch_two_new_logs(_WHEN_THE_CLI_STARTS, tmp_path)
    assert words[:3] == ["False", "False", "2"]
    assert Store.open(tmp_path / "store").read("runs", ["path"]).num_rows == 2
