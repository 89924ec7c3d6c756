"""The motor alone in the play (``motor._gap_motion``): the packed whole-sub-step
propagator, the Taylor shift and the located stop against the closed form itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recorder.sim import PlantParams
from recorder.sim import _layout as K
from recorder.sim.motor import GAP_SHIFT_S, _gap_motion, _hermite_zero, _lin2_at, _lin2_shift
from recorder.sim.source import pack_params

#: the default play (complex eigenvalues) and one damped enough for real ones
PLANTS = {
    "complex": PlantParams(),
    "real": PlantParams(gap_damping_after_up_nms_per_rad=2000.0),
}


def _packed(params: PlantParams) -> np.ndarray:
    return pack_params(params, full=True, sample_rate_hz=1000.0)


def _system(p: np.ndarray, block: int) -> tuple[float, ...]:
    """(a11, a12, a21, a22, s, q, kind, det) as ``_gap_motion`` passes them on."""
    fields = (K.G_A11, K.G_A12, K.G_A21, K.G_A22, K.G_S, K.G_Q, K.G_DISC, K.G_DET)
    return tuple(float(p[block + f]) for f in fields)


@pytest.mark.parametrize("kind", PLANTS)
@pytest.mark.parametrize("block", [K.P_GAP_UP, K.P_GAP_DOWN], ids=["after-up", "after-down"])
def test_the_packed_sub_step_has_the_bits_of_the_closed_form(kind: str, block: int) -> None:
    p = _packed(PLANTS[kind])
    system = _system(p, block)
    dt = float(p[K.P_DT_SUB])
    e11, e12, e21, e22 = (float(x) for x in p[block + K.G_E : block + K.G_E + 4])
    for z1, z2 in [(0.9, 0.02), (-1.3, -0.05), (1e-3, 3.0)]:
        y1, y2, _dx = _lin2_at(dt, z1, z2, *system)
        assert (e11 * z1 + e12 * z2, e21 * z1 + e22 * z2) == (y1, y2)


def test_the_two_plants_cover_both_kinds_of_eigenvalues() -> None:
    assert _packed(PLANTS["complex"])[K.P_GAP_UP + K.G_DISC] == -1.0
    assert _packed(PLANTS["real"])[K.P_GAP_UP + K.G_DISC] == 1.0


@pytest.mark.parametrize("kind", PLANTS)
@pytest.mark.parametrize("delta_s", [-GAP_SHIFT_S, -3e-8, 1e-9, 2e-7, GAP_SHIFT_S])
def test_the_taylor_shift_agrees_with_the_closed_form(kind: str, delta_s: float) -> None:
    p = _packed(PLANTS[kind])
    system = _system(p, K.P_GAP_UP)
    a11, a12, a21, a22 = system[:4]
    t_s, z1, z2 = 1e-4, 0.9, 0.02
    y1, y2, dx = _lin2_at(t_s, z1, z2, *system)
    shifted = _lin2_shift(delta_s, y1, y2, dx, a11, a12, a21, a22)
    exact = _lin2_at(t_s + delta_s, z1, z2, *system)
    np.testing.assert_allclose(shifted[:2], exact[:2], rtol=0, atol=1e-14 * abs(z1))
    np.testing.assert_allclose(shifted[2], exact[2], rtol=1e-12, atol=0)


def test_the_quintic_guess_is_the_zero_of_a_quintic() -> None:
    # c(t) = (0.3 − t)·(1 + t²)·(2 + t + t²): one zero in (0, 1), at 0.3
    def c(t: float) -> float:
        return (0.3 - t) * (1 + t * t) * (2 + t + t * t)

    def d(t: float, h: float = 1e-6) -> float:
        return (c(t + h) - c(t - h)) / (2 * h)

    def dd(t: float, h: float = 1e-4) -> float:
        return (c(t + h) - 2 * c(t) + c(t - h)) / (h * h)

    assert _hermite_zero(c(0.0), d(0.0), dd(0.0), c(1.0), d(1.0), dd(1.0), 1.0) == (
        pytest.approx(0.3, abs=1e-6)
    )
    # from rest (a zero at 0 too) or without a sign change: the middle
    assert _hermite_zero(0.0, 1.0, 0.0, -1.0, -1.0, 0.0, 2.0) == 1.0


@pytest.mark.parametrize("kind", PLANTS)
def test_a_stop_in_the_play_is_where_the_closed_form_speed_is_zero(kind: str) -> None:
    """Coasting with u = 0 (held after the stop: |i_inf| < Fg/Bl): the state after one
    sub-step equals the closed form stopped at its speed's zero (found by bisection) and
    the current relaxed from there."""
    p = _packed(PLANTS[kind])
    st = np.zeros(K.N_STATE)
    ist = np.zeros(K.N_ISTATE, dtype=np.int64)
    ist[K.I_DIR] = 1
    i0, w0, d0 = 0.9, 0.02, 0.0
    st[K.S_I], st[K.S_VM], st[K.S_PHI] = i0, w0, d0
    dt = float(p[K.P_DT_SUB])
    left = _gap_motion(st, ist, 0.0, dt, p, float(p[K.P_HALF_PLAY_RAD]))
    assert left == 0.0
    assert st[K.S_VM] == 0.0
    system = _system(p, K.P_GAP_UP)
    i_eq = float(p[K.P_GAP_UP + K.G_IEQ_F])
    w_eq = float(p[K.P_GAP_UP + K.G_WEQ_F])
    z1, z2 = i0 - i_eq, w0 - w_eq
    lo, hi = 0.0, dt
    assert w_eq + _lin2_at(hi, z1, z2, *system)[1] < 0.0  # it does stop in the sub-step
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if w_eq + _lin2_at(mid, z1, z2, *system)[1] > 0.0 else (lo, mid)
    y1, _y2, dx = _lin2_at(lo, z1, z2, *system)
    tau_e = float(p[K.P_TAU_E])
    i_end = (i_eq + y1) * math.exp(-(dt - lo) / tau_e)
    np.testing.assert_allclose(st[K.S_PHI], d0 + w_eq * lo + dx, rtol=1e-10)
    np.testing.assert_allclose(st[K.S_I], i_end, rtol=1e-9)
