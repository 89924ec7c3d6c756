"""Outputs and arguments of the commands, as a user meets them: a log is never written
over (not even with --force when it is the command's own input), an existing output
needs --force, a bad argument is one line and exit 2, a full disk is one line and exit 3,
all checked before any slow work starts.

What a command checks and refuses runs in-process (``run_in_process``: the same exit
code and streams, without a process's ~2 s of imports); what only a process shows stays
one: usage errors (``trials.cli.main`` turns them into one line), ``trial`` alone, a
signal, JSON on the real stdout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from recorder.record import record
from recorder.sim import SimSource
from tests.support.cli import run_in_process
from tests.support.processes import one_error_line, run_trial
from trials.plans import load_plan


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("outputs") / "run.mcap"
    record(SimSource(load_plan("paper-fig2", ["duration_s=3"])), path)
    return path


@pytest.mark.parametrize(
    "args",
    [
        ["analyse", "{log}", "--rrd", "{log}", "--force"],
        ["analyse", "{log}", "--json", "{log}", "--force"],
        ["info", "{log}", "--json", "{log}", "--force"],
        ["view", "{log}", "--rrd", "{log}", "--force"],
        ["replay", "{log}", "--rrd", "{log}", "--force"],
    ],
)
def test_an_output_that_is_the_input_log_is_refused_even_with_force(
    log: Path, args: list[str]
) -> None:
    before = log.read_bytes()
    res = run_in_process(*(a.format(log=log) for a in args), cwd=log.parent)
    one_error_line(res, 2, "is the log being read")
    assert log.read_bytes() == before
    assert res.stdout == ""  # refused before the analysis ran


def test_existing_outputs_need_force_and_bad_folders_are_one_line(log: Path) -> None:
    report = log.parent / "report.json"
    report.write_text("{}")
    one_error_line(
        run_in_process("analyse", str(log), "--json", str(report), cwd=log.parent), 2, "exists"
    )
    assert report.read_text() == "{}"
    res = run_in_process("analyse", str(log), "--json", str(report), "--force", cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert report.read_text().startswith("{\n")
    rrd = log.parent / "a.rrd"
    rrd.write_bytes(b"x")
    one_error_line(
        run_in_process("analyse", str(log), "--rrd", str(rrd), cwd=log.parent), 2, "exists"
    )
    for bad, says in (
        ("/proc/trial-cannot.rrd", "cannot write it"),
        (str(log.parent / "no-such-folder" / "a.rrd"), "cannot create it"),
    ):
        res = run_in_process("analyse", str(log), "--rrd", bad, cwd=log.parent)
        one_error_line(res, 2, says)
        assert res.stdout == ""


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--from", "nan"], "--from nan: not a finite time"),
        (["--from", "inf"], "--from inf: not a finite time"),
        (["--from", "1e300"], "nothing to replay"),
        (["--to", "1e300", "--from", "1"], None),  # to the end
        (["--speed", "1e-300"], "--speed 1e-300: must be between"),
        (["--to", "-1"], "--to -1: the replay window ends after 0 s"),
        (["--to", "1", "--to", "2"], "give one end time"),
        (["--to", "can", "--to", "viewer"], "one replay target at a time"),
        (["--interface", "virtual", "--channel", "x"], "are for --to can"),
    ],
)
def test_replay_arguments(log: Path, extra: list[str], says: str | None) -> None:
    out = log.parent / "replay.rrd"
    args = ("replay", str(log), "--rrd", str(out), "--force", "--speed", "1000", *extra)
    res = run_in_process(*args, cwd=log.parent)
    if says is None:
        assert res.returncode == 0, res.stderr
        assert "replayed 1.999 s of log" in res.stdout
    else:
        one_error_line(res, 2, says)


# A full disk, for real, is in test_full_disk.py (a small tmpfs).


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["analyse", "{log}", "--json", "out.json", "--rrd", "out.json"], "given for two outputs"),
        (["analyse", "{log}", "--json", "out.json", "--rrd", "./out.json"], "given for two"),
        (["analyse", "{log}", "--rrd", "-"], "cannot go to stdout"),
        (["view", "{log}", "--rrd", "-"], "cannot go to stdout"),
        (["repair", "{log}", "-o", "-"], "-o -: a log cannot go to stdout"),
        (["repair", "{log}", "-o", "fixed.txt"], "give a file name ending in .mcap"),
        (["record", "--plan", "paper-fig2", "-o", "-"], "-o -: a log cannot go to stdout"),
        (["record", "--plan", "paper-fig2", "-o", "run.txt"], "give a file name ending in .mcap"),
    ],
)
def test_outputs_that_would_lose_or_hide_a_file_are_refused(
    log: Path, tmp_path: Path, args: list[str], says: str
) -> None:
    res = run_in_process(*(a.format(log=log) for a in args), cwd=tmp_path)
    one_error_line(res, 2, says)
    assert res.stdout == ""  # refused before any work
    assert list(tmp_path.iterdir()) == []  # no "-", no out.json, no run.txt


def test_json_to_stdout_still_goes_to_stdout_beside_an_rrd(log: Path, tmp_path: Path) -> None:
    res = run_trial("analyse", str(log), "--json", "-", "--rrd", "out.rrd", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("{")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]  # no temporary file


def test_a_bus_recorder_checks_its_output_before_it_listens(tmp_path: Path) -> None:
    out = tmp_path / "no-such-folder" / "bus.mcap"
    res = run_in_process("record", "--source", "can", "--interface", "udp_multicast", "--channel",
                 "239.255.1.1", "-o", str(out), cwd=tmp_path)  # fmt: skip
    one_error_line(res, 2, "does not exist")
    assert "listening" not in res.stderr


def test_a_log_without_samples_says_how_its_recording_ended(tmp_path: Path) -> None:
    import uuid

    import can

    import recorder.can as rcan
    from trials.errors import BusError

    channel = f"silent-{uuid.uuid4().hex[:8]}"

    def one_frame() -> None:  # the recorder waits for a first frame; then the bus goes quiet
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))

    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.01, idle_timeout_s=0.3,
        on_listening=one_frame,
    )  # fmt: skip
    out = tmp_path / "silent.mcap"
    with pytest.raises(BusError):
        record(src, out)
    res = run_in_process("info", str(out), cwd=tmp_path)
    one_error_line(res, 2, "no /sprayer/state", "the recording ended: BusFault: no traffic")


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--plan", "paper-fig2"], "add --emulate"),
        (["--bitrate", "-5"], "--bitrate -5: must be a positive"),
    ],
)
def test_bus_record_arguments_that_would_be_ignored_are_refused(
    tmp_path: Path, args: list[str], says: str
) -> None:
    res = run_in_process("record", "--source", "can", "--interface", "virtual", "--channel", "x",
                 "-o", str(tmp_path / "x.mcap"), *args, cwd=tmp_path)  # fmt: skip
    one_error_line(res, 2, says)
    assert not (tmp_path / "x.mcap").exists()


def test_emulate_without_its_bus_is_one_line(tmp_path: Path) -> None:
    for args in (["--interface", "udp_multicast"], ["--channel", "can0"], []):
        one_error_line(
            run_in_process("emulate", *args, cwd=tmp_path), 2, "--interface and --channel"
        )


#: Errors of the argument parser: ``trials.cli.main`` makes them one line, so only a
#: process shows it; the plan's own errors are the command's.
_PARSER_ERRORS = ("Invalid value for", "No such option", "No such command", "Missing argument")


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["record", "--duration", "abc"], "Invalid value for '--duration'"),
        (["record", "--bogus"], "No such option: --bogus"),
        (["nosuchcmd"], "No such command 'nosuchcmd'"),
        (["info"], "Missing argument"),
        (["record", "--plan", "paper-fig2", "--duration", "1e-9"], "shorter than one sample"),
        (["record", "--plan", "paper-fig2", "--duration", "1e12"], "at most 86400 s"),
        (["record", "--plan", "paper-fig2", "--set", "sample_rate_hz=1e9"], "at most 10000 Hz"),
        (["record", "--plan", "paper-fig2", "--speed", "1e-9"], "must be between"),
        (["record", "--plan", "paper-fig2", "--set", "name=../../x"], "name '../../x'"),
        (["record", "--plan", "paper-fig2", "--set", "name="], "name ''"),
    ],
)
def test_usage_and_plan_errors_are_one_line(tmp_path: Path, args: list[str], says: str) -> None:
    run = run_trial if says.startswith(_PARSER_ERRORS) else run_in_process
    one_error_line(run(*args, cwd=tmp_path), 2, says)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_a_plan_file_that_is_not_text_is_one_line(tmp_path: Path) -> None:
    plan = tmp_path / "binary.toml"
    plan.write_bytes(b"\xff\xfe\x00garbage")
    res = run_in_process("record", "--plan", str(plan), "--duration", "1", cwd=tmp_path)
    one_error_line(res, 2, "not UTF-8 text")


def _wait_for_first_chunk(path: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Until the growing log holds a whole chunk of state (what a reader would find)."""
    import time

    from pipeline.loader import load
    from trials.errors import TrialError

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the recorder ended before its first chunk"
        try:
            if path.exists() and len(load(path).state) > 0:
                return
        except (TrialError, OSError):
            pass  # not created yet, or no chunk yet
        time.sleep(0.05)
    raise AssertionError(f"no chunk in {path} after {timeout_s} s")


def test_a_planned_trial_stopped_by_a_signal_says_how_much_is_missing(tmp_path: Path) -> None:
    import signal

    out = tmp_path / "stopped.mcap"
    # Paced as live: the 30 s plan is still running long after its first chunk is on disk.
    cmd = [sys.executable, "-m", "trials", "record", "--plan", "paper-fig2", "--speed", "1",
           "-o", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_first_chunk(out, proc, timeout_s=120)  # a cold numba compile included
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    res = run_in_process("analyse", str(out), "--json", "-", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    import json

    doc = json.loads(res.stdout)
    (warning,) = [w for w in doc["log"]["warnings"] if "stopped by SIGTERM" in w]
    assert "the plan runs 30 s" in warning and "not recorded" in warning
    (check,) = [c for c in doc["checks"] if c["name"] == "Log complete"]
    assert check["status"] == "warn" and "stopped by SIGTERM" in check["detail"]


def test_compare_shows_a_damaged_log_and_tells_same_names_apart(log: Path) -> None:
    damaged = log.parent / "cut" / log.name
    damaged.parent.mkdir(exist_ok=True)
    damaged.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    res = run_in_process("compare", log.name, f"cut/{log.name}", cwd=log.parent)
    assert res.returncode == 0, res.stderr
    assert f"cut/{log.name}" in res.stdout  # the column titles differ
    assert f"warning: cut/{log.name}: unfinished file" in res.stderr


def test_a_dangling_link_is_an_existing_output(tmp_path: Path) -> None:
    link = tmp_path / "link.mcap"
    link.symlink_to(tmp_path / "nowhere.mcap")
    res = run_in_process("record", "--plan", "paper-fig2", "--duration", "1", "-o", str(link),
                 cwd=tmp_path)  # fmt: skip
    one_error_line(res, 2, "exists")


def test_trial_alone_shows_its_help_and_exits_0(tmp_path: Path) -> None:
    res = run_trial(cwd=tmp_path)
    assert res.returncode == 0 and "Usage" in res.stdout


def test_emulate_checks_its_bus_before_it_says_it_emulates(tmp_path: Path) -> None:
    res = run_in_process("emulate", "--interface", "nosuchif", "--channel", "x", cwd=tmp_path)
    one_error_line(res, 2, "unknown CAN interface 'nosuchif'")


def test_demo_checks_all_its_outputs_before_it_records(tmp_path: Path) -> None:
    earlier = tmp_path / "trial-demo" / "paper-fig2.report.json"
    earlier.parent.mkdir()
    earlier.write_text("{}")
    res = run_in_process("demo", cwd=tmp_path)
    one_error_line(res, 2, f"{earlier.relative_to(tmp_path)}: exists", "--force")
    assert earlier.read_text() == "{}"
    assert sorted(p.name for p in earlier.parent.iterdir()) == ["paper-fig2.report.json"]
