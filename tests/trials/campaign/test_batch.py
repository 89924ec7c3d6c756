"""``trial batch``: a folder of real logs (simulated, recorded with the project's
recorder) and damaged ones analysed into a campaign store; incremental runs, errors as
rows, bad stores, an interrupted batch that resumes."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TypeVar

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.analyse import analyse_file
from tests.support import simulated as C
from tests.support.cli import invoke
from tests.support.processes import batch_of_copies
from trials.campaign import Store
from trials.campaign._local import EngineFault, LocalEngine, Task
from trials.campaign._rows import FileKey, LogRows
from trials.campaign._schema import campaign_kind
from trials.campaign._work import analyse_log
from trials.campaign.batch import drain

_T = TypeVar("_T")

#: Columns that say when and how long, not what: they differ between two analyses.
_WHEN = ("analysed_at", "analysis_s")
#: Logs in the interrupted batches: enough that the batch is still running when signalled.
_COPIES = 12


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("campaign") / "logs"
    C.campaign(d)
    return d


def tables(store: Path) -> dict[str, pa.Table]:
    return {name: pq.read_table(store / f"{name}.parquet") for name in ("runs", "steps", "checks")}


def without_when(table: pa.Table) -> list[dict[str, object]]:
    return table.drop_columns([c for c in _WHEN if c in table.column_names]).to_pylist()


def test_batch_builds_the_store(folder: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    code, _out, err = invoke("batch", str(folder), "--store", str(store), "--workers", "1")
    assert code == 0, err
    assert (
        err.strip().splitlines()[-1].startswith("batch: 6 logs, 6 analysed, 0 unchanged, 3 errors")
    )
    manifest = json.loads((store / "store.json").read_text())
    assert manifest["format"] == "trial-campaign-store" and manifest["schema_version"] == 1
    t = tables(store)
    runs = {Path(r["path"]).name: r for r in t["runs"].to_pylist()}
    assert sorted(runs) == [
        "cut.mcap",
        "e5.mcap",
        "e7.mcap",
        "empty.mcap",
        "foreign.mcap",
        "slow.mcap",
    ]
    for bad in ("cut.mcap", "empty.mcap", "foreign.mcap"):
        assert runs[bad]["status"] == "error"
        assert runs[bad]["error"].startswith(runs[bad]["path"]) and "\n" not in runs[bad]["error"]
        assert runs[bad]["settling_time_s"] is None  # null, never 0
    good = runs["e7.mcap"]
    assert good["status"] == "ok" and good["error"] is None
    assert (good["plan"], good["controller"], good["E"]) == ("paper-fig2", "smc", 7.0)
    assert runs["e5.mcap"]["E"] == 5.0 and runs["slow.mcap"]["pump_rpm"] == 500.0
    assert (
        len(good["content_hash"]) == 32
        and good["size_bytes"] == (folder / "e7.mcap").stat().st_size
    )
    # the values are the report's
    doc = analyse_file(folder / "e7.mcap")[1].to_dict()
    assert good["loop_delay_s"] == doc["delay"]["loop_delay_s"]
    assert good["ripple_pp_bar"] == doc["pump"]["ripple_pp_bar"]
    assert good["duration_s"] == doc["log"]["duration_s"]
    statuses = [c["status"] for c in doc["checks"]]
    assert good["checks_passed"] == statuses.count("pass")
    assert good["checks_failed"] == statuses.count("fail")
    steps = [s for s in t["steps"].to_pylist() if s["path"] == good["path"]]
    assert [s["settling_time_s"] for s in steps] == [s["settling_time_s"] for s in doc["steps"]]
    assert good["step_count"] == len(steps) == len(doc["steps"])
    checks = [c for c in t["checks"].to_pylist() if c["path"] == good["path"]]
    assert [c["name"] for c in checks] == [c["name"] for c in doc["checks"]]
    # every table holds the log's key, and the error rows have no steps or checks
    assert set(t["steps"].column("path").to_pylist()) == {
        r["path"] for r in runs.values() if r["status"] == "ok"
    }
    assert not list((store / "fragments").glob("*.parquet"))


def test_a_pid_log_has_its_gains_as_columns(folder: Path, tmp_path: Path) -> None:
    """The issue's "gains" for either controller: a PID's were only inside metadata_json,
    so "did the new gains move the delay" needed JSON functions for a PID campaign."""
    pid = C.record_short(tmp_path / "pid.mcap", plan="paper-fig4", controller__kp_v_per_bar=3)
    store = tmp_path / "store"
    args = ["--store", str(store), "--workers", "1"]
    code, _out, err = invoke("batch", str(pid), str(folder / "e7.mcap"), *args)
    assert code == 0, err
    runs = {Path(r["path"]).name: r for r in tables(store)["runs"].to_pylist()}
    gains = ("kp_v_per_bar", "ki_v_per_bar_s", "kd_v_s_per_bar", "inner_kp_v_per_deg")
    assert [runs["pid.mcap"][g] for g in gains] == [3.0, 5.0, 0.0, 4.0]
    assert runs["pid.mcap"]["E"] is None
    assert [runs["e7.mcap"][g] for g in gains] == [None] * 4


def test_second_run_analyses_nothing_and_a_changed_log_replaces_its_rows(
    folder: Path, tmp_path: Path
) -> None:
    logs = tmp_path / "logs"
    shutil.copytree(folder, logs)
    store = tmp_path / "store"
    assert invoke("batch", str(logs), "--store", str(store), "--workers", "1")[0] == 0
    first = tables(store)
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--workers", "1")
    assert code == 0 and "0 analysed, 6 unchanged" in err
    again = tables(store)
    for name in first:
        assert again[name].to_pylist() == first[name].to_pylist()  # untouched, `when` too
    # a changed log (another run recorded under the same name) replaces its rows
    target = logs / "e5.mcap"
    target.unlink()
    C.record_short(target, controller__E=3, duration_s=5.0)
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--workers", "1")
    assert code == 0 and "1 analysed, 5 unchanged" in err
    after = tables(store)
    runs = {Path(r["path"]).name: r for r in after["runs"].to_pylist()}
    assert len(runs) == 6 and runs["e5.mcap"]["E"] == 3.0
    assert runs["e5.mcap"]["duration_s"] == pytest.approx(5.0, abs=0.01)
    key = runs["e5.mcap"]["content_hash"]
    mine = [s for s in after["checks"].to_pylist() if s["path"] == str(target)]
    assert mine and {s["content_hash"] for s in mine} == {key}
    # --force analyses everything again, to the same rows
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--workers", "1", "--force")
    assert code == 0 and "6 analysed, 0 unchanged" in err
    forced = tables(store)
    for name in after:
        assert without_when(forced[name]) == without_when(after[name])


def test_two_workers_give_the_store_of_one(folder: Path, tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    assert invoke("batch", str(folder), "--store", str(one), "--workers", "1")[0] == 0
    code, _out, err = invoke("batch", str(folder), "--store", str(two), "--workers", "2")
    assert code == 0, err
    a, b = tables(one), tables(two)
    for name in a:
        assert a[name].num_rows > 0
        assert without_when(a[name]) == without_when(b[name]), name


def test_strict_exits_1_when_a_log_failed(folder: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    code, _out, _err = invoke(
        "batch", str(folder / "e7.mcap"), "--store", str(store), "--strict", "--workers", "1"
    )
    runs = tables(store)["runs"].to_pylist()
    assert code == (1 if runs[0]["checks_failed"] else 0)
    code, _out, err = invoke(
        "batch", str(folder), "--store", str(store), "--strict", "--workers", "1"
    )
    assert code == 1, err  # three logs are errors


def test_bad_input_is_one_line_and_exit_2(folder: Path, tmp_path: Path) -> None:
    not_store = tmp_path / "photos"
    not_store.mkdir()
    (not_store / "cat.jpg").write_bytes(b"\xff\xd8")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "store.json").write_text('{"format": "something else"}')
    newer = tmp_path / "newer"
    newer.mkdir()
    (newer / "store.json").write_text('{"format": "trial-campaign-store", "schema_version": 99}')
    empty = tmp_path / "no_logs"
    empty.mkdir()
    cases = [
        (["batch", str(folder), "--store", str(not_store)], "not a campaign store"),
        (["batch", str(folder), "--store", str(foreign)], "not a campaign store manifest"),
        (["batch", str(folder), "--store", str(newer)], "newer"),
        (["batch", str(tmp_path / "nowhere"), "--store", str(tmp_path / "s")], "no such file"),
        (["batch", str(empty), "--store", str(tmp_path / "s")], "no .mcap logs"),
        (["batch", str(folder), "--store", str(tmp_path / "s"), "--workers", "0"], "at least 1"),
    ]
    for args, words in cases:
        code, _out, err = invoke(*args)
        assert code == 2, (args, err)
        assert words in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in not_store.iterdir()) == ["cat.jpg"]  # nothing written
    assert not (tmp_path / "s").exists()  # bad options are found before a store is made


def test_a_store_that_cannot_be_written_is_exit_3_and_keeps_the_old_tables(
    folder: Path, tmp_path: Path
) -> None:
    store = tmp_path / "store"
    args = ["--store", str(store), "--workers", "1"]
    assert invoke("batch", str(folder / "e7.mcap"), *args)[0] == 0
    before = tables(store)
    shutil.rmtree(store / "fragments")
    (store / "fragments").write_text("")  # results cannot be written now, as on a full disk
    code, _out, err = invoke("batch", str(folder / "e5.mcap"), *args)
    assert code == 3 and len(err.strip().splitlines()) == 1 and "cannot" in err, err
    after = tables(store)
    for name in before:
        assert after[name].to_pylist() == before[name].to_pylist()
    (store / "fragments").unlink()  # room again: the next run does the rest
    code, _out, err = invoke("batch", str(folder / "e5.mcap"), *args)
    assert code == 0 and "1 analysed, 0 unchanged" in err
    assert len(tables(store)["runs"]) == 2


def test_a_damaged_store_is_one_line(folder: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    assert invoke("batch", str(folder / "e7.mcap"), "--store", str(store), "--workers", "1")[0] == 0
    (store / "steps.parquet").unlink()
    (store / "steps.parquet").mkdir()
    code, _out, err = invoke("batch", str(folder / "e5.mcap"), "--store", str(store))
    assert code == 2 and "not a table file" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("table", ["steps", "checks", "runs"])
@pytest.mark.parametrize("work", [False, True], ids=["nothing to analyse", "a new log"])
def test_a_table_cut_short_stops_the_batch_before_its_work(
    folder: Path, tmp_path: Path, table: str, work: bool
) -> None:
    """A batch with nothing to analyse read only ``runs`` and exited 0 over a damaged
    ``steps`` or ``checks``; one with work found the damage at its last compaction, after
    analysing every log."""
    store = tmp_path / "store"
    args = ("--store", str(store), "--workers", "1")
    assert invoke("batch", str(folder / "e7.mcap"), *args)[0] == 0
    data = (store / f"{table}.parquet").read_bytes()
    (store / f"{table}.parquet").write_bytes(data[: len(data) // 2])
    logs = [str(folder / "e7.mcap"), *([str(folder / "e5.mcap")] if work else [])]
    code, _out, err = invoke("batch", *logs, *args)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{table}.parquet: unreadable table" in err
    assert not (store / "fragments").exists() or not any((store / "fragments").iterdir())


def test_a_log_that_vanished_is_an_error_row(tmp_path: Path) -> None:
    key = FileKey(str(tmp_path / "gone.mcap"), "0" * 32, 10, 0)
    rows = analyse_log(key, {"software_version": "x", "params_hash": "y"})
    assert rows.run["status"] == "error" and "vanished" in rows.run["error"]
    assert rows.steps == [] and rows.checks == []


def test_leftover_fragments_are_compacted_and_not_analysed_again(
    folder: Path, tmp_path: Path
) -> None:
    store_dir = tmp_path / "store"
    store = Store.open(store_dir, create=True)
    path = (folder / "e7.mcap").resolve()
    st = path.stat()
    from trials.campaign._work import params_hash
    from trials.campaign.batch import hash_file

    key = FileKey(str(path), hash_file(path), st.st_size, st.st_mtime_ns)
    rows = analyse_log(key, {"software_version": "0.1.0", "params_hash": params_hash()})
    store.write_fragment([rows])  # a batch killed right after its first fragment
    assert store.pending() == 1 and not (store_dir / "runs.parquet").exists()
    code, _out, err = invoke("batch", str(path), "--store", str(store_dir), "--workers", "1")
    assert code == 0 and "0 analysed, 1 unchanged" in err
    assert store.pending() == 0
    assert tables(store_dir)["runs"].to_pylist() == [rows.run]


def test_a_fragment_cut_short_is_removed_by_the_next_batch(folder: Path, tmp_path: Path) -> None:
    """A batch stopped between a fragment's parts (a full disk on its runs part, a kill)
    leaves parts without their runs part: they never count, and the next batch removes
    them (they stayed for good, in a folder said to be empty after a clean batch)."""
    store_dir = tmp_path / "store"
    args = ["--store", str(store_dir), "--workers", "1"]
    assert invoke("batch", str(folder / "e7.mcap"), *args)[0] == 0
    before = tables(store_dir)
    store = Store.open(store_dir)
    path = (folder / "e5.mcap").resolve()
    st = path.stat()
    key = FileKey(str(path), "", st.st_size, st.st_mtime_ns)
    store.write_fragment([analyse_log(key, {"software_version": "x", "params_hash": "y"})])
    fragments = store_dir / "fragments"
    (runs_part,) = fragments.glob("*.runs.parquet")
    runs_part.unlink()  # what the stopped batch did not write
    (fragments / f".{runs_part.name}.4242.tmp").write_bytes(b"PAR1")  # nor rename
    assert len(list(fragments.iterdir())) == 3 and store.pending() == 0
    code, _out, err = invoke("batch", str(folder / "e7.mcap"), *args)
    assert code == 0 and "0 analysed, 1 unchanged" in err, err
    assert list(fragments.iterdir()) == []
    after = tables(store_dir)
    for name in before:
        assert after[name].to_pylist() == before[name].to_pylist()


def _batch_past_its_first_fragment(
    folder: Path, tmp_path: Path, *, workers: int
) -> tuple[subprocess.Popen[str], Path, Path]:
    """A ``trial batch`` process over ``_COPIES`` copies of a log (copies are distinct logs
    to the store: their path is the key), once it has written its first fragment, and
    stopped (SIGSTOP, its workers too): the caller signals it, then ``_resume`` s it.

    It runs in short slices and is looked at only while stopped, so it cannot finish
    between the look that finds the fragment and the caller's signal (a whole batch of
    cheap logs did, on a loaded machine, when it ran free)."""
    logs, store, cmd = batch_of_copies(
        folder / "e7.mcap", tmp_path, _COPIES, "--workers", str(workers)
    )
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, text=True, env=os.environ.copy(), start_new_session=True
    )
    deadline = time.monotonic() + 300
    while True:
        os.killpg(proc.pid, signal.SIGSTOP)
        if list((store / "fragments").glob("*.runs.parquet")):
            return proc, logs, store
        assert proc.poll() is None, "the batch ended before its first fragment"
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            pytest.fail("no fragment written")
        _resume(proc)
        time.sleep(0.02)  # a slice: far less than the rest of the batch needs


def _resume(proc: subprocess.Popen[str]) -> None:
    os.killpg(proc.pid, signal.SIGCONT)


def _but_the_file(store: Path) -> list[dict[str, object]]:
    """The runs, less what tells copies of one log apart (path, mtime) and when."""
    return without_when(pq.read_table(store / "runs.parquet").drop_columns(["path", "mtime_ns"]))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_keeps_what_is_done_and_the_next_run_resumes(
    folder: Path, tmp_path: Path, signum: int
) -> None:
    """One worker analyses in the batch's own process, where the signal lands mid-log:
    that log is dropped, not stored as a failure (a SIGTERM once became a failed check
    of the log being analysed, and the batch went on to its end)."""
    proc, logs, store = _batch_past_its_first_fragment(folder, tmp_path, workers=1)
    proc.send_signal(signum)
    _resume(proc)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err  # 130 Ctrl-C, 143 SIGTERM
    assert "interrupted" in err and "Traceback" not in err
    kept = _but_the_file(store)
    assert 1 <= len(kept) < _COPIES
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--workers", "1")
    assert code == 0, err
    assert f"{_COPIES - len(kept)} analysed, {len(kept)} unchanged" in err
    every = _but_the_file(store)
    assert len(every) == _COPIES
    assert all(r == every[0] for r in every) and every[0]["status"] == "ok"
    assert kept == every[: len(kept)]  # copies of one log: each the same row


def _pool_workers(parent: int) -> list[int]:
    """The pids of the worker processes a ``trial batch`` started (spawned children
    running multiprocessing's spawn main, not its resource tracker)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if int(fields[1]) == parent and b"spawn_main" in cmdline:
            found.append(int(stat.parent.name))
    return found


def test_a_killed_worker_is_exit_3_and_the_next_run_resumes(folder: Path, tmp_path: Path) -> None:
    proc, logs, store = _batch_past_its_first_fragment(folder, tmp_path, workers=2)
    workers = _pool_workers(proc.pid)
    assert workers, "no pool worker found"
    os.kill(workers[0], signal.SIGKILL)  # as the kernel's OOM killer would
    _resume(proc)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    assert "worker process died" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    done = pq.read_table(store / "runs.parquet").num_rows
    assert 1 <= done < _COPIES
    # every log in flight failed with the pool, not only the first one looked at
    assert f"; {_COPIES - done} logs not done" in err
    code, _out, err = invoke("batch", str(logs), "--store", str(store), "--workers", "1")
    assert code == 0 and f"{_COPIES - done} analysed, {done} unchanged" in err


class _FirstCtrlC:
    """An engine whose run gives its results, then is stopped by Ctrl-C (as the local
    pool's is, in the process that runs the batch)."""

    def __init__(self, results: list[LogRows]) -> None:
        self.results = results

    def describe(self) -> str:
        return "results, then Ctrl-C"

    def close(self) -> None:
        pass

    def start(self, keys: int | None = None) -> None:
        pass

    def call(self, fn: Callable[[], _T]) -> _T:
        return fn()

    def run(self, keys: Sequence[object], provenance: dict[str, object]) -> Iterator[LogRows]:
        yield from self.results
        raise KeyboardInterrupt


def test_a_second_ctrl_c_while_the_last_results_are_written_keeps_them(
    folder: Path, tmp_path: Path
) -> None:
    """The second Ctrl-C of an impatient user lands while the first one's results are
    written (here: as the fragment's rows are laid out): they were lost."""
    path = (folder / "e7.mcap").resolve()
    st = path.stat()
    key = FileKey(str(path), "", st.st_size, st.st_mtime_ns)
    rows = analyse_log(key, {"software_version": "x", "params_hash": "y"})
    pressed: list[int] = []

    def parts_with_a_ctrl_c(result: LogRows) -> Mapping[str, Sequence[Mapping[str, object]]]:
        if not pressed:
            pressed.append(signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
        return campaign_kind().parts(result)

    kind = dataclasses.replace(campaign_kind(), parts=parts_with_a_ctrl_c)
    store = Store.open(tmp_path / "store", create=True, kind=kind)
    try:
        count, interrupted = drain(store, _FirstCtrlC([rows]), [key], {})
    except KeyboardInterrupt:
        pytest.fail("the second Ctrl-C stopped the last write")
    assert pressed and (count, interrupted) == (1, signal.SIGINT)
    assert store.read("runs").to_pylist() == [rows.run]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its reaper does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def test_the_workers_of_a_killed_batch_end_with_it(folder: Path, tmp_path: Path) -> None:
    """The batch killed (SIGKILL, as the OOM killer does): its pool workers waited on
    their task queue forever, each holding the pipeline in memory."""
    proc, _logs, _store = _batch_past_its_first_fragment(folder, tmp_path, workers=2)
    workers = _pool_workers(proc.pid)
    assert workers, "no pool worker found"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # stopped with the batch, as its resource tracker (it holds stderr too): go on
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGCONT)
    deadline = time.monotonic() + 60
    while any(_alive(pid) for pid in workers):
        if time.monotonic() > deadline:
            for pid in workers:
                os.kill(pid, signal.SIGKILL)
            pytest.fail("the workers outlived the batch")
        time.sleep(0.05)
    proc.communicate(timeout=60)  # its stderr, once the tracker has gone with them


def _kill_on_zero(key: int, _provenance: dict[str, object]) -> int:
    """Key 0 kills its worker (as the OOM killer would); the others never end by
    themselves: they are still in flight when the pool breaks."""
    if key == 0:
        os.kill(os.getpid(), signal.SIGKILL)
    while True:
        time.sleep(0.05)


def _no_warm_up() -> None:
    pass


def _not_killed(key: object, message: str, _provenance: object) -> object:
    raise AssertionError(f"{key}: {message}")


def test_a_dead_worker_counts_every_log_not_done() -> None:
    """Every task in flight fails with the pool at once; the message counted only the
    first one looked at (54 logs "not done" of 57 in a batch of 65 killed here)."""
    keys = list(range(10))
    engine = LocalEngine(2, task=Task(_kill_on_zero, _no_warm_up, _not_killed, "log"))
    done: list[int] = []
    with pytest.raises(EngineFault) as fault:
        done.extend(engine.run(keys, {}))
    assert done == []
    assert f"; {len(keys)} logs not done" in str(fault.value)


def test_a_log_analysed_with_other_parameters_is_analysed_again(
    folder: Path, tmp_path: Path
) -> None:
    store_dir = tmp_path / "store"
    args = ["--store", str(store_dir), "--workers", "1"]
    assert invoke("batch", str(folder / "e7.mcap"), *args)[0] == 0
    store = Store.open(store_dir)
    (run,) = store.read("runs").to_pylist()
    # as an older version (other stage defaults) would have left it
    store.write_fragment([LogRows({**run, "params_hash": "0" * 16}, [], [])])
    store.compact()
    code, _out, err = invoke("batch", str(folder / "e7.mcap"), *args)
    assert code == 0 and "1 analysed, 0 unchanged" in err
    (again,) = store.read("runs").to_pylist()
    assert again["params_hash"] == run["params_hash"]
    # the manifest's cache of the parameters' hash follows the code, not the store's rows
    code, _out, err = invoke("batch", str(folder / "e7.mcap"), *args)
    assert code == 0 and "0 analysed, 1 unchanged" in err
    manifest = json.loads((store_dir / "store.json").read_text())
    assert manifest["params_cache"]["params_hash"] == run["params_hash"]


def test_a_second_batch_on_a_store_in_use_is_refused(folder: Path, tmp_path: Path) -> None:
    store = Store.open(tmp_path / "store", create=True)
    with store.writing():  # as a batch still running would hold it
        code, _out, err = invoke("batch", str(folder / "e7.mcap"), "--store", str(store.root))
    assert code == 2 and "another trial batch" in err and len(err.strip().splitlines()) == 1
    assert not (store.root / "runs.parquet").exists()
    code, _out, err = invoke(
        "batch", str(folder / "e7.mcap"), "--store", str(store.root), "--workers", "1"
    )
    assert code == 0, err  # released
