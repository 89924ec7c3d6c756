"""What a batch spends besides analysing: a second run over an unchanged folder and
``trial campaign`` import no pandas, a log new to the store is hashed by its worker,
and a pool worker runs one BLAS thread (``docs/campaigns.md``, "Costs")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.support import simulated as C
from tests.support.paths import ROOT
from trials.campaign import LocalEngine
from trials.campaign._local import Task
from trials.campaign._rows import FileKey
from trials.campaign._work import analyse_log, hash_file


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("costs") / "logs"
    C.record_short(d / "a.mcap")
    C.record_short(d / "b.mcap", controller__E=5)
    return d


def _trial(*args: str) -> subprocess.CompletedProcess[str]:
    """``trial ARGS`` as a process, with ``-X importtime`` (what it imported, on stderr)."""
    return subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "trials", *args],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def _imported(stderr: str) -> set[str]:
    """The modules ``-X importtime`` reports (its lines: ``import time: s | c | name``)."""
    return {
        line.rsplit("|", 1)[1].strip()
        for line in stderr.splitlines()
        if line.startswith("import time:") and line.count("|") == 2
    }


#: Seconds of CPU to import, and not needed to read a store (pq.read_table imports
#: pyarrow.dataset and with it pandas).
_HEAVY = {"pandas", "pyarrow.dataset", "pipeline.analyse"}


@pytest.fixture(scope="module")
def store(logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("costs") / "store"
    first = _trial("batch", str(logs), "--store", str(root), "--workers", "1")
    assert first.returncode == 0, first.stderr[-2000:]
    return root


def test_a_second_run_over_unchanged_logs_imports_no_pandas(logs: Path, store: Path) -> None:
    again = _trial("batch", str(logs), "--store", str(store), "--workers", "2")
    assert again.returncode == 0, again.stderr[-2000:]
    assert "0 analysed, 2 unchanged" in again.stderr
    imported = _imported(again.stderr)
    assert "trials.campaign.batch" in imported  # the parse holds: the batch ran here
    assert not _HEAVY & imported


def test_trial_campaign_imports_no_pandas(store: Path) -> None:
    done = _trial("campaign", str(store), "--json")
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout)["runs"] == 2
    imported = _imported(done.stderr)
    assert "trials.campaign.summary" in imported
    assert not _HEAVY & imported


def test_a_log_new_to_the_store_is_hashed_by_its_worker(logs: Path) -> None:
    path = logs / "a.mcap"
    st = path.stat()
    rows = analyse_log(FileKey(str(path), "", st.st_size, st.st_mtime_ns), {"params_hash": "p"})
    assert rows.run["status"] == "ok"
    assert rows.run["content_hash"] == hash_file(path) != ""
    assert {c["content_hash"] for c in rows.checks} == {hash_file(path)}


def test_a_log_that_vanished_before_its_worker_hashed_it_is_an_error_row(
    tmp_path: Path,
) -> None:
    key = FileKey(str(tmp_path / "gone.mcap"), "", 10, 0)
    rows = analyse_log(key, {"params_hash": "p"})
    assert rows.run["status"] == "error" and "vanished" in rows.run["error"]


def _threads(_key: Any, _provenance: dict[str, Any]) -> tuple[int, str | None]:
    """The worker's threads that are its own or numpy's (OpenBLAS names its threads as
    the thread that made them; pyarrow's allocator thread has a name of its own), and
    what the worker was started with."""
    import numpy  # noqa: F401  (loaded already while the worker started)

    main = Path("/proc/self/comm").read_text()
    tasks = Path("/proc/self/task").iterdir()
    mine = sum(1 for t in tasks if (t / "comm").read_text() == main)
    return mine, os.environ.get("OPENBLAS_NUM_THREADS")


def _nothing() -> None:
    pass


def _never(key: Any, message: str, _provenance: dict[str, Any]) -> Any:
    raise AssertionError(f"{key}: {message}")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_a_pool_worker_runs_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    # OpenBLAS sizes its pool when numpy loads, which a spawned worker does before its
    # warm-up runs: one BLAS thread a core, two workers, twice the threads of the cores.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    engine = LocalEngine(2, task=Task(_threads, _nothing, _never, "probe"))
    counts = list(engine.run(list(range(4)), {}))
    assert counts == [(1, "1")] * 4


def test_warming_a_worker_leaves_blas_one_thread() -> None:
    # --workers 1 and dask workers warm the process they run in, where numpy (and its
    # OpenBLAS of one thread a core) is loaded already.
    from threadpoolctl import threadpool_info, threadpool_limits

    from trials.campaign._work import warm

    before = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    assert before, "numpy is loaded, and with it a BLAS pool"
    try:
        threadpool_limits(2)  # as numpy starts on two cores when nothing limits it
        warm()
        after = [i["num_threads"] for i in threadpool_info()]  # numpy's, scipy's
        assert after and set(after) == {1}
    finally:
        for info in threadpool_info():
            threadpool_limits(before.get(info["filepath"], info["num_threads"]))


def test_a_log_its_worker_could_not_hash_is_analysed_when_it_is_back(
    logs: Path, tmp_path: Path
) -> None:
    from trials.campaign import LocalEngine, Store, run_batch
    from trials.campaign._rows import error_rows
    from trials.campaign._work import params_hash

    path = (logs / "b.mcap").resolve()
    st = path.stat()
    store = Store.open(tmp_path / "store", create=True)
    # the row a batch keeps for a log that vanished before its worker hashed it, and
    # that is back now with the size and time it had when the batch found it
    gone = error_rows(
        FileKey(str(path), "", st.st_size, st.st_mtime_ns),
        f"{path}: vanished before it was analysed",
        provenance={"params_hash": params_hash()},
    )
    store.write_fragment([gone])
    summary = run_batch([path], store, LocalEngine(1))
    assert (summary.analysed, summary.unchanged) == (1, 0)
    (run,) = store.read("runs").to_pylist()
    assert run["status"] == "ok" and run["content_hash"] == hash_file(path)
