"""``trial batch --dask``: the same store, row for row, from a real LocalCluster and from
a real ``dask scheduler`` / ``dask worker`` pair on 127.0.0.1, as from one local worker;
a scheduler that does not answer is one line and exit 2."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.support import simulated as C
from tests.support.cli import invoke
from tests.support.processes import batch_of_copies
from trials.campaign import DaskEngine
from trials.campaign._dask import _run_task
from trials.campaign._local import EngineFault, Task

distributed = pytest.importorskip("distributed")

_WHEN = ("analysed_at", "analysis_s")
#: Logs in the batch whose scheduler is killed: more than the one worker has in flight.
_COPIES = 8


def rows(store: Path) -> dict[str, list[dict[str, object]]]:
    out = {}
    for name in ("runs", "steps", "checks"):
        t: pa.Table = pq.read_table(store / f"{name}.parquet")
        out[name] = t.drop_columns([c for c in _WHEN if c in t.column_names]).to_pylist()
    return out


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The logs and the store one local worker makes of them (the reference)."""
    root = tmp_path_factory.mktemp("dask")
    C.campaign(root / "logs")
    code, _out, err = invoke(
        "batch", str(root / "logs"), "--store", str(root / "one"), "--workers", "1"
    )
    assert code == 0, err
    return root / "logs", root / "one"


def test_a_local_cluster_gives_the_store_of_one_worker(
    campaign: tuple[Path, Path], tmp_path: Path
) -> None:
    logs, one = campaign
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        # None still serves the HTTP routes on 8787 (and warns, an error here, when another
        # cluster on the machine holds it): a port of the system's choosing instead.
        dashboard_address="127.0.0.1:0",
        host="127.0.0.1",
    ) as cluster:
        code, _out, err = invoke(
            "batch",
            str(logs),
            "--store",
            str(tmp_path / "dask"),
            "--dask",
            cluster.scheduler_address,
        )
    assert code == 0, err
    assert "6 analysed" in err
    assert rows(tmp_path / "dask") == rows(one)


#: Copies of one log: more than four a worker thread, so that the first tasks group them.
_GROUPED: Final = 20


class _TaskCount(distributed.diagnostics.plugin.SchedulerPlugin):  # type: ignore[misc]
    """The batch's tasks the scheduler saw."""

    def __init__(self) -> None:
        self.keys: set[str] = set()

    def transition(self, key: str, start: str, finish: str, *args: object, **kw: object) -> None:
        if str(key).startswith("trial-log-"):
            self.keys.add(str(key))


def test_small_logs_share_dask_tasks_and_give_the_store_of_one_worker(
    campaign: tuple[Path, Path], tmp_path: Path
) -> None:
    logs, _one = campaign
    copies, one, cmd = batch_of_copies(logs / "e7.mcap", tmp_path, _GROUPED, "--workers", "1")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ.copy())
    assert done.returncode == 0, done.stderr
    tasks = _TaskCount()
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, dashboard_address="127.0.0.1:0", host="127.0.0.1"
    ) as cluster:
        cluster.scheduler.add_plugin(tasks)
        code, _out, err = invoke(
            "batch",
            str(copies),
            "--store",
            str(tmp_path / "dask"),
            "--dask",
            cluster.scheduler_address,
        )
    assert code == 0, err
    assert f"{_GROUPED} analysed" in err
    assert 1 < len(tasks.keys) < _GROUPED  # several logs a task at first, one at the end
    assert rows(tmp_path / "dask") == rows(one)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def scheduler(pair: tuple[str, subprocess.Popen[bytes]]) -> str:
    """The address of a real ``dask scheduler`` with one ``dask worker``."""
    return pair[0]


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """A real ``dask scheduler`` and one ``dask worker`` (one thread), as processes: the
    scheduler's address and its process."""
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip("the dask command is not installed beside this python")
    info = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [
        subprocess.Popen(
            [
                str(dask_cli),
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                str(_free_port()),
                "--no-dashboard",
                "--dashboard-address",  # its HTTP routes even so: not on the fixed 8787
                "127.0.0.1:0",
                "--scheduler-file",
                str(info),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            cwd=tmp_path,
        )
    ]
    try:
        deadline = time.monotonic() + 120
        while not (info.exists() and info.stat().st_size):
            assert procs[0].poll() is None, "the scheduler exited"
            assert time.monotonic() < deadline, "the scheduler never wrote its address"
            time.sleep(0.05)
        address = json.loads(info.read_text())["address"]
        procs.append(
            subprocess.Popen(
                [
                    str(dask_cli),
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(tmp_path / "worker"),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=env,
                cwd=tmp_path,
            )
        )
        yield address, procs[0]  # the batch itself waits for the worker to join
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_a_scheduler_and_worker_pair_gives_the_store_of_one_worker(
    campaign: tuple[Path, Path], scheduler: str, tmp_path: Path
) -> None:
    logs, one = campaign
    store = tmp_path / "dask"
    cmd = [
        sys.executable,
        "-m",
        "trials",
        "batch",
        str(logs),
        "--store",
        str(store),
        "--dask",
        scheduler,
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=os.environ.copy())
    assert done.returncode == 0, done.stderr
    assert rows(store) == rows(one)


def test_a_scheduler_that_goes_away_mid_batch_is_one_line_and_exit_3(
    campaign: tuple[Path, Path], pair: tuple[str, subprocess.Popen[bytes]], tmp_path: Path
) -> None:
    """The scheduler killed once the batch has stored a first log: exit 3 with one line
    (dask's message of a lost connection has two, and its client logged a traceback while
    it closed), what was done kept."""
    address, scheduler_proc = pair
    logs, _one = campaign
    _copies, store, cmd = batch_of_copies(logs / "e7.mcap", tmp_path, _COPIES, "--dask", address)
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, text=True, env=os.environ.copy(), start_new_session=True
    )
    try:
        deadline = time.monotonic() + 300
        # Looked at only while stopped: two logs at most are in flight on the one worker,
        # so the batch has logs left to submit when the scheduler dies.
        while True:
            os.killpg(proc.pid, signal.SIGSTOP)
            if list((store / "fragments").glob("*.runs.parquet")):
                break
            assert proc.poll() is None, "the batch ended before its first fragment"
            assert time.monotonic() < deadline, "no fragment written"
            os.killpg(proc.pid, signal.SIGCONT)
            time.sleep(0.02)
        scheduler_proc.kill()
        scheduler_proc.wait()
        os.killpg(proc.pid, signal.SIGCONT)
        _out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    lines = err.strip().splitlines()
    assert proc.returncode == 3, err
    assert len(lines) == 1 and "lost the scheduler" in lines[0], err
    kept = pq.read_table(store / "runs.parquet").num_rows
    assert 1 <= kept < _COPIES
    assert f"{_COPIES - kept} logs not done" in lines[0]


def test_ctrl_c_while_waiting_for_a_worker_says_so(
    campaign: tuple[Path, Path], tmp_path: Path
) -> None:
    """A real scheduler with no worker: the batch waits (up to a minute) for one; Ctrl-C
    there exited 130 in silence (typer turns a KeyboardInterrupt into exit 130 unsaid)."""
    logs, _one = campaign
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip("the dask command is not installed beside this python")
    info = tmp_path / "scheduler.json"
    scheduler_cmd = [str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", "0"]
    scheduler_cmd += ["--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    sched = subprocess.Popen(
        [*scheduler_cmd, "--scheduler-file", str(info)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )
    proc: subprocess.Popen[str] | None = None
    try:
        deadline = time.monotonic() + 120
        while not (info.exists() and info.stat().st_size):
            assert sched.poll() is None and time.monotonic() < deadline, "no scheduler"
            time.sleep(0.05)
        address = json.loads(info.read_text())["address"]
        with distributed.Client(address, timeout=30, set_as_default=False) as probe:
            before = _clients(probe)
            cmd = [sys.executable, "-m", "trials", "batch", str(logs), "--store"]
            proc = subprocess.Popen(
                [*cmd, str(tmp_path / "store"), "--dask", address],
                stderr=subprocess.PIPE,
                text=True,
                env=os.environ.copy(),
            )
            while _clients(probe) <= before:  # connected: it waits for a worker now
                assert proc.poll() is None and time.monotonic() < deadline, "never connected"
                time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        sched.terminate()
        sched.wait(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["interrupted: nothing written"], err


def _clients(client: distributed.Client) -> int:
    """How many clients the scheduler of ``client`` has."""
    return int(client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.clients)))


def test_a_scheduler_that_does_not_answer_is_one_line(
    campaign: tuple[Path, Path], tmp_path: Path
) -> None:
    logs, _one = campaign
    store = tmp_path / "store"
    address = f"tcp://127.0.0.1:{_free_port()}"
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--dask", address)
    assert code == 2 and "does not answer" in err and len(err.strip().splitlines()) == 1
    assert not store.exists()  # no empty store left behind (store.json and .lock were)
    store.mkdir()
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--dask", address)
    assert code == 2 and list(store.iterdir()) == []  # an empty folder given stays one


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--dask", "localhost:8786"], "not a scheduler address"),
        (["--dask", "tcp://127.0.0.1:1", "--workers", "2"], "not both"),
    ],
)
def test_bad_dask_options(
    campaign: tuple[Path, Path], tmp_path: Path, args: list[str], words: str
) -> None:
    logs, _one = campaign
    code, _out, err = invoke("batch", str(logs), "--store", str(tmp_path / "s"), *args)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1


#: 512 kB arrays (a 30 s log's column is 240 kB; numpy asks huge pages from 4 MB on)
#: allocated and freed in turn: each a fresh mmap (128 pages faulted in) under dask's
#: MALLOC_TRIM_THRESHOLD_, the same heap block again once that is undone.
_ARRAYS = 32
_PAGES_EACH = (512 << 10) // 4096
#: A prepared worker faults in a heap's worth once (a first array or two), not each one.
_FEW = _ARRAYS * _PAGES_EACH // 4


def _faults_of_freed_arrays(_key: object = None, _provenance: object = None) -> int:
    """Minor page faults of allocating (and filling) ``_ARRAYS`` arrays in turn."""
    import resource

    import numpy as np

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(_ARRAYS):
        block = np.ones(_PAGES_EACH * 512)  # float64: 512 a page
        del block
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def _no_warm_up() -> None:
    pass


def _never_killed(key: object, message: str, _provenance: object) -> object:
    raise AssertionError(f"{key}: {message}")


_PROBE: Final = Task(_faults_of_freed_arrays, _no_warm_up, _never_killed, "probe")


def test_the_engine_gives_a_dask_worker_back_its_reuse_of_freed_memory() -> None:
    """A nanny's MALLOC_TRIM_THRESHOLD_ makes every large array a fresh mmap (the cause of
    the dask workers' 1.4x CPU a log); the engine undoes it in every worker: those it
    prepares when it connects, and one that restarted (prepared by its first task)."""
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, dashboard_address=":0", host="127.0.0.1"
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        env = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
        assert set(env.values()) == {"65536"}, "dask's nanny no longer sets it: see _dask.py"
        workers = list(env)
        raw = [client.submit(_faults_of_freed_arrays, workers=[w], pure=False) for w in workers]
        assert min(client.gather(raw)) >= _ARRAYS * _PAGES_EACH * 0.9

        engine = DaskEngine(cluster.scheduler_address, task=_PROBE)
        prepared = list(engine.run(list(range(6)), {}))
        assert len(prepared) == 6 and max(prepared) < _FEW

        client.restart()  # fresh worker processes, not prepared by any client.run
        workers = list(client.scheduler_info(n_workers=-1)["workers"])  # their new addresses
        assert len(workers) == 2
        again = [
            client.submit(_run_task, _PROBE, [0], {}, workers=[w], pure=False) for w in workers
        ]
        assert max(faults for [faults] in client.gather(again)) < _FEW


#: The key whose task kills its worker (a real SIGKILL to the worker process).
_KILLER: Final = 1


def _kill_on_one(key: int, provenance: dict[str, str]) -> int:
    with open(provenance["tally"], "a") as fh:  # each run of a key, wherever it ran
        fh.write(f"{key}\n")
    if key == _KILLER:
        os.kill(os.getpid(), signal.SIGKILL)
    return key * 10


def _killed_key(key: int, message: str, _provenance: object) -> tuple[int, str]:
    return key, message


def _one_byte(_key: int) -> int:
    return 1


_KILLING: Final = Task(_kill_on_one, _no_warm_up, _killed_key, "key", _one_byte)


def test_a_key_that_kills_its_worker_in_a_group_is_found_alone(tmp_path: Path) -> None:
    """Small keys share a task; when one of them kills its worker on every try, each key of
    that group is run alone again: the culprit becomes its ``killed`` result, the others
    their own results, each key exactly once among the results."""
    import dask

    tally = tmp_path / "tally"
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, dashboard_address=":0", host="127.0.0.1"
        ) as cluster,
    ):
        engine = DaskEngine(cluster.scheduler_address, task=_KILLING)
        keys = list(range(12))  # 12 // (4 x 1 thread): the first task takes keys 0, 1, 2
        results = list(engine.run(keys, {"tally": str(tally)}))
    killed = [r for r in results if isinstance(r, tuple)]
    assert len(killed) == 1 and killed[0][0] == _KILLER and "killed its dask" in killed[0][1]
    assert sorted(r for r in results if not isinstance(r, tuple)) == [
        k * 10 for k in keys if k != _KILLER
    ]
    runs = [int(line) for line in tally.read_text().split()]
    # key 0 ran in the group (before key 1 killed it) and again alone
    assert runs.count(0) == 2 and runs.count(_KILLER) == 2


def _warm_fails() -> None:
    raise ImportError("No module named 'pipeline'")


def _never_runs(key: int, _provenance: object) -> int:
    raise AssertionError(key)


_UNPREPARED: Final = Task(_never_runs, _warm_fails, _killed_key, "key", _one_byte)


def test_a_worker_that_cannot_warm_up_is_one_engine_fault() -> None:
    """A worker without the pipeline (another environment on a cluster) fails the warm-up
    of its first task: one line, not the worker's traceback."""
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, dashboard_address=":0", host="127.0.0.1"
    ) as cluster:
        engine = DaskEngine(cluster.scheduler_address, task=_UNPREPARED)
        with pytest.raises(EngineFault) as caught:
            list(engine.run([1, 2, 3], {}))
    message = str(caught.value)
    assert "ImportError: No module named 'pipeline'" in message and "\n" not in message


def _hash_fails() -> str:
    raise ModuleNotFoundError("No module named 'trials'")


def test_a_worker_that_cannot_compute_the_parameters_hash_is_one_engine_fault() -> None:
    """``call`` runs the parameters' hash on a worker: its failure there (another
    environment) was the worker's traceback in the ``trial`` process."""
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, dashboard_address=":0", host="127.0.0.1"
    ) as cluster:
        engine = DaskEngine(cluster.scheduler_address, task=_UNPREPARED)
        engine.connect()
        try:
            with pytest.raises(EngineFault) as caught:
                engine.call(_hash_fails)
        finally:
            engine.close()
    message = str(caught.value)
    assert "ModuleNotFoundError: No module named 'trials'" in message and "\n" not in message
