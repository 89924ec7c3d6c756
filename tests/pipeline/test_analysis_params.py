"""Analysis parameters from the command line: the parser (pipeline/analysis_params.py),
``--set`` / ``--params`` on analyse, compare, view and regress, and what the report says
about the parameters and the plant."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from pipeline.analyse import AnalysisParams
from pipeline.analysis_params import load_params, param_keys, with_overrides
from pipeline.regress import params_differ
from pipeline.report import Report
from tests.support import written_logs as L
from tests.support.cli import invoke
from tests.support.paths import SAMPLES
from trials.errors import AnalysisParamsError


def bad_input(*args: str) -> str:
    """Run a command that must refuse its input: exit 2, one line, no traceback."""
    code, _out, err = invoke(*args)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("params")
    truth = L.Truth(duration_s=5.0, schedule=((0.0, 2.0), (2.0, 3.0)))
    return L.write(d / "good.mcap", truth, metadata=L.meta(E="1"))


def _toml(value: Any) -> str:
    if value is None:
        return "none"
    return json.dumps(value if not isinstance(value, tuple) else list(value))


# -- the parser -------------------------------------------------------------------------


@pytest.mark.parametrize("key", param_keys())
def test_every_field_of_every_stage_takes_its_own_default(key: str) -> None:
    # Built from the dataclasses: each key parses back to the value it has, whatever its
    # type (float, int, bool, str, Literal, tuple, None).
    stage, name = key.split(".")
    default = getattr(getattr(AnalysisParams(), stage), name)
    assert with_overrides(AnalysisParams(), [f"{key}={_toml(default)}"]) == AnalysisParams()


def test_values_are_typed() -> None:
    p = load_params(
        overrides=[
            "settling.settling_frac=0.05",
            "settling.band_about=setpoint",
            "limit_cycle.band_hz=[0.2, 10]",
            "harmonics.orders=4",
            "design.lmi=false",
            "design.delta_max_v=1.5",
            "delay.ripple_hz=[23, 46]",
            "settling.lowpass_hz=none",
        ]
    )
    assert p.settling.settling_frac == 0.05 and p.settling.band_about == "setpoint"
    assert p.limit_cycle.band_hz == (0.2, 10.0) and isinstance(p.limit_cycle.band_hz[1], float)
    assert p.harmonics.orders == 4 and p.design.lmi is False and p.design.delta_max_v == 1.5
    assert p.delay.ripple_hz == (23.0, 46.0) and p.settling.lowpass_hz is None
    assert p.changed() == {
        "harmonics.orders": 4,
        "settling.settling_frac": 0.05,
        "settling.band_about": "setpoint",
        "settling.lowpass_hz": None,
        "delay.ripple_hz": [23.0, 46.0],
        "limit_cycle.band_hz": [0.2, 10.0],
        "design.delta_max_v": 1.5,
        "design.lmi": False,
    }


def test_an_unknown_key_lists_the_valid_ones() -> None:
    with pytest.raises(AnalysisParamsError) as bad_field:
        with_overrides(AnalysisParams(), ["settling.setling_frac=0.05"])
    assert "settling.setling_frac" in str(bad_field.value)
    for f in dataclasses.fields(AnalysisParams().settling):
        assert f"settling.{f.name}" in str(bad_field.value)
    with pytest.raises(AnalysisParamsError) as bad_stage:
        with_overrides(AnalysisParams(), ["setling.settling_frac=0.05"])
    for f in dataclasses.fields(AnalysisParams()):
        assert f.name in str(bad_stage.value)


@pytest.mark.parametrize(
    ("item", "says"),
    [
        ("settling.settling_frac=abc", "expected a number"),
        ("settling.settling_frac=2", "settling_frac"),  # the stage's own validation
        ("settling.settling_frac=nan", "finite"),
        ("settling.band_about=middle", "'final', 'setpoint'"),
        ("limit_cycle.band_hz=[1]", "expected 2 values"),
        ("limit_cycle.band_hz=5", "expected an array"),
        ("harmonics.orders=2.5", "expected an integer"),
        ("design.lmi=1", "true or false"),
        ("design.h_max_tolerance_s=none", "expected a number"),
        ("settling", "expected stage.key=value"),
    ],
)
def test_bad_values_are_refused_naming_the_key(item: str, says: str) -> None:
    with pytest.raises(AnalysisParamsError, match="--set") as exc:
        with_overrides(AnalysisParams(), [item])
    assert says in str(exc.value)


def test_a_params_file_then_set_on_top(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text('[settling]\nsettling_frac = 0.05\nband_about = "setpoint"\n', "utf-8")
    p = load_params(params_file=f, overrides=["settling.settling_frac=0.1"])
    assert p.settling.settling_frac == 0.1 and p.settling.band_about == "setpoint"
    f.write_text("settling_frac = 0.05\n", "utf-8")
    with pytest.raises(AnalysisParamsError, match="unknown key 'settling_frac'"):
        load_params(params_file=f)
    f.write_text("[settling\n", "utf-8")
    with pytest.raises(AnalysisParamsError, match="not valid TOML"):
        load_params(params_file=f)
    with pytest.raises(AnalysisParamsError, match="cannot read"):
        load_params(params_file=tmp_path / "absent.toml")


# -- the commands -----------------------------------------------------------------------


def test_analyse_set_reaches_the_stage_and_the_report(log: Path) -> None:
    code, out, err = invoke("analyse", str(log), "--json", "-")
    assert code == 0, err
    default = json.loads(out)
    code, out, err = invoke(
        "analyse", str(log), "--json", "-", "--set", "settling.settling_frac=0.05"
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["analysis"]["params"]["settling"]["settling_frac"] == 0.05
    assert doc["analysis"]["params_changed"] == {"settling.settling_frac": 0.05}
    assert default["analysis"]["params_changed"] == {}
    size = abs(doc["steps"][0]["to_bar"] - doc["steps"][0]["from_bar"])
    assert doc["steps"][0]["band_bar"] == pytest.approx(0.05 * size, rel=0.2)
    assert doc["steps"][0]["band_bar"] > 2 * default["steps"][0]["band_bar"]
    # The table says which band and which parameters it used.
    assert "band 5 % of the step" in err and "band 2 %" not in err
    assert "analysis parameters: settling.settling_frac=0.05" in err


def test_analyse_params_file(log: Path, tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[limit_cycle]\nband_hz = [0.2, 10.0]\n", "utf-8")
    code, out, err = invoke("analyse", str(log), "--json", "-", "--params", str(f))
    assert code == 0, err
    assert json.loads(out)["analysis"]["params"]["limit_cycle"]["band_hz"] == [0.2, 10.0]


@pytest.mark.parametrize("command", ["analyse", "compare", "view", "regress"])
def test_an_unknown_key_is_one_line_and_exit_2(command: str, log: Path, tmp_path: Path) -> None:
    args = {
        "analyse": [str(log)],
        "compare": [str(log), str(log)],
        "view": [str(log), "--rrd", str(tmp_path / "x.rrd")],
        "regress": [str(log.parent)],
    }[command]
    line = bad_input(command, *args, "--set", "settling.nope=1")
    assert "settling.settling_frac" in line  # the valid keys
    assert not (tmp_path / "x.rrd").exists()


def test_compare_analyses_every_log_with_the_same_params(log: Path, tmp_path: Path) -> None:
    other = shutil.copy(log, tmp_path / "other.mcap")
    out = tmp_path / "c.json"
    code, _, err = invoke(
        "compare", str(log), str(other), "--json", str(out), "--set", "steps.merge_s=0.1"
    )
    assert code == 0, err
    reports = json.loads(out.read_text())["reports"]
    assert [r["analysis"]["params"]["steps"]["merge_s"] for r in reports] == [0.1, 0.1]


# -- regress ------------------------------------------------------------------------------


def test_params_differ_names_each_key() -> None:
    golden = Report.from_dict(json.loads((SAMPLES / "paper-fig2.golden.json").read_text()))
    assert golden.analysis is not None

    def made_with(settling: dict[str, Any] | None) -> Report:
        if settling is None:
            return dataclasses.replace(golden, analysis=None)
        info = dataclasses.replace(golden.analysis, params={"settling": settling})  # type: ignore[arg-type]
        return dataclasses.replace(golden, analysis=info)

    a = made_with({"settling_frac": 0.02, "rise_limits": [0.1, 0.9]})
    b = made_with({"settling_frac": 0.05, "rise_limits": [0.1, 0.9]})
    assert params_differ(a, a) == []
    assert params_differ(a, b) == ["settling.settling_frac: golden 0.02, now 0.05"]
    c = made_with({"settling_frac": 0.02})
    assert params_differ(a, c) == ["settling.rise_limits: golden [0.1, 0.9], now absent"]
    assert params_differ(made_with(None), a) == ["the golden records no analysis parameters"]
    assert params_differ(made_with(None), made_with(None)) == []


def test_regress_compares_only_under_equal_params(log: Path, tmp_path: Path) -> None:
    folder = tmp_path / "samples"
    folder.mkdir()
    shutil.copy(log, folder / "good.mcap")
    code, _, err = invoke("regress", str(folder), "--update")
    assert code == 0, err
    golden = (folder / "good.golden.json").read_bytes()
    code, out, err = invoke("regress", str(folder))
    assert code == 0 and "0 metrics moved" in out, err

    # The same band under other parameters moves steps[*].band_bar: not a regression of
    # the analysis, and it must not be reported as one.
    code, out, err = invoke("regress", str(folder), "--set", "settling.settling_frac=0.05")
    assert code == 2, out + err
    assert "moved" not in err and "0 metrics moved" in out
    assert "1 not compared (other analysis parameters)" in out
    lines = err.strip().splitlines()
    assert lines == [
        "error: good.mcap: its golden was made under other analysis parameters "
        "(settling.settling_frac: golden 0.02, now 0.05): not compared (--update rewrites it)"
    ]
    assert (folder / "good.golden.json").read_bytes() == golden

    # On purpose: --update rewrites it under the new parameters, and then it compares.
    args = ("regress", str(folder), "--set", "settling.settling_frac=0.05")
    code, _, err = invoke(*args, "--update")
    assert code == 0, err
    code, out, err = invoke(*args)
    assert code == 0 and "0 metrics moved" in out, err


# -- which plant made a simulated log -----------------------------------------------------


def test_the_report_says_which_plant_made_a_simulated_log(tmp_path: Path) -> None:
    out = tmp_path / "c.mcap"
    code, _, err = invoke(
        "record", "--plan", "paper-fig2", "--duration", "1", "-o", str(out),
        "--set", "plant.delay_model=compliance", "--set", "plant.inertia_kg_m2=1.0",
    )  # fmt: skip
    assert code == 0, err
    code, text, err = invoke("analyse", str(out), "--json", str(tmp_path / "r.json"))
    assert code == 0, err
    plant = json.loads((tmp_path / "r.json").read_text())["log"]["plant"]
    assert plant["model"] == "full" and plant["delay_model"] == "compliance"
    assert plant["parameters"]["support_stiffness_nm_per_rad"] == 500.0
    assert "backlash_deg" not in plant["parameters"]
    assert plant["plan_plant"] == {"delay_model": "compliance", "inertia_kg_m2": 1.0}
    assert "plant: full, delay model compliance" in text
    assert "inertia_kg_m2=1" in text


def test_a_log_without_a_delay_model_shows_no_plant_line(log: Path) -> None:
    code, out, err = invoke("analyse", str(log), "--json", "-")
    assert code == 0, err
    plant = json.loads(out)["log"]["plant"]
    assert plant["delay_model"] is None and "plant:" not in err
