"""Stage 7, the design check, against values computed by hand from Table II."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest
from _stages_b_synth import TABLE2_META

from pipeline.stages._check import Status
from pipeline.stages.design import DesignParams, design_check, lmi31_max_gain


def _status(d, name: str) -> Status:  # type: ignore[no-untyped-def]
    return next(c.status for c in d.checks() if c.name.startswith(name))


def test_table2_design_passes_theorem2_with_its_own_h_max() -> None:
    d = design_check(TABLE2_META, measured_delay_s=None)
    assert d.applies and d.E == 7.0 and d.h_max_s == 0.2
    assert d.bound_theorem1 == pytest.approx(5.0)  # 1/0.2
    assert d.bound_theorem2 == pytest.approx(7.853981634)  # π/0.4: the paper's "E = 7.85"
    assert d.m1_deg_s == pytest.approx(6.84 - 1.71 * 2.72)  # = 2.1888 °/s > 0
    assert d.max_delay_theorem2_s == pytest.approx(math.pi / 14)  # 0.2244 s
    # c0 = c1 (Table II) forces Δ_max = 0 (eq 42): Theorem 4 reduces to Theorem 2.
    assert d.delta_max_v == 0.0 and d.bound_theorem4 == pytest.approx(d.bound_theorem2)
    doc = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert doc["passes_theorem2"] is True and doc["passes_theorem1"] is False
    assert doc["m1_positive"] is True
    assert _status(d, "Theorem 2:") is Status.PASS
    assert _status(d, "Theorem 1") is Status.WARN  # conservative, not decisive
    assert _status(d, "m1") is Status.PASS


def test_the_measured_delay_voids_the_design() -> None:
    d = design_check(TABLE2_META, measured_delay_s=0.23)
    assert d.bound_theorem2_measured == pytest.approx(math.pi / 0.46)  # 6.8295 < 7
    doc = d.to_dict()
    assert doc["passes_theorem2_measured"] is False and doc["measured_exceeds_h_max"] is True
    check = next(c for c in d.checks() if c.name == "Theorem 2 with the measured delay")
    assert check.status is Status.FAIL and "voids the design" in check.detail
    ok = design_check(TABLE2_META, measured_delay_s=0.15)
    assert ok.to_dict()["passes_theorem2_measured"] is True
    assert ok.bound_theorem1_measured == pytest.approx(1 / 0.15)


def test_fig3_gain_fails_theorem2() -> None:
    d = design_check({**TABLE2_META, "E": "30"}, measured_delay_s=None)
    assert _status(d, "Theorem 2:") is Status.FAIL
    assert d.max_delay_theorem2_s == pytest.approx(math.pi / 60)  # 52 ms


def test_theorem4_with_a_dead_zone_margin() -> None:
    meta = {**TABLE2_META, "c0_v": "2.0", "c1_v": "2.72"}
    d = design_check(meta, measured_delay_s=None)  # Δ_max defaults to c1 − c0 = 0.72 V
    assert d.delta_max_v == pytest.approx(0.72)
    assert d.bound_theorem4 == pytest.approx(math.pi * 0.72 / (2 * 0.2 * 1.44))  # 3.927
    d = design_check(meta, measured_delay_s=None, params=DesignParams(delta_max_v=0.36))
    assert d.bound_theorem4 == pytest.approx(math.pi * 0.72 / (2 * 0.2 * 1.08))  # 5.236
    assert _status(d, "Theorem 4") is Status.WARN  # E = 7 ≥ 5.236
    zero = design_check({**meta, "sign_zero": "zero"}, measured_delay_s=None)
    assert "sign(0) = 0" in next(c.detail for c in zero.checks() if c.name.startswith("Theorem 4"))


def test_m1_not_positive_fails() -> None:
    d = design_check({**TABLE2_META, "u_d_deg_s": "4.0"}, measured_delay_s=None)
    assert d.m1_deg_s == pytest.approx(4.0 - 4.6512)
    assert _status(d, "m1") is Status.FAIL


def test_non_smc_and_incomplete_metadata() -> None:
    pid = design_check({**TABLE2_META, "controller": "pid", "E": ""}, measured_delay_s=0.2)
    assert not pid.applies and pid.bound_theorem2 is None and "pid" in (pid.reason or "")
    assert [c.status for c in pid.checks()] == [Status.SKIP]
    json.dumps(pid.to_dict(), allow_nan=False)
    no_e = design_check({k: v for k, v in TABLE2_META.items() if k != "E"}, measured_delay_s=None)
    assert not no_e.applies and no_e.reason == "no numeric E in the metadata"
    bad = design_check({**TABLE2_META, "h_max_s": "nan"}, measured_delay_s=None)
    assert bad.bound_theorem2 is None and bad.reason
    neg = design_check({**TABLE2_META, "E": "-1"}, measured_delay_s=None)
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
        d = design_check(TABLE2_META, measured_delay_s=None)
        assert d.lmi31_max_E == pytest.approx(5.0, rel=0.01)
    off = design_check(TABLE2_META, measured_delay_s=None, params=DesignParams(lmi=False))
    assert off.lmi31_max_E is None and off.lmi31_reason == "not requested"
