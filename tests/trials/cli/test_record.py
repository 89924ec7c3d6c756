"""`trial record`, `trial plans`, `trial demo` through typer's CliRunner."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.support.cli import invoke
from tests.support.processes import free_port
from trials.contract import TOPIC_STATE
from trials.plans import bundled_plan_names, load_plan


def bad_input(*args: str) -> str:
    code, out, err = invoke(*args)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err + out
    return lines[0]


def summary_of(path: Path) -> tuple[dict[str, int], dict[str, str], str]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            c.topic: summary.statistics.channel_message_counts[c.id]
            for c in summary.channels.values()
        }
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["trial"]
        (plan,) = [
            a.data.decode() for a in reader.iter_attachments() if a.media_type == "application/toml"
        ]
    return counts, meta, plan


def test_record_writes_a_log_and_prints_one_summary_line(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    code, stdout, stderr = invoke(
        "record", "--plan", "paper-fig2", "--duration", "1.5", "-o", str(out), "--seed", "7"
    )
    assert code == 0, stderr
    (line,) = stdout.strip().splitlines()
    assert re.match(
        r"recorded 1500 ticks \(1\.500 s\), \d+ messages, [\d.]+ \w+ in [\d.]+ s -> ", line
    )
    assert line.endswith(str(out))
    counts, meta, plan_text = summary_of(out)
    assert counts[TOPIC_STATE] == 1500
    assert meta["seed"] == "7" and meta["plan"] == "paper-fig2"
    assert "duration_s = 1.5" in plan_text and "seed = 7" in plan_text


def test_set_overrides_reach_the_attached_plan(tmp_path: Path) -> None:
    out = tmp_path / "e30.mcap"
    code, _, stderr = invoke(
        "record", "-p", "paper-fig2", "--set", "controller.E=30", "--set", "duration_s=0.5",
        "-o", str(out),
    )  # fmt: skip
    assert code == 0, stderr
    counts, meta, plan_text = summary_of(out)
    assert counts[TOPIC_STATE] == 500
    assert float(meta["E"]) == 30.0 and "E = 30" in plan_text


def test_a_plan_file_is_recorded(tmp_path: Path) -> None:
    plan_file = tmp_path / "mine.toml"
    plan_file.write_text(load_plan("paper-fig2", ["duration_s=0.3"]).to_toml().replace(
        'name = "paper-fig2"', 'name = "mine"'
    ))  # fmt: skip
    out = tmp_path / "mine.mcap"
    code, _, stderr = invoke("record", "--plan", str(plan_file), "-o", str(out))
    assert code == 0, stderr
    assert summary_of(out)[1]["plan"] == "mine"


def test_default_output_goes_to_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, stdout, stderr = invoke("record", "--plan", "paper-fig2", "--duration", "0.2")
    assert code == 0, stderr
    (made,) = list((tmp_path / "runs").iterdir())
    assert re.fullmatch(r"paper-fig2-\d{8}-\d{6}\.\d{3}\.mcap", made.name)
    assert stdout.strip().endswith(str(Path("runs") / made.name))
    # Again at once (within the same second, or not): a new file, the first one kept.
    code, stdout, stderr = invoke("record", "--plan", "paper-fig2", "--duration", "0.2")
    assert code == 0, stderr
    assert len(list((tmp_path / "runs").iterdir())) == 2 and made.exists()


def test_existing_output_needs_force(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep me")
    line = bad_input("record", "--plan", "paper-fig2", "--duration", "0.1", "-o", str(out))
    assert "exists" in line and "--force" in line
    assert out.read_bytes() == b"keep me"
    code, _, _ = invoke(
        "record", "--plan", "paper-fig2", "--duration", "0.1", "-o", str(out), "--force"
    )
    assert code == 0 and summary_of(out)[0][TOPIC_STATE] == 100


def test_unknown_plan_lists_the_bundled_ones() -> None:
    line = bad_input("record", "--plan", "no-such-plan")
    for name in bundled_plan_names():
        assert name in line


def test_unknown_set_key_lists_the_valid_ones() -> None:
    line = bad_input("record", "--plan", "paper-fig2", "--set", "bogus=1")
    assert "bogus" in line and "duration_s" in line and "controller" in line
    line = bad_input("record", "--plan", "paper-fig2", "--set", "controller.Q=1")
    assert "controller.Q" in line and "controller.E" in line


def test_malformed_toml_names_the_file_and_line(tmp_path: Path) -> None:
    plan_file = tmp_path / "broken.toml"
    plan_file.write_text('name = "b"\nduration_s = 5\n[controller\nE = 7\n')
    line = bad_input("record", "--plan", str(plan_file))
    assert str(plan_file) in line and "line 3" in line


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--duration", "-1"), "--duration"),
        (("--duration", "0"), "--duration"),
        (("--set", "controller.E=-2"), "controller.E"),
        (("--set", "setpoint.schedule=[[0, 2], [1, 7.5]]"), "relief"),
        (("--seed", "-3"), "--seed"),
    ],
)
def test_out_of_range_values_are_one_line(
    tmp_path: Path, args: tuple[str, ...], needle: str
) -> None:
    out = tmp_path / "never.mcap"
    line = bad_input("record", "--plan", "paper-fig2", *args, "-o", str(out))
    assert needle in line
    assert not out.exists()


def test_inconsistent_source_options_are_one_line() -> None:
    assert "--plan" in bad_input("record")
    assert "--source can" in bad_input("record", "--plan", "paper-fig2", "--interface", "virtual")
    assert "--interface" in bad_input("record", "--source", "can")
    assert "--plan" in bad_input(
        "record", "--source", "can", "--set", "seed=1", "--interface", "v", "--channel", "c"
    )


def test_can_source_records_an_emulated_rig(tmp_path: Path) -> None:
    out = tmp_path / "can.mcap"
    args = ("record", "--source", "can", "--interface", "virtual", "--emulate",
            "--plan", "paper-fig2", "--duration", "0.5", "-o", str(out))  # fmt: skip
    if importlib.util.find_spec("recorder.can") is None:
        assert "CAN recording is not available" in bad_input(*args)
        return
    code, stdout, stderr = invoke(*args)
    assert code == 0, stderr
    assert stdout.startswith("recorded 500 ticks")
    counts, meta, plan_text = summary_of(out)
    assert meta["source"] == "can" and counts[TOPIC_STATE] == 500
    assert counts["/can/frames"] > 500 and "duration_s = 0.5" in plan_text
    assert "needs --channel" in bad_input("record", "--source", "can", "--interface", "socketcan")


def test_missing_output_directory_is_one_line(tmp_path: Path) -> None:
    line = bad_input(
        "record", "--plan", "paper-fig2", "--duration", "0.1", "-o", str(tmp_path / "no" / "x.mcap")
    )
    assert "cannot create" in line
    assert "is a directory" in bad_input("record", "--plan", "paper-fig2", "-o", str(tmp_path))


def test_connect_streams_to_a_live_viewer_while_recording(tmp_path: Path) -> None:
    if importlib.util.find_spec("pipeline.viewer") is None:
        line = bad_input("record", "--plan", "paper-fig2", "--view", "-o", str(tmp_path / "v.mcap"))
        assert "viewer" in line
        return
    rr = pytest.importorskip("rerun")
    server = rr.RecordingStream("test-viewer-server")
    url = server.serve_grpc(grpc_port=free_port())
    out = tmp_path / "live.mcap"
    code, _, stderr = invoke(
        "record", "--plan", "paper-fig2", "--duration", "1", "-o", str(out), "--connect", url
    )
    server.disconnect()
    assert code == 0, stderr
    assert "live view dropped" not in stderr  # the sink took every block and closed cleanly
    assert summary_of(out)[0][TOPIC_STATE] == 1000


def test_plans_lists_every_bundled_plan_with_its_description() -> None:
    code, stdout, _ = invoke("plans")
    assert code == 0
    lines = stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == bundled_plan_names()
    for name, ln in zip(bundled_plan_names(), lines, strict=True):
        plan = load_plan(name)
        assert plan.description and plan.description in ln
        assert f"{plan.duration_s:.1f} s" in ln
        assert f" {plan.plant_model}/{plan.controller_kind} " in ln


def test_demo_records_paper_fig2(tmp_path: Path) -> None:
    out_dir = tmp_path / "demo"
    code, stdout, stderr = invoke("demo", "-o", str(out_dir))
    assert code == 0, stderr
    log = out_dir / "paper-fig2.mcap"
    assert str(log) in stdout
    counts, meta, _ = summary_of(log)
    assert meta["plan"] == "paper-fig2" and counts[TOPIC_STATE] == load_plan("paper-fig2").ticks
    wrote = [Path(ln[len("wrote ") :]) for ln in stdout.splitlines() if ln.startswith("wrote ")]
    if importlib.util.find_spec("pipeline.analyse") is None:
        assert not wrote and "recorded only" in stdout
    else:
        report_path = out_dir / "paper-fig2.report.json"
        assert report_path in wrote and all(p.stat().st_size > 0 for p in wrote)
        statuses = [c["status"] for c in json.loads(report_path.read_text())["checks"]]
        counts = ", ".join(f"{statuses.count(s)} {s}" for s in ("pass", "warn", "fail"))
        assert f"analysis: {counts}" in stdout
    # A second demo into the same place does not overwrite silently.
    assert "--force" in bad_input("demo", "-o", str(out_dir))
