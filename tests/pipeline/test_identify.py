"""Plant identification: `trial identify` on logs recorded from the bundled plan
`identify`, and `trial analyse --plant` with the file it writes."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from recorder.sim import PlantParams, SimSource
from tests.support.cli import invoke
from trials.plans import load_plan

#: Reduced plants with a pure delay, none of them the default: (Km, c0, c1, up, down).
PLANTS = {
    "slow-motor": (1.2, 2.0, 2.4, 0.15, 0.25),
    "fast-motor-slow-up": (2.4, 3.3, 3.3, 0.2, 0.12),
    "table2-dead-zone": (1.71, 2.72, 2.72, 0.06, 0.18),
}


def _record(path: Path, *sets: str, plan: str = "identify") -> Path:
    args = ["record", "--plan", plan, "-o", str(path)]
    for s in sets:
        args += ["--set", s]
    code, _, err = invoke(*args)
    assert code == 0, err
    return path


@pytest.mark.parametrize("name", list(PLANTS))
def test_identify_recovers_a_reduced_plant_with_a_pure_delay(name: str, tmp_path: Path) -> None:
    km, c0, c1, up, down = PLANTS[name]
    log = _record(
        tmp_path / "id.mcap",
        "plant.model=reduced",
        "plant.delay_model=pure",
        f"plant.Km_deg_per_vs={km}",
        f"plant.c0_v={c0}",
        f"plant.c1_v={c1}",
        f"plant.delay_up_s={up}",
        f"plant.delay_down_s={down}",
    )
    out = tmp_path / "plant.toml"
    code, stdout, err = invoke("identify", str(log), "-o", str(out))
    assert code == 0, err
    assert f"wrote {out}" in stdout and "pass: identified model predicts the pressure" in stdout
    doc = tomllib.loads(out.read_text(encoding="utf-8"))
    plant = doc["plant"]
    assert plant["Km_deg_per_vs"] == pytest.approx(km, rel=0.05)
    assert plant["c0_v"] == pytest.approx(c0, rel=0.05)
    assert plant["delay_up_s"] == pytest.approx(up, abs=0.010)
    assert plant["delay_down_s"] == pytest.approx(down, abs=0.010)
    # c1 is bracketed, not pinned: the true value lies in what the file says
    ident = doc["identified"]
    assert ident["c1_lower_v"] - 0.05 <= c1 <= ident["c1_upper_v"]
    assert ident["h_max_s"] == pytest.approx(max(up, down), abs=0.010)
    # every identified key has its uncertainty, and the fit is reported
    assert set(doc["uncertainty"]) >= {"Km_deg_per_vs", "c0_v", "c1_v", "delay_up_s"}
    assert doc["fit"]["pressure_fit_pct"] > 90.0
    # eq 20 from the simulator's valve angle: Table II's constants
    assert plant["alpha_sqrt_pa"] == pytest.approx(1590.0, rel=0.01)
    assert plant["gamma_deg"] == pytest.approx(-53.9, rel=0.01)
    # usable as a plan's plant: the identified plant can be simulated
    sets = [
        f"plant.{k}={v!r}" if isinstance(v, str) else f"plant.{k}={v}" for k, v in plant.items()
    ]
    sets = [s.replace("'", '"') for s in sets]
    src = SimSource(load_plan("identify", sets))
    assert src.metadata["delay_model"] == "pure" and src.metadata["plant"] == "reduced"
    PlantParams.from_overrides({k: v for k, v in plant.items() if k != "model"})


def test_a_play_is_told_from_a_delay(tmp_path: Path) -> None:
    """On the default full plant (a play) the dead time after a reversal is far longer
    than without one, and the file says so; the slowest one is h_max."""
    log = _record(tmp_path / "full.mcap")
    out = tmp_path / "plant.toml"
    code, stdout, err = invoke("identify", str(log), "-o", str(out))
    assert code == 0, err
    assert "warn: dead time: " in stdout and "a play or a compliance, not a transport" in stdout
    assert "warn: identified model predicts the pressure" in stdout  # a play is no delay
    doc = tomllib.loads(out.read_text(encoding="utf-8"))
    rev, same = doc["dead_time"]["down_reversal"], doc["dead_time"]["down_same"]
    assert rev["max_s"] > 2 * same["max_s"]
    assert doc["identified"]["h_max_s"] == pytest.approx(rev["max_s"])


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("plant")
    sets = ("plant.model=reduced", "plant.delay_model=pure")
    pulses = _record(d / "id.mcap", *sets, "plant.delay_up_s=0.1", "plant.delay_down_s=0.24")
    code, _, err = invoke("identify", str(pulses), "-o", str(d / "plant.toml"))
    assert code == 0, err
    loop = _record(d / "fig2.mcap", "plant.model=reduced", "duration_s=3", plan="paper-fig2")
    return {"pulses": pulses, "plant": d / "plant.toml", "loop": loop, "dir": d}


def test_analyse_with_an_identified_plant(identified: dict[str, Path]) -> None:
    out = identified["dir"] / "report.json"
    code, stdout, err = invoke(
        "analyse", str(identified["loop"]), "--plant", str(identified["plant"]), "--json", str(out)
    )
    assert code == 0, err
    design = json.loads(out.read_text(encoding="utf-8"))["design"]
    assert design["plant_delay_source"] == "identified: plant.toml"
    assert design["plant_delay_max_s"] == pytest.approx(0.24, abs=0.010)
    assert design["passes_theorem2_plant"] is False  # π/(2·0.24) = 6.5 < E = 7
    assert "Theorem 2 with the plant's delay" in stdout and "identified: plant.toml" in stdout
    # without --plant the backlash log declares no delay: no verdict, and why
    code, stdout, err = invoke("analyse", str(identified["loop"]), "--json", str(out), "--force")
    design = json.loads(out.read_text(encoding="utf-8"))["design"]
    assert design["plant_delay_source"] is None and "backlash" in design["plant_delay_reason"]


def test_identify_refuses_bad_input(identified: dict[str, Path], tmp_path: Path) -> None:
    code, _, err = invoke("identify", str(identified["loop"]), "-o", str(tmp_path / "p.toml"))
    assert code == 2 and "closed-loop log" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p.toml").exists()
    code, _, err = invoke("identify", str(identified["pulses"]), "-o", str(identified["plant"]))
    assert code == 2 and "exists; pass --force" in err
    code, _, err = invoke("identify", str(tmp_path / "none.mcap"), "-o", str(tmp_path / "p.toml"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nKm_deg_per_vs = 1.7\n", encoding="utf-8")
    code, _, err = invoke("analyse", str(identified["loop"]), "--plant", str(bad))
    assert code == 2 and "plant.delay_up_s" in err and len(err.strip().splitlines()) == 1
    bad.write_text("not toml = = 1", encoding="utf-8")
    code, _, err = invoke("analyse", str(identified["loop"]), "--plant", str(bad))
    assert code == 2 and "not a TOML file" in err
