"""`trial analyse`, `trial compare` and `trial info` through typer's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.support import written_logs as L
from tests.support.cli import invoke


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    short = ((0.0, 2.0), (2.0, 3.0))
    # A low gain keeps the design check passing whatever delay the synthetic angles show,
    # so that "good" has no failed check at all.
    calm = L.meta(E="1")
    return {
        "good": L.write(d / "good.mcap", L.Truth(duration_s=5.0, schedule=short), metadata=calm),
        "stuck": L.write(d / "stuck.mcap", L.Truth(duration_s=5.0, schedule=short, stuck=True)),
        "killed": L.write_unfinished(d / "killed.mcap", L.Truth(duration_s=5.0), keep_blocks=20),
    }


def test_analyse_prints_the_table(logs: dict[str, Path]) -> None:
    code, out, err = invoke("analyse", str(logs["good"]))
    assert code == 0, err
    assert "Steps" in out and "Checks" in out and "✔ pass" in out
    assert "2.00→3.00" in out


def test_analyse_json_to_a_file_and_to_stdout(logs: dict[str, Path], tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    code, _out, err = invoke("analyse", str(logs["good"]), "--json", str(target))
    assert code == 0, err
    doc = json.loads(target.read_text())
    assert doc["steps"][0]["to_bar"] == 3.0 and doc["log"]["ticks"] == 5000
    code, out, err = invoke("analyse", str(logs["good"]), "--json", "-")
    assert code == 0, err
    assert json.loads(out)["log"]["ticks"] == 5000  # stdout is pure JSON
    assert "Checks" in err  # the table went to stderr


def test_strict_exits_1_on_a_failed_check(logs: dict[str, Path]) -> None:
    code, out, _ = invoke("analyse", str(logs["stuck"]))
    assert code == 0 and "✘ fail" in out and "did not settle" in out
    code, _, _ = invoke("analyse", str(logs["stuck"]), "--strict")
    assert code == 1
    code, _, err = invoke("analyse", str(logs["good"]), "--strict")
    assert code == 0, err


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a log")
    for command in ("analyse", "info"):
        code, out, err = invoke(command, str(bad))
        assert code == 2
        assert err.strip() == f"error: {bad}: not an MCAP file (no MCAP magic at the start)"
        assert "Traceback" not in out + err
    code, _, err = invoke("analyse", str(tmp_path / "absent.mcap"))
    assert code == 2 and "no such file" in err
    code, _, err = invoke("analyse", str(tmp_path / "x.mcap"), "--json", str(tmp_path))
    assert code == 2


def test_json_target_that_cannot_be_written(logs: dict[str, Path], tmp_path: Path) -> None:
    code, _, err = invoke("analyse", str(logs["good"]), "--json", str(tmp_path / "no" / "r.json"))
    assert code == 2 and "cannot create it" in err and "Traceback" not in err


def test_compare_puts_logs_side_by_side(logs: dict[str, Path]) -> None:
    code, out, err = invoke("compare", str(logs["good"]), str(logs["stuck"]), "--json", "-")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["logs"] == [str(logs["good"]), str(logs["stuck"])]
    rows = {r["metric"]: r["values"] for r in doc["table"]}
    assert rows["step 2→3 bar settled"] == [True, False]
    assert rows["duration s"] == [pytest.approx(5.0)] * 2  # 5000 ticks at 1 kHz
    assert "good.mcap" in err and "stuck.mcap" in err
    code, _, err = invoke("compare", str(logs["good"]))
    assert code == 2 and "at least two logs" in err


def test_info_on_finished_and_unfinished_logs(logs: dict[str, Path]) -> None:
    code, out, err = invoke("info", str(logs["good"]))
    assert code == 0, err
    assert "/sprayer/state" in out and "5000" in out and "plan.toml" in out
    code, out, err = invoke("info", str(logs["killed"]), "--json", "-")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["log"]["finished"] is False and doc["log"]["ticks"] == 2000
    assert any("unfinished file" in w for w in doc["log"]["warnings"])
    assert {t["topic"]: t["messages"] for t in doc["topics"]}["/sprayer/state"] == 2000
    assert "UNFINISHED" in err


def test_analyse_writes_an_rrd(logs: dict[str, Path], tmp_path: Path) -> None:
    rrd = tmp_path / "out.rrd"
    code, _, err = invoke("analyse", str(logs["good"]), "--rrd", str(rrd))
    assert code == 0, err
    assert rrd.stat().st_size > 1000


def _foreign(path: Path) -> Path:
    """An MCAP file another tool wrote: JSON and ros2msg schemas on other topics."""
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-tool")
        pose = w.register_schema(name="Pose", encoding="jsonschema", data=b'{"type":"object"}')
        text = w.register_schema(name="std_msgs/msg/String", encoding="ros2msg", data=b"string s")
        c_pose = w.register_channel(topic="/robot/pose", message_encoding="json", schema_id=pose)
        c_text = w.register_channel(topic="/chatter", message_encoding="cdr", schema_id=text)
        t0 = 1_700_000_000_000_000_000
        for i in range(100):
            t = t0 + i * 10_000_000
            w.add_message(c_pose, log_time=t, publish_time=t, data=b'{"x": %d}' % i)
            if i % 10 == 0:
                cdr = b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00"
                w.add_message(c_text, log_time=t + 5, publish_time=t + 5, data=cdr)
        w.add_metadata("robot", {"name": "[/x] bot"})  # rich markup that must not be parsed
        w.finish()
    return path


def test_info_on_a_foreign_mcap_lists_what_it_holds(tmp_path: Path) -> None:
    path = _foreign(tmp_path / "other.mcap")
    code, out, err = invoke("info", str(path))
    assert code == 0, err
    assert "not a trial log: no /sprayer/state topic and no 'trial' metadata record" in out
    assert "/robot/pose" in out and "jsonschema/json" in out and "ros2msg/cdr" in out
    assert "[/x] bot" in out and "(0.990 s)" in out
    code, out, err = invoke("info", str(path), "--json", "-")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["trial_log"] is False and doc["log"] is None and doc["finished"] is True
    topics = {t["topic"]: t for t in doc["topics"]}
    assert topics["/robot/pose"]["messages"] == 100 and topics["/chatter"]["messages"] == 10
    assert topics["/robot/pose"]["schema"] == "Pose" and topics["/chatter"]["fields"] == ["s"]
    assert (topics["/chatter"]["start_time_ns"], topics["/chatter"]["end_time_ns"]) == (
        1_700_000_000_000_000_005,
        1_700_000_000_900_000_005,
    )
    assert doc["start_time_ns"] == 1_700_000_000_000_000_000
    assert doc["metadata_records"] == {"robot": {"name": "[/x] bot"}}
    code, out, err = invoke("analyse", str(path))
    assert code == 2 and out == ""
    assert err == f"error: {path}: no /sprayer/state topic; it has /chatter, /robot/pose\n"


def test_metadata_and_names_that_look_like_markup_are_shown_as_they_are(tmp_path: Path) -> None:
    # rich parses '[...]' in a plain str cell as a style tag: '[/x]' raised MarkupError
    meta = L.meta(note="[/x] [bold]", controller="[/x]")
    path = L.write(tmp_path / "[b]marked.mcap", L.Truth(duration_s=1.0), metadata=meta)
    for args in (["info"], ["analyse"], ["compare", str(path)]):
        code, out, err = invoke(args[0], str(path), *args[1:])
        assert code == 0, err
        assert "[/x]" in out and "Traceback" not in out + err
    assert "[b]marked.mcap" in invoke("compare", str(path), str(path))[1]
