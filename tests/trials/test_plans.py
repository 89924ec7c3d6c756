"""trials.plans: bundled plans, --set overrides, validation with one clear message."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trials.controllers import REQUIRED
from trials.errors import PlanError
from trials.plans import (
    CONTROLLER_KEYS,
    RELIEF_PRESSURE_BAR,
    apply_overrides,
    bundled_plan_names,
    load_plan,
    parse_plan,
)

MINIMAL = {"duration_s": 10.0}


def test_the_issue_s_bundled_plans_exist_and_load() -> None:
    names = bundled_plan_names()
    assert names == sorted(names)
    assert {"paper-fig2", "paper-fig3", "paper-fig4", "site-specific", "theorem2"} <= set(names)
    for name in names:
        plan = load_plan(name)
        assert plan.name == name and plan.description
        assert plan.ticks == round(plan.duration_s * plan.sample_rate_hz)


def test_paper_fig2_is_the_paper_s_trial() -> None:
    plan = load_plan("paper-fig2")
    assert plan.plant_model == "full" and plan.controller_kind == "smc"
    assert (plan.controller["E"], plan.controller["a"], plan.controller["h_hat_s"]) == (7, 10, 0)
    levels = [p for _t, p in plan.setpoint_schedule]
    assert levels == [2.0, 3.0, 2.0]


@pytest.mark.parametrize("name", bundled_plan_names())
def test_to_toml_round_trips(name: str, tmp_path: Path) -> None:
    plan = load_plan(name)
    text = plan.to_toml()
    assert tomllib.loads(text) == dict(plan.raw)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    again = load_plan(str(path))
    assert again == plan


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=30))
def test_any_string_survives_to_toml(text: str) -> None:
    plan = parse_plan({**MINIMAL, "description": text, "plant": {"note": text}})
    assert tomllib.loads(plan.to_toml()) == dict(plan.raw)


def test_a_file_and_a_bundled_name_give_the_same_plan(tmp_path: Path) -> None:
    bundled = load_plan("paper-fig3")
    path = tmp_path / "copy.toml"
    path.write_text(bundled.to_toml())
    assert load_plan(str(path)) == bundled


def test_overrides_set_values_by_dotted_key_and_parse_toml_values() -> None:
    plan = load_plan(
        "paper-fig2",
        [
            "controller.E=30",
            "duration_s=2.5",
            "setpoint.schedule=[[0, 2], [1, 4.5]]",
            "controller.sign_zero=one",  # not TOML: taken as a string
            "description=two words",
        ],
    )
    assert plan.controller["E"] == 30 and plan.duration_s == 2.5
    assert plan.setpoint_schedule == ((0.0, 2.0), (1.0, 4.5))
    assert plan.controller["sign_zero"] == "one" and plan.description == "two words"
    assert load_plan("paper-fig2").controller["E"] == 7  # bundled plan untouched


def test_apply_overrides_does_not_touch_the_document() -> None:
    doc = {"duration_s": 1.0, "controller": {"E": 7.0}}
    out = apply_overrides(doc, ["controller.E=9", "seed=3"])
    assert doc == {"duration_s": 1.0, "controller": {"E": 7.0}}
    assert out == {"duration_s": 1.0, "controller": {"E": 9}, "seed": 3}


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("bogus=1", "unknown key; valid: controller, description, duration_s"),
        ("a.b.c=1", "at most one dot"),
        ("noequals", "expected key=value"),
        ("=3", "expected key=value"),
        ("duration_s.x=1", "duration_s is not a table"),
        ("controller.Q=1", "controller.Q is not a key of a smc controller; valid: controller.kind"),
        ("noise.loud=1", "unknown key noise.loud; valid: noise.pressure_sd_bar"),
        ("controller=5", "[controller] must be a table"),
    ],
)
def test_bad_overrides_say_which_key_and_what_is_valid(override: str, needle: str) -> None:
    with pytest.raises(PlanError) as info:
        load_plan("paper-fig2", [override])
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({}, "duration_s: expected a number"),
        ({"duration_s": -1.0}, "duration_s: must be > 0"),
        ({"duration_s": 0}, "duration_s: must be > 0"),
        ({"duration_s": math.inf}, "must be finite"),
        ({**MINIMAL, "seed": -1}, "seed: expected a non-negative integer"),
        ({**MINIMAL, "seed": True}, "seed: expected a non-negative integer"),
        ({**MINIMAL, "sample_rate_hz": 0}, "sample_rate_hz: must be > 0"),
        ({**MINIMAL, "plant": {"model": "quantum"}}, "plant.model 'quantum'; valid: full, reduced"),
        ({**MINIMAL, "controller": {"kind": "mpc"}}, "valid: smc, pid, open_loop"),
        ({**MINIMAL, "controller": {"E": -0.1}}, "controller.E: must be >= 0"),
        ({**MINIMAL, "controller": {"E": "7"}}, "controller.E: expected a number"),
        ({**MINIMAL, "controller": {"u_max_v": 0}}, "controller.u_max_v: must be > 0"),
        ({**MINIMAL, "controller": {"sign_zero": "half"}}, "expected 'zero' or 'one'"),
        ({**MINIMAL, "controller": {"kind": "pid"}}, "controller.kp_v_per_bar is required"),
        ({**MINIMAL, "setpoint": {"schedule": [[0, 2], [5, 7.0]]}}, "relief valve opens at 7"),
        ({**MINIMAL, "setpoint": {"schedule": [[0, -0.5]]}}, "outside [0, 7) bar"),
        ({**MINIMAL, "setpoint": {"schedule": [[1, 2]]}}, "first entry must be at time 0"),
        ({**MINIMAL, "setpoint": {"schedule": [[0, 2], [0, 3]]}}, "times must increase strictly"),
        ({**MINIMAL, "setpoint": {"schedule": [[0, 2, 3]]}}, "expected [time_s, value]"),
        ({**MINIMAL, "setpoint": {"schedule": []}}, "non-empty list"),
        ({**MINIMAL, "nozzles": {"sections": 33}}, "nozzles.sections: expected an integer 1..32"),
        (
            {**MINIMAL, "nozzles": {"sections": 3, "schedule": [[0, 8]]}},
            "not an integer 0..7 for 3 sections",
        ),
        ({**MINIMAL, "pump": {"schedule": [[0, 0]]}}, "0 rpm at 0 s must be > 0"),
        ({**MINIMAL, "noise": {"pressure_sd_bar": -1}}, "noise.pressure_sd_bar: must be >= 0"),
        ({**MINIMAL, "extra": 1}, "unknown key 'extra'"),
    ],
)
def test_invalid_plans_are_one_clear_line(doc: dict[str, object], needle: str) -> None:
    with pytest.raises(PlanError) as info:
        parse_plan(doc, origin="my.toml")
    message = str(info.value)
    assert message.startswith("my.toml: ") and needle in message, message
    assert "\n" not in message


def test_relief_pressure_is_the_paper_s_7_bar() -> None:
    assert RELIEF_PRESSURE_BAR == 7.0
    plan = parse_plan({**MINIMAL, "setpoint": {"schedule": [[0, 6.99]]}})
    assert plan.setpoint_schedule == ((0.0, 6.99),)


def test_defaults_fill_every_controller_key() -> None:
    for kind, spec in CONTROLLER_KEYS.items():
        required = {k: 1.0 for k, v in spec.items() if v is REQUIRED}
        plan = parse_plan({**MINIMAL, "controller": {"kind": kind, **required}})
        # a design key left to the plant's value is not in the table (None is not TOML)
        assert set(plan.controller) == {k for k, v in spec.items() if v is not None}


def test_malformed_toml_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nduration_s = 3\nseed = = 2\n')
    with pytest.raises(PlanError, match=r"bad\.toml: malformed TOML: .*line 3"):
        load_plan(str(path))


def test_unknown_name_and_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(PlanError, match=r"unknown plan 'fig9'.*paper-fig2"):
        load_plan("fig9")
    with pytest.raises(PlanError, match=r"missing\.toml: cannot read plan"):
        load_plan(str(tmp_path / "missing.toml"))
