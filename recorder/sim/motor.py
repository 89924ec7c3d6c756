"""The valve motor and ball (eqs 1–3) over one step: exact between stick/slip events
(the default), or RK2 with the events located inside the step (the compliant support).

Sliding, the motor and ball are linear: (i, v) follow w(t) = w_eq + V·diag(exp(λt))·q with
the eigen-decomposition of M = [[−R/L, −Bl/L], [Bl/I, −C/I]] (packed by the caller);
stuck, the current relaxes with L/R. Breakaway is where Bl·i reaches Fs, stop where the
speed crosses zero.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from recorder.sim._layout import (
    I_ENGAGED,
    I_SLIDE_DIR,
    I_STUCK,
    P_BL,
    P_C,
    P_C_SUP,
    P_DECAY,
    P_DELAY_MODEL,
    P_E1,
    P_E2,
    P_FC,
    P_FS,
    P_G1,
    P_G2,
    P_I,
    P_K_SUP,
    P_L,
    P_L1,
    P_L2,
    P_MI,
    P_R,
    P_V,
    P_VI,
    P_WINDUP_DEG,
    S_I,
    S_PHI,
    S_V1,
    S_VM,
    S_X1,
)

# IEEE-safe subset: no "nnan"/"ninf", so the divergence check keeps working
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, inline="always", fastmath=FAST)
def _motor_derivs(
    i: float, v1: float, phi: float, stuck: int, sdir: int, u: float, p: np.ndarray
) -> tuple[float, float, float, float]:
    """Eqs 1–3 with the optional compliant support: (di, dv1, dphi, torque on the ball)."""
    bl = p[P_BL]
    c = p[P_C]
    v_ball = 0.0 if stuck else v1
    if p[P_DELAY_MODEL] == 1.0:
        # massless motor support on rubber: 0 = −T_m − k·φ − c_r·φ̇, T_m = Bl·i − C·θ̇ and
        # θ̇ = ẋ1 − φ̇ (rotor relative to its support), solved for φ̇
        dphi = (c * v_ball - bl * i - p[P_K_SUP] * phi) / (p[P_C_SUP] + c)
    else:
        dphi = 0.0
    theta_dot = v_ball - dphi
    torque = bl * i - c * theta_dot
    di = (u - p[P_R] * i - bl * theta_dot) / p[P_L]
    dv1 = 0.0 if stuck else (torque - p[P_FC] * sdir) / p[P_I]
    return di, dv1, dphi, torque


@njit(cache=True, inline="always", fastmath=FAST)
def _stuck_torque(i: float, phi: float, p: np.ndarray) -> float:
    bl = p[P_BL]
    if p[P_DELAY_MODEL] == 1.0:
        dphi = (-bl * i - p[P_K_SUP] * phi) / (p[P_C_SUP] + p[P_C])
        return float(bl * i + p[P_C] * dphi)
    return float(bl * i)


@njit(cache=True, fastmath=FAST)
def motor_step_rk2(st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray) -> None:
    """One RK2 step of motor and ball; stick/slip events located inside the step."""
    i0 = st[S_I]
    v0 = st[S_V1]
    phi0 = st[S_PHI]
    x0 = st[S_X1]
    stuck = ist[I_STUCK]
    sdir = ist[I_SLIDE_DIR]
    a_i, a_v, a_phi, _t = _motor_derivs(i0, v0, phi0, stuck, sdir, u, p)
    h2 = 0.5 * dt
    b_i, b_v, b_phi, _t = _motor_derivs(
        i0 + h2 * a_i, v0 + h2 * a_v, phi0 + h2 * a_phi, stuck, sdir, u, p
    )
    i1 = i0 + dt * b_i
    phi1 = phi0 + dt * b_phi
    st[S_I] = i1
    st[S_PHI] = phi1
    if stuck:
        fs = p[P_FS]
        t1 = _stuck_torque(i1, phi1, p)
        if abs(t1) > fs:
            # breakaway where |torque| crosses Fs (linear in the step), then slide
            t0 = abs(_stuck_torque(i0, phi0, p))
            th = 0.0 if t0 >= fs else (fs - t0) / (abs(t1) - t0)
            sd = 1 if t1 > 0.0 else -1
            rem = (1.0 - th) * dt
            acc = (t1 - p[P_FC] * sd) / p[P_I]
            if acc * sd > 0.0:
                st[S_V1] = acc * rem
                st[S_X1] = x0 + 0.5 * acc * rem * rem
                ist[I_STUCK] = 0
                ist[I_SLIDE_DIR] = sd
    else:
        v1 = v0 + dt * b_v
        if v1 * sdir <= 0.0:
            # the ball stops inside the step: stick at the zero crossing of its speed
            th = v0 / (v0 - v1)
            st[S_X1] = x0 + 0.5 * v0 * th * dt
            st[S_V1] = 0.0
            ist[I_STUCK] = 1
        else:
            st[S_X1] = x0 + h2 * (v0 + v1)
            st[S_V1] = v1


@njit(cache=True, inline="always", fastmath=FAST)
def _slide_coeffs(
    i0: float, v0: float, u: float, sd: int, p: np.ndarray
) -> tuple[float, float, float, float]:
    """Sliding motion from (i0, v0): the equilibrium (i_eq, v_eq) and the modal weights
    (q1, q2) of ``w(t) = w_eq + V·diag(exp(λt))·q``, M = [[−R/L, −Bl/L], [Bl/I, −C/I]]."""
    c0 = u / p[P_L]
    c1 = -p[P_FC] * sd / p[P_I]
    i_eq = -(p[P_MI] * c0 + p[P_MI + 1] * c1)
    v_eq = -(p[P_MI + 2] * c0 + p[P_MI + 3] * c1)
    d0 = i0 - i_eq
    d1 = v0 - v_eq
    q1 = p[P_VI] * d0 + p[P_VI + 1] * d1
    q2 = p[P_VI + 2] * d0 + p[P_VI + 3] * d1
    return i_eq, v_eq, q1, q2


@njit(cache=True, inline="always", fastmath=FAST)
def _slide_eval(
    i_eq: float,
    v_eq: float,
    q1: float,
    q2: float,
    t: float,
    e1: float,
    e2: float,
    g1: float,
    g2: float,
    p: np.ndarray,
) -> tuple[float, float, float]:
    """(i, v, Δx) after ``t`` of sliding, given e = exp(λt) and g = (e − 1)/λ."""
    i1 = i_eq + p[P_V] * e1 * q1 + p[P_V + 1] * e2 * q2
    v1 = v_eq + p[P_V + 2] * e1 * q1 + p[P_V + 3] * e2 * q2
    dx = v_eq * t + p[P_V + 2] * g1 * q1 + p[P_V + 3] * g2 * q2
    return i1, v1, dx


@njit(cache=True, inline="always", fastmath=FAST)
def _slide_at(
    i_eq: float, v_eq: float, q1: float, q2: float, t: float, p: np.ndarray
) -> tuple[float, float, float]:
    l1 = p[P_L1]
    l2 = p[P_L2]
    e1 = math.exp(l1 * t)
    e2 = math.exp(l2 * t)
    return _slide_eval(i_eq, v_eq, q1, q2, t, e1, e2, (e1 - 1.0) / l1, (e2 - 1.0) / l2, p)


@njit(cache=True, fastmath=FAST)
def motor_step_exact(st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray) -> None:
    """Motor and ball over ``dt``, exact between stick/slip events, events located exactly
    (breakaway: where Bl·i reaches Fs; stop: the speed's zero crossing, by regula falsi)."""
    remaining = dt
    tau_e = p[P_L] / p[P_R]
    i_s = p[P_FS] / p[P_BL]
    i_inf = u / p[P_R]
    for _event in range(6):
        if remaining <= 0.0:
            break
        if ist[I_STUCK]:
            i0 = st[S_I]
            if abs(i0) > i_s:
                t_b = 0.0
                sgn = 1 if i0 > 0.0 else -1
            elif abs(i_inf) > i_s:
                sgn = 1 if i_inf > 0.0 else -1
                t_b = tau_e * math.log((i0 - i_inf) / (sgn * i_s - i_inf))
            else:
                t_b = math.inf
                sgn = 1
            if t_b >= remaining:
                decay = p[P_DECAY] if remaining == dt else math.exp(-remaining / tau_e)
                st[S_I] = i_inf + (i0 - i_inf) * decay
                remaining = 0.0
            else:
                st[S_I] = sgn * i_s if t_b > 0.0 else i0
                st[S_V1] = 0.0
                ist[I_STUCK] = 0
                ist[I_SLIDE_DIR] = sgn
                remaining -= t_b
        else:
            sd = ist[I_SLIDE_DIR]
            v0 = st[S_V1]
            i_eq, v_eq, q1, q2 = _slide_coeffs(st[S_I], v0, u, sd, p)
            if remaining == dt:
                i1, v1, dx = _slide_eval(
                    i_eq, v_eq, q1, q2, dt, p[P_E1], p[P_E2], p[P_G1], p[P_G2], p
                )
            else:
                i1, v1, dx = _slide_at(i_eq, v_eq, q1, q2, remaining, p)
            if v1 * sd > 0.0:
                st[S_I] = i1
                st[S_V1] = v1
                st[S_X1] += dx
                remaining = 0.0
            else:
                # the ball stops inside: the zero of its speed, by Newton's method kept
                # inside the bracket [ta, tb] (v(t) is a sum of two exponentials)
                l1 = p[P_L1]
                l2 = p[P_L2]
                a1 = p[P_V + 2] * q1 * sd
                a2 = p[P_V + 3] * q2 * sd
                ta, tb = 0.0, remaining
                fa, fb = v0 * sd, v1 * sd
                tc = ta + (tb - ta) * fa / (fa - fb) if fa > fb else 0.5 * (ta + tb)
                for _it in range(12):
                    e1 = math.exp(l1 * tc)
                    e2 = math.exp(l2 * tc)
                    fc = v_eq * sd + a1 * e1 + a2 * e2
                    if fc > 0.0:
                        ta = tc
                    else:
                        tb = tc
                    if abs(fc) < 1e-10 or tb - ta < 1e-10:
                        break
                    dfc = a1 * l1 * e1 + a2 * l2 * e2
                    tn = tc - fc / dfc if dfc != 0.0 else -1.0
                    tc = tn if ta < tn < tb else 0.5 * (ta + tb)
                ic, _vc, dxc = _slide_at(i_eq, v_eq, q1, q2, tc, p)
                st[S_I] = ic
                st[S_V1] = 0.0
                st[S_X1] += dxc
                ist[I_STUCK] = 1
                # a stop at t = 0 can only be followed by a breakaway the other way
                remaining -= max(tc, 1e-12)
    if remaining > 0.0 and ist[I_STUCK]:
        # more events than the loop allows (a chatter of stops and breakaways at one
        # instant): hold the ball and let the current relax for the rest of the step
        st[S_I] = i_inf + (st[S_I] - i_inf) * math.exp(-remaining / tau_e)


@njit(cache=True, fastmath=FAST)
def motor_step_backlash(
    st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray
) -> None:
    """One RK2 step with a free play (backlash) of ``P_WINDUP_DEG`` between motor and ball.

    In the gap the motor turns alone (no ball friction, its own inertia and damping) while
    the ball stands; ``S_PHI`` is the motor's offset from the ball. At contact the ball is
    pushed (an inelastic impact: it takes the motor's speed, then eq 3 decides), and the
    motor leaves the contact when the stuck ball's torque turns the other way.
    """
    half = 0.5 * p[P_WINDUP_DEG] * math.pi / 180.0
    eng = ist[I_ENGAGED]
    if eng != 0:
        motor_step_rk2(st, ist, u, dt, p)
        if ist[I_STUCK] and p[P_BL] * st[S_I] * eng < 0.0:
            ist[I_ENGAGED] = 0
            st[S_VM] = 0.0
        return
    bl = p[P_BL]
    c = p[P_C]
    i0 = st[S_I]
    w0 = st[S_VM]
    d0 = st[S_PHI]
    a_i = (u - p[P_R] * i0 - bl * w0) / p[P_L]
    a_w = (bl * i0 - c * w0) / p[P_I]
    h2 = 0.5 * dt
    im = i0 + h2 * a_i
    wm = w0 + h2 * a_w
    b_i = (u - p[P_R] * im - bl * wm) / p[P_L]
    b_w = (bl * im - c * wm) / p[P_I]
    i1 = i0 + dt * b_i
    w1 = w0 + dt * b_w
    d1 = d0 + dt * wm
    st[S_I] = i1
    st[S_VM] = w1
    if d1 >= half or d1 <= -half:
        e = 1 if d1 >= half else -1
        st[S_PHI] = e * half
        ist[I_ENGAGED] = e
        if w1 * e > 0.0:
            ist[I_STUCK] = 0
            ist[I_SLIDE_DIR] = e
            st[S_V1] = w1
        else:
            ist[I_STUCK] = 1
            st[S_V1] = 0.0
    else:
        st[S_PHI] = d1
