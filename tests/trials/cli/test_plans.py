"""`trial plans NAME`, `trial record --plan run.mcap` (a log's plan again), and
`record --emulate` without `--interface`, through typer's CliRunner on real logs."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline.loader import attachments, load
from recorder.writer import write_log
from tests.support import written_logs as L
from tests.support.cli import invoke
from trials.contract import PLAN_ATTACHMENT_MEDIA_TYPE
from trials.controllers import DESIGN_KEYS
from trials.plans import bundled_plan_names, load_plan


def bad_input(*args: str) -> str:
    code, out, err = invoke(*args)
    assert code == 2, (out, err)
    (line,) = err.strip().splitlines()
    assert line.startswith("error: ") and "Traceback" not in out
    return line


def _keys(text: str) -> list[tuple[str, str]]:
    """The ``#   KEY=VALUE`` lines of `trial plans NAME`, defaults marked or not."""
    rows = []
    for line in text.splitlines():
        if line.startswith("#   "):
            key, _, value = line[4:].removesuffix("  (default)").partition("=")
            rows.append((key, value))
    return rows


def _attached_plan(path: Path) -> str:
    (text,) = [d.decode() for _n, m, d in attachments(path) if m == PLAN_ATTACHMENT_MEDIA_TYPE]
    return text


@pytest.mark.parametrize("name", bundled_plan_names())
def test_plans_name_prints_a_plan_file_and_every_key_set_takes(name: str) -> None:
    code, out, err = invoke("plans", name)
    assert code == 0 and err == ""
    plan = load_plan(name)
    assert tomllib.loads(out) == tomllib.loads(plan.to_toml())  # the keys are comments
    keys = _keys(out)
    assert {k for k, _ in keys} >= {"duration_s", "controller.kind", "setpoint.schedule"}
    assert {f"controller.{k}" for k in plan.controller} <= {k for k, _ in keys}
    # every key, set to the value shown, is accepted by --set and changes nothing
    again = load_plan(name, [f"{k}={v}" for k, v in keys])
    assert replace(again, raw={}) == replace(plan, raw={})


def test_plans_name_with_set_shows_the_effective_plan() -> None:
    code, out, _ = invoke("plans", "paper-fig2", "--set", "controller.E=30")
    assert code == 0
    assert tomllib.loads(out)["controller"]["E"] == 30
    assert ("controller.E", "30") in _keys(out)
    assert ("controller.u_max_v", "14.0") in _keys(out)  # a default the plan does not set
    assert "  (default)" in next(ln for ln in out.splitlines() if "controller.u_max_v" in ln)


def test_plans_bad_input_is_one_line() -> None:
    assert "unknown plan 'no-such'" in bad_input("plans", "no-such")
    assert "--set" in bad_input("plans", "--set", "controller.E=3")


def test_record_plan_of_a_log_runs_the_same_trial_again(tmp_path: Path) -> None:
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    code, _, err = invoke(
        "record", "--plan", "paper-fig2", "--set", "controller.E=20", "--duration", "0.4",
        "--seed", "5", "-o", str(first),
    )  # fmt: skip
    assert code == 0, err
    code, out, err = invoke("record", "--plan", str(first), "-o", str(second))
    assert code == 0, err
    assert out.startswith("recorded 400 ticks")
    assert _attached_plan(second) == _attached_plan(first)
    a, b = load(first), load(second)
    assert a.metadata["plan"] == b.metadata["plan"] == "paper-fig2"
    for column in ("pressure_bar", "voltage_v", "angle_meas_deg"):
        np.testing.assert_array_equal(a.state.columns[column], b.state.columns[column])
    code, out, _ = invoke("plans", str(second))  # and what it was
    assert code == 0 and ("controller.E", "20") in _keys(out) and ("seed", "5") in _keys(out)


def test_record_plan_of_a_log_takes_overrides(tmp_path: Path) -> None:
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    assert invoke("record", "--plan", "paper-fig2", "--duration", "0.2", "-o", str(first))[0] == 0
    code, _, err = invoke(
        "record", "--plan", str(first), "--set", "controller.E=9", "--duration", "0.3",
        "-o", str(second),
    )  # fmt: skip
    assert code == 0, err
    doc = tomllib.loads(_attached_plan(second))
    assert doc["controller"]["E"] == 9 and doc["duration_s"] == 0.3
    assert len(load(second).state) == 300


def test_a_log_without_a_plan_is_one_line(tmp_path: Path) -> None:
    rig = write_log(tmp_path / "rig.mcap", L.blocks(L.Truth(duration_s=0.2)), metadata=L.meta())
    assert not [m for _n, m, _d in attachments(rig) if m == PLAN_ATTACHMENT_MEDIA_TYPE]
    line = bad_input("record", "--plan", str(rig), "-o", str(tmp_path / "x.mcap"))
    assert "carries no plan" in line
    assert "carries no plan" in bad_input("plans", str(rig))
    assert not (tmp_path / "x.mcap").exists()


def test_emulate_without_interface_uses_the_virtual_bus(tmp_path: Path) -> None:
    out = tmp_path / "can.mcap"
    code, stdout, err = invoke(
        "record", "--source", "can", "--emulate", "--duration", "0.5", "-o", str(out)
    )
    assert code == 0, err
    assert stdout.startswith("recorded 500 ticks")
    log = load(out)
    assert log.metadata["source"] == "can" and len(log.state) == 500


def test_plans_name_lists_the_smc_s_design_keys_and_the_pid_none() -> None:
    _code, smc, _ = invoke("plans", "paper-fig2")
    (line,) = [ln for ln in smc.splitlines() if "design model" in ln]
    assert line.startswith("# and, the plant's own value unless set")
    assert all(f"controller.{k}" in line for k in DESIGN_KEYS)
    _code, fixed, _ = invoke("plans", "paper-fig2", "--set", "controller.design_c0_v=2.5")
    assert ("controller.design_c0_v", "2.5") in _keys(fixed)
    assert "controller.design_c0_v" not in next(
        ln for ln in fixed.splitlines() if "design" in ln and ln.startswith("# and")
    )
    _code, pid, _ = invoke("plans", "paper-fig4")
    assert "design" not in pid
