"""Stage 7, the design check, against values computed by hand from Table II."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.stages._check import Status
from pipeline.stages.design import DesignParams, PlantDelay, design_check, lmi31_max_gain
from tests.support.ripple_logs import TABLE2_META


def _status(d, name: str) -> Status:  # type: ignore[no-untyped-def]
    return next(c.status for c in d.checks() if c.name.startswith(name))


def test_table2_design_passes_theorem2_with_its_own_h_max() -> None:
    d = design_check(TABLE2_META)
    assert d.applies and d.E == 7.0 and d.h_max_s == 0.2
    assert d.bound_theorem1 == pytest.approx(5.0)  # 1/0.2
    assert d.bound_theorem2 == pytest.approx(7.853981634)  # π/0.4: the paper's "E = 7.85"
    assert d.m1_deg_s == pytest.approx(6.84 - 1.71 * 2.72)  # = 2.1888 °/s > 0
    assert d.max_delay_theorem2_s == pytest.approx(math.pi / 14)  # 0.2244 s
    # Δ_max = 0 by default (explicit, reported): Theorem 4 reduces to Theorem 2.
    assert d.delta_max_v == 0.0 and d.bound_theorem4 == pytest.approx(d.bound_theorem2)
    doc = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert doc["passes_theorem2"] is True and doc["passes_theorem1"] is False
    assert doc["m1_positive"] is True
    assert _status(d, "Theorem 2:") is Status.PASS
    assert _status(d, "Theorem 1") is Status.WARN  # conservative, not decisive
    assert _status(d, "m1") is Status.PASS


def test_the_closed_loop_lag_gets_no_theorem2_verdict() -> None:
    """Stage 3's lag (0.133 s on paper-fig2) is not the plant's delay: carried, not judged."""
    d = design_check(TABLE2_META, closed_loop_lag_s=0.23)
    assert d.closed_loop_lag_s == 0.23 and d.to_dict()["closed_loop_lag_s"] == 0.23
    assert not any("0.230" in c.detail for c in d.checks())
    plant = next(c for c in d.checks() if c.name == "Theorem 2 with the plant's delay")
    assert plant.status is Status.SKIP and "identify the plant" in plant.detail


def test_the_plant_delay_the_metadata_declares_voids_the_design() -> None:
    meta = {**TABLE2_META, "delay_model": "pure", "delay_up_s": "0.15", "delay_down_s": "0.227"}
    d = design_check(meta, closed_loop_lag_s=0.133)
    assert d.bound_theorem2_plant == pytest.approx(math.pi / 0.454)  # 6.92 < 7
    doc = d.to_dict()
    assert doc["passes_theorem2_plant"] is False and doc["plant_delay_exceeds_h_max"] is True
    assert doc["plant_delay_source"].startswith("metadata: delay_model pure")
    check = next(c for c in d.checks() if c.name == "Theorem 2 with the plant's delay")
    assert check.status is Status.FAIL and "voids the design" in check.detail
    assert "metadata" in check.detail
    backlash = design_check({**TABLE2_META, "delay_model": "backlash"})
    assert backlash.plant_delay is None and "backlash" in (backlash.plant_delay_reason or "")


def test_an_identified_plant_overrides_the_metadata() -> None:
    meta = {**TABLE2_META, "delay_model": "pure", "delay_up_s": "0.15", "delay_down_s": "0.227"}
    d = design_check(meta, plant=PlantDelay(0.12, 0.14, "identified: plant.toml"))
    check = next(c for c in d.checks() if c.name == "Theorem 2 with the plant's delay")
    # 3/(2·0.14) = 10.7 > 7: passes even for a varying delay
    assert check.status is Status.PASS and "identified: plant.toml" in check.detail
    assert d.to_dict()["plant_delay_max_s"] == 0.14


@pytest.mark.parametrize(
    ("e_gain", "h_min", "expected"),
    [
        ("7", "0.1", Status.PASS),  # 7 < 3/(2·0.2) = 7.5
        ("7.6", "0.1", Status.WARN),  # 7.5 ≤ 7.6 < π/(2·0.2) = 7.85: varying, not proven
        ("7.6", "0.2", Status.PASS),  # h_min = h_max: a constant delay, Theorem 2 is exact
        ("8", "0.1", Status.FAIL),  # beyond Theorem 2 too
    ],
)
def test_time_varying_delay_bound(e_gain: str, h_min: str, expected: Status) -> None:
    d = design_check({**TABLE2_META, "E": e_gain, "h_min_s": h_min})
    assert d.bound_time_varying_delay == pytest.approx(7.5)
    assert _status(d, "Time-varying delay") is expected
    plant = design_check(
        {**TABLE2_META, "E": e_gain}, plant=PlantDelay(float(h_min), 0.2, "identified: p.toml")
    )
    assert _status(plant, "Theorem 2 with the plant") is expected


def test_fig3_gain_fails_theorem2() -> None:
    d = design_check({**TABLE2_META, "E": "30"})
    assert _status(d, "Theorem 2:") is Status.FAIL
    assert d.max_delay_theorem2_s == pytest.approx(math.pi / 60)  # 52 ms


def test_theorem4_with_a_dead_zone_margin() -> None:
    meta = {**TABLE2_META, "c0_v": "2.0", "c1_v": "2.72"}
    d = design_check(meta, params=DesignParams(delta_max_v=0.72))  # the most eq 42 allows
    assert d.delta_max_v == pytest.approx(0.72)
    assert d.bound_theorem4 == pytest.approx(math.pi * 0.72 / (2 * 0.2 * 1.44))  # 3.927
    d = design_check(meta, params=DesignParams(delta_max_v=0.36))
    assert d.bound_theorem4 == pytest.approx(math.pi * 0.72 / (2 * 0.2 * 1.08))  # 5.236
    assert _status(d, "Theorem 4") is Status.WARN  # E = 7 ≥ 5.236
    detail = next(c.detail for c in d.checks() if c.name.startswith("Theorem 4"))
    assert "Δ_max = 0.36 V (design.delta_max_v)" in detail
    # sign(0) = 0 relaxes nothing in a sampled loop (s is never exactly 0)
    zero = design_check({**meta, "sign_zero": "zero"}, params=DesignParams(delta_max_v=0.36))
    assert _status(zero, "Theorem 4") is Status.WARN
    detail = next(c.detail for c in zero.checks() if c.name.startswith("Theorem 4"))
    assert "do not matter" not in detail and "no relaxation" in detail


def test_theorem4_does_not_jump_with_c1() -> None:
    """Δ_max is a parameter: a millivolt between c0 and c1 no longer halves the bound."""
    same = design_check(TABLE2_META)
    apart = design_check({**TABLE2_META, "c1_v": "2.721"})
    assert apart.bound_theorem4 == pytest.approx(same.bound_theorem4)  # Δ_max = 0 both
    assert apart.delta_max_v == 0.0
    outside = design_check(TABLE2_META, params=DesignParams(delta_max_v=0.01))
    assert outside.bound_theorem4 is None and "eq 42" in (outside.theorem4_reason or "")
    assert _status(outside, "Theorem 4") is Status.SKIP
    with pytest.raises(ValueError, match="delta_max_v"):
        DesignParams(delta_max_v=-0.1)


def test_m1_not_positive_fails() -> None:
    d = design_check({**TABLE2_META, "u_d_deg_s": "4.0"})
    assert d.m1_deg_s == pytest.approx(4.0 - 4.6512)
    assert _status(d, "m1") is Status.FAIL


def test_non_smc_and_incomplete_metadata() -> None:
    pid = design_check({**TABLE2_META, "controller": "pid", "E": ""}, closed_loop_lag_s=0.2)
    assert not pid.applies and pid.bound_theorem2 is None and "pid" in (pid.reason or "")
    assert [c.status for c in pid.checks()] == [Status.SKIP]
    json.dumps(pid.to_dict(), allow_nan=False)
    no_e = design_check({k: v for k, v in TABLE2_META.items() if k != "E"})
    assert not no_e.applies and no_e.reason == "no numeric E in the metadata"
    bad = design_check({**TABLE2_META, "h_max_s": "nan"})
    assert bad.bound_theorem2 is None and bad.reason
    neg = design_check({**TABLE2_META, "E": "-1"})
    assert _status(neg, "E ≥ 0") is Status.FAIL


def _lmi31_feasible(e_gain: float, h: float, eps: float) -> bool:
    """LMI (31) with S = 1, W = E: all eigenvalues negative."""
    w = e_gain
    m = np.array([[-2 * w / h, -eps * w, -w], [-eps * w, -eps, 0.0], [-w, 0.0, -eps]])
    return bool(np.max(np.linalg.eigvalsh(m)) < 0)


def test_lmi31_supremum_is_eq34() -> None:
    """The Schur complement gives E·(ε + 1/ε) < 2/h_max, best at ε = 1: E < 1/h_max."""
    h = 0.2
    eps_grid = np.logspace(-2, 2, 401)
    assert _lmi31_feasible(0.999 / h, h, 1.0)
    assert not any(_lmi31_feasible(1.001 / h, h, e) for e in eps_grid)
    got, why = lmi31_max_gain(h)
    if importlib.util.find_spec("cvxpy") is None:
        assert got is None and "cvxpy" in why
    else:
        assert got == pytest.approx(1 / h, rel=0.01), why
        d = design_check(TABLE2_META)
        assert d.lmi31_max_E == pytest.approx(5.0, rel=0.01)
    off = design_check(TABLE2_META, params=DesignParams(lmi=False))
    assert off.lmi31_max_E is None and off.lmi31_reason == "not requested"


def test_the_controllers_design_model_is_checked_not_the_plants() -> None:
    """A simulated log carries the model its SMC was designed with beside the plant's own
    values: the design check reads the designed ones."""
    meta = {**TABLE2_META, "controller_design_u_d_deg_s": "4.0"}
    d = design_check(meta)
    assert d.u_d_deg_s == 4.0 and _status(d, "m1") is Status.FAIL
    assert design_check(TABLE2_META).u_d_deg_s == float(TABLE2_META["u_d_deg_s"])


def test_a_log_recorded_with_a_design_model_is_checked_on_it(tmp_path: Path) -> None:
    from pipeline.analyse import analyse
    from tests.support.simulated import simulate

    sets = ["duration_s=2", "controller.design_u_d_deg_s=4.0", "controller.design_c0_v=2.0"]
    log = simulate(tmp_path / "designed.mcap", "paper-fig2", sets)
    assert log.metadata["u_d_deg_s"] != "4"  # the plant's own value stays
    design = analyse(log, stages=["design"]).design
    assert design is not None
    assert (design.u_d_deg_s, design.c0_v) == (4.0, 2.0)
    assert design.m1_deg_s is not None and design.m1_deg_s < 0
