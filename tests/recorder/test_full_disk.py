"""A disk that fills up, for real: a tmpfs of 1 MiB mounted for the test, filled to what
each test leaves free.

Every command that writes a file meets it the same way: one line on stderr, exit 3, and
no 0-byte or half-written file left (so the retry needs no --force). A recording keeps
what reached the disk, readable, and says so only when it is true. The commands run
in-process (the disk, not the process, is the subject).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipeline.loader import load
from tests.support.cli import run_in_process
from tests.support.processes import one_error_line


class SmallDisk:
    """A mounted tmpfs; :meth:`leave` fills it up to ``free_bytes`` of room."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.filler = path / ".filler"

    def free_bytes(self) -> int:
        st = os.statvfs(self.path)
        return st.f_bavail * st.f_frsize

    def leave(self, free_bytes: int) -> None:
        self.filler.unlink(missing_ok=True)
        room = self.free_bytes() - free_bytes
        if room > 0:
            self.filler.write_bytes(b"\0" * room)

    def files(self) -> list[str]:
        """What the commands left (the filler aside), hidden temporary files included."""
        return sorted(p.name for p in self.path.iterdir() if p != self.filler)


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[SmallDisk]:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (a disk that fills up) needs root")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount/umount on this system")
    mnt = tmp_path / "small-disk"
    mnt.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {res.stderr.strip()}")
    try:
        yield SmallDisk(mnt)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.fixture(scope="module")
def log(short_log: Path) -> Path:
    assert short_log.stat().st_size > 200 * 1024  # more than the room the tests leave
    return short_log


def test_repair_on_a_full_disk_is_one_line_exit_3_and_leaves_no_file(
    disk: SmallDisk, log: Path
) -> None:
    disk.leave(64 * 1024)
    out = disk.path / "fixed.mcap"
    res = run_in_process("repair", str(log), "-o", str(out), cwd=log.parent)
    one_error_line(res, 3, f"writing {out} failed", "No space left on device")
    assert disk.files() == []  # neither the output nor its temporary file
    disk.filler.unlink()  # room again: the retry needs no --force
    res = run_in_process("repair", str(log), "-o", str(out), cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert len(load(out).state) == len(load(log).state)
    assert disk.files() == ["fixed.mcap"]


@pytest.mark.parametrize(
    "args",
    [
        ["analyse", "{log}", "--json", "{out}"],
        ["info", "{log}", "--json", "{out}"],
        ["compare", "{log}", "{log}", "--json", "{out}"],
    ],
)
def test_a_json_report_on_a_full_disk_is_exit_3_and_leaves_no_file(
    disk: SmallDisk, log: Path, args: list[str]
) -> None:
    disk.leave(0)
    out = disk.path / "report.json"
    res = run_in_process(*(a.format(log=log, out=out) for a in args), cwd=log.parent)
    one_error_line(res, 3, f"writing {out} failed", "No space left on device")
    assert disk.files() == []


def test_a_recording_that_gets_no_chunk_onto_the_disk_leaves_no_file(disk: SmallDisk) -> None:
    disk.leave(0)
    out = disk.path / "run.mcap"
    res = run_in_process("record", "--plan", "paper-fig2", "--duration", "3", "-o", str(out),
                 cwd=disk.path)  # fmt: skip
    line = one_error_line(res, 3, "No space left on device", "nothing was recorded")
    assert "readable" not in line
    assert disk.files() == []


def test_a_recording_that_fills_the_disk_keeps_what_reached_it(disk: SmallDisk) -> None:
    disk.leave(200 * 1024)
    out = disk.path / "run.mcap"
    res = run_in_process("record", "--plan", "paper-fig2", "--duration", "3", "-o", str(out),
                 cwd=disk.path)  # fmt: skip
    one_error_line(res, 3, "No space left on device", f"trial info {out}")
    kept = load(out)  # readable up to its last whole chunk
    assert 0 < len(kept.state) < 3000
    assert kept.quality.warnings  # an unfinished file, and it says so


def test_regress_update_on_a_full_disk_writes_no_golden_cut_short(
    disk: SmallDisk, log: Path
) -> None:
    folder = disk.path / "logs"
    folder.mkdir()
    shutil.copy(log, folder / "run.mcap")
    disk.leave(0)
    res = run_in_process("regress", str(folder), "--update", cwd=disk.path)
    assert res.returncode == 3, res.stdout + res.stderr
    assert "error: writing" in res.stderr and "No space left on device" in res.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["run.mcap"]  # no golden, no temp
