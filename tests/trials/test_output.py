"""Outputs written whole or not at all (``trials.output``), and names that two recorders
started together never share (``LogWriter(unique=True)``, the default ``runs/`` names)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.loader import load, metadata_records
from recorder.record import record
from recorder.sim import SimSource
from recorder.writer import LogWriter
from trials.errors import OutputExistsError, OutputWriteError
from trials.output import replacing, write_bytes
from trials.plans import load_plan


def test_a_finished_output_takes_its_name_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    out = tmp_path / "report.json"
    write_bytes(out, b"{}\n", force=False)
    assert out.read_bytes() == b"{}\n"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]
    with pytest.raises(OutputExistsError):
        write_bytes(out, b"[]\n", force=False)
    write_bytes(out, b"[]\n", force=True)
    assert out.read_bytes() == b"[]\n"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


@pytest.mark.parametrize("exc", [ValueError("bad"), KeyboardInterrupt(), OSError(28, "full")])
def test_an_output_that_fails_halfway_leaves_nothing(tmp_path: Path, exc: BaseException) -> None:
    out = tmp_path / "a.rrd"
    expected = OutputWriteError if isinstance(exc, OSError) else type(exc)
    with pytest.raises(expected), replacing(out, force=False) as tmp:
        assert tmp.parent == tmp_path and tmp.exists()  # beside the target: one file system
        tmp.write_bytes(b"half")
        raise exc
    assert list(tmp_path.iterdir()) == []


def test_a_file_that_appears_meanwhile_is_kept_without_force(tmp_path: Path) -> None:
    out = tmp_path / "report.json"
    with pytest.raises(OutputExistsError), replacing(out, force=False) as tmp:
        tmp.write_bytes(b"mine")
        out.write_bytes(b"another process's")
    assert out.read_bytes() == b"another process's"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def _short_trial(duration_s: float = 0.2) -> SimSource:
    return SimSource(load_plan("paper-fig2", [f"duration_s={duration_s}"]))


def test_a_unique_writer_takes_the_next_free_name(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"someone else's")
    with pytest.raises(OutputExistsError):
        LogWriter(path, metadata={})
    first = record(_short_trial(), path, unique=True)
    second = record(_short_trial(), path, unique=True)
    assert [first.path.name, second.path.name] == ["run-2.mcap", "run-3.mcap"]
    assert path.read_bytes() == b"someone else's"
    for summary in (first, second):
        assert len(load(summary.path).state) == summary.ticks


def test_two_recorders_started_together_each_report_their_own_file(tmp_path: Path) -> None:
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "trials",
                "record",
                "--plan",
                "paper-fig2",
                "--duration",
                "0.5",
                "--seed",
                str(seed),
            ],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (11, 22)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    reported: dict[int, Path] = {}
    for seed, proc, (stdout, stderr) in zip((11, 22), procs, outs, strict=True):
        assert proc.returncode == 0, stderr
        (name,) = re.findall(r"-> (\S+\.mcap)$", stdout.strip())
        reported[seed] = tmp_path / name
    assert reported[11] != reported[22]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(
        p.name for p in reported.values()
    )
    for seed, path in reported.items():  # the file each names is the one it wrote
        assert metadata_records(path)["trial"]["seed"] == str(seed)


def test_only_the_regular_file_this_process_created_is_removed(tmp_path: Path) -> None:
    import os

    from trials.output import remove_own

    mine = tmp_path / "run.mcap"
    with mine.open("xb") as held:  # open, as a writer holds it: its inode is not reused
        created = os.fstat(held.fileno())
        other = tmp_path / "other"
        other.write_bytes(b"another process's file, put in its place")
        other.replace(mine)
        assert not remove_own(mine, created) and mine.exists()
    fifo = tmp_path / "fifo.mcap"  # stands in for a device such as /dev/full
    os.mkfifo(fifo)
    assert not remove_own(fifo, os.stat(fifo)) and fifo.exists()
    assert remove_own(mine, os.stat(mine)) and not mine.exists()


def test_a_link_stays_a_link_and_a_pipe_is_written_in_place(tmp_path: Path) -> None:
    import os
    import threading

    real = tmp_path / "real.json"
    real.write_bytes(b"old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_bytes(link, b"new", force=True)
    assert link.is_symlink() and real.read_bytes() == b"new"
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    write_bytes(fifo, b"through the pipe", force=True)
    reader.join(timeout=60)
    assert got == [b"through the pipe"] and fifo.exists() and not fifo.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.json", "link.json", "real.json"]
