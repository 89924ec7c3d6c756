"""The valve motor and ball (eqs 1–3) over one step: exact between stick/slip events
(the default), or RK2 with the events located inside the step (the compliant support).

Sliding, the motor and ball are linear: (i, v) follow w(t) = w_eq + V·diag(exp(λt))·q with
the eigen-decomposition of M = [[−R/L, −Bl/L], [Bl/I, −C/I]] (packed by the caller);
stuck, the current relaxes with L/R. Breakaway is where Bl·i reaches Fs, stop where the
speed crosses zero.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from recorder.sim._layout import (
    G_A11,
    G_A12,
    G_A21,
    G_A22,
    G_DET,
    G_DISC,
    G_E,
    G_IEQ_F,
    G_IEQ_U,
    G_Q,
    G_S,
    G_WEQ_F,
    G_WEQ_U,
    I_DIR,
    I_ENGAGED,
    I_SLIDE_DIR,
    I_STUCK,
    P_BL,
    P_C,
    P_C_SUP,
    P_DECAY,
    P_DELAY_MODEL,
    P_DT_SUB,
    P_E1,
    P_E2,
    P_FC,
    P_FS,
    P_G1,
    P_G2,
    P_GAP_C_AFTER_DOWN,
    P_GAP_C_AFTER_UP,
    P_GAP_DOWN,
    P_GAP_F,
    P_GAP_I_S,
    P_GAP_UP,
    P_HALF_PLAY_RAD,
    P_I,
    P_I_STICK,
    P_K_SUP,
    P_L,
    P_L1,
    P_L2,
    P_MI,
    P_R,
    P_TAU_E,
    P_V,
    P_VI,
    P_WINDUP_DEG,
    S_I,
    S_PHI,
    S_V1,
    S_VM,
    S_X1,
    DelayModel,
    kernel_jit,
    kernel_jit_inline,
)

# the packed vector holds the delay model as a float, which numba does not compare with an
# IntEnum member: the code as a float constant, folded like the member
_COMPLIANCE: Final = float(DelayModel.COMPLIANCE)


@kernel_jit
def _motor_derivs(
    i: float, v1: float, phi: float, stuck: int, sdir: int, u: float, p: np.ndarray
) -> tuple[float, float, float, float]:
    """Eqs 1–3 with the optional compliant support: (di, dv1, dphi, torque on the ball)."""
    bl = p[P_BL]
    c = p[P_C]
    v_ball = 0.0 if stuck else v1
    if p[P_DELAY_MODEL] == _COMPLIANCE:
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


@kernel_jit
def _stuck_torque(i: float, phi: float, p: np.ndarray) -> float:
    bl = p[P_BL]
    if p[P_DELAY_MODEL] == _COMPLIANCE:
        dphi = (-bl * i - p[P_K_SUP] * phi) / (p[P_C_SUP] + p[P_C])
        return float(bl * i + p[P_C] * dphi)
    return float(bl * i)


@kernel_jit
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


@kernel_jit
def _slide_coeffs(
    i0: float, v0: float, u: float, sd: int, p: np.ndarray, b: int, fc: float
) -> tuple[float, float, float, float]:
    """Sliding motion from (i0, v0): the equilibrium (i_eq, v_eq) and the modal weights
    (q1, q2) of ``w(t) = w_eq + V·diag(exp(λt))·q``, M = [[−R/L, −Bl/L], [Bl/I, −C/I]]."""
    c0 = u / p[P_L]
    c1 = -fc * sd / p[P_I]
    i_eq = -(p[P_MI + b] * c0 + p[P_MI + b + 1] * c1)
    v_eq = -(p[P_MI + b + 2] * c0 + p[P_MI + b + 3] * c1)
    d0 = i0 - i_eq
    d1 = v0 - v_eq
    q1 = p[P_VI + b] * d0 + p[P_VI + b + 1] * d1
    q2 = p[P_VI + b + 2] * d0 + p[P_VI + b + 3] * d1
    return i_eq, v_eq, q1, q2


@kernel_jit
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
    b: int,
) -> tuple[float, float, float]:
    """(i, v, Δx) after ``t`` of sliding, given e = exp(λt) and g = (e − 1)/λ."""
    i1 = i_eq + p[P_V + b] * e1 * q1 + p[P_V + b + 1] * e2 * q2
    v1 = v_eq + p[P_V + b + 2] * e1 * q1 + p[P_V + b + 3] * e2 * q2
    dx = v_eq * t + p[P_V + b + 2] * g1 * q1 + p[P_V + b + 3] * g2 * q2
    return i1, v1, dx


@kernel_jit
def _slide_at(
    i_eq: float, v_eq: float, q1: float, q2: float, t: float, p: np.ndarray, b: int
) -> tuple[float, float, float]:
    l1 = p[P_L1 + b]
    l2 = p[P_L2 + b]
    e1 = math.exp(l1 * t)
    e2 = math.exp(l2 * t)
    return _slide_eval(i_eq, v_eq, q1, q2, t, e1, e2, (e1 - 1.0) / l1, (e2 - 1.0) / l2, p, b)


@kernel_jit
def motor_step_exact(st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray) -> None:
    """Motor and ball over ``dt``, exact between stick/slip events, events located exactly
    (breakaway: where Bl·i reaches Fs; stop: the speed's zero crossing, by regula falsi)."""
    motor_step_exact_at(st, ist, u, dt, p, 0, p[P_FC], 0)


@kernel_jit
def motor_step_exact_at(
    st: np.ndarray,
    ist: np.ndarray,
    u: float,
    dt: float,
    p: np.ndarray,
    b: int,
    fc: float,
    eng: int,
) -> float:
    """:func:`motor_step_exact` with the linear system's constants at offset ``b`` from
    ``P_L1`` and the friction ``fc`` given. ``eng`` ≠ 0: the motor only pushes the ball that way
    (backlash): when the stuck ball's current turns the other way the step ends there and
    the time left is returned (0 otherwise)."""
    remaining = dt
    tau_e = p[P_TAU_E]
    i_s = p[P_I_STICK]
    i_inf = u / p[P_R]
    for _event in range(6):
        if remaining <= 0.0:
            break
        if ist[I_STUCK]:
            i0 = st[S_I]
            if eng != 0 and i_inf * eng < 0.0:
                # the current heads away from the ball: the motor leaves where it crosses 0
                if i0 * eng <= 0.0:
                    return float(remaining)
                t_l = tau_e * math.log((i0 - i_inf) / (-i_inf))
                if t_l < remaining:
                    st[S_I] = 0.0
                    return float(remaining - t_l)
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
            i_eq, v_eq, q1, q2 = _slide_coeffs(st[S_I], v0, u, sd, p, b, fc)
            if remaining == dt:
                i1, v1, dx = _slide_eval(
                    i_eq, v_eq, q1, q2, dt, p[P_E1 + b], p[P_E2 + b], p[P_G1 + b], p[P_G2 + b], p, b
                )
            else:
                i1, v1, dx = _slide_at(i_eq, v_eq, q1, q2, remaining, p, b)
            if v1 * sd > 0.0:
                st[S_I] = i1
                st[S_V1] = v1
                st[S_X1] += dx
                remaining = 0.0
            else:
                # the ball stops inside: the zero of its speed, by Newton's method kept
                # inside the bracket [ta, tb] (v(t) is a sum of two exponentials)
                l1 = p[P_L1 + b]
                l2 = p[P_L2 + b]
                a1 = p[P_V + b + 2] * q1 * sd
                a2 = p[P_V + b + 3] * q2 * sd
                ta, tb = 0.0, remaining
                fa, fb = v0 * sd, v1 * sd
                tc = ta + (tb - ta) * fa / (fa - fb) if fa > fb else 0.5 * (ta + tb)
                for _it in range(12):
                    e1 = math.exp(l1 * tc)
                    e2 = math.exp(l2 * tc)
                    fv = v_eq * sd + a1 * e1 + a2 * e2
                    if fv > 0.0:
                        ta = tc
                    else:
                        tb = tc
                    if abs(fv) < 1e-10 or tb - ta < 1e-10:
                        break
                    dfc = a1 * l1 * e1 + a2 * l2 * e2
                    tn = tc - fv / dfc if dfc != 0.0 else -1.0
                    tc = tn if ta < tn < tb else 0.5 * (ta + tb)
                ic, _vc, dxc = _slide_at(i_eq, v_eq, q1, q2, tc, p, b)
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
    return 0.0


@kernel_jit
def motor_step_backlash(
    st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray
) -> None:
    """One RK2 step with a free play (backlash) of ``P_WINDUP_DEG`` between motor and ball.

    In the play the motor turns alone against its own friction (``P_GAP_F``, Coulomb: it
    may stop and be held there), inertia and damping, plus an extra damping chosen by the
    direction of the last macroscopic motion (``I_DIR``), while the ball stands; ``S_PHI``
    is the motor's offset from the ball. At contact the ball is pushed (an inelastic
    impact: it takes the motor's speed, then eq 3 decides); the contact only pushes, so
    the motor leaves it when its torque turns away from the stuck ball.
    """
    half = 0.5 * p[P_WINDUP_DEG] * math.pi / 180.0
    bl = p[P_BL]
    eng = ist[I_ENGAGED]
    if eng != 0:
        i_before = st[S_I]
        motor_step_rk2(st, ist, u, dt, p)
        if not (ist[I_STUCK] and bl * st[S_I] * eng < 0.0):
            return
        # the torque turned away from the stuck ball inside the step: leave the contact
        # where the current crossed zero (linear in the step) and cross for the rest
        ist[I_ENGAGED] = 0
        st[S_VM] = 0.0
        i_after = st[S_I]
        th = i_before / (i_before - i_after) if i_before * eng > 0.0 else 0.0
        if th >= 1.0 or th <= 0.0:
            return
        st[S_I] = i_before + th * (i_after - i_before)
        dt = (1.0 - th) * dt
    f_gap = p[P_GAP_F]
    c = p[P_C] + (p[P_GAP_C_AFTER_UP] if ist[I_DIR] > 0 else p[P_GAP_C_AFTER_DOWN])
    i0 = st[S_I]
    w0 = st[S_VM]
    d0 = st[S_PHI]
    if w0 > 0.0:
        mdir = 1
    elif w0 < 0.0:
        mdir = -1
    elif bl * i0 > f_gap:
        mdir = 1
    elif bl * i0 < -f_gap:
        mdir = -1
    else:
        # held by its friction: only the current moves (no back-EMF at rest); at the
        # contact it is pushing toward, the motor takes the ball along again
        i_inf = u / p[P_R]
        st[S_I] = i_inf + (i0 - i_inf) * math.exp(-dt * p[P_R] / p[P_L])
        if d0 >= half and st[S_I] > 0.0:
            ist[I_ENGAGED] = 1
        elif d0 <= -half and st[S_I] < 0.0:
            ist[I_ENGAGED] = -1
        return
    fr = f_gap * mdir
    a_i = (u - p[P_R] * i0 - bl * w0) / p[P_L]
    a_w = (bl * i0 - c * w0 - fr) / p[P_I]
    h2 = 0.5 * dt
    im = i0 + h2 * a_i
    wm = w0 + h2 * a_w
    b_i = (u - p[P_R] * im - bl * wm) / p[P_L]
    b_w = (bl * im - c * wm - fr) / p[P_I]
    i1 = i0 + dt * b_i
    w1 = w0 + dt * b_w
    if w1 * mdir <= 0.0:
        # the motor stops in the play: its friction holds it from the next step on
        w1 = 0.0
    d1 = d0 + dt * wm
    st[S_I] = i1
    st[S_VM] = w1
    if d1 >= half or d1 <= -half:
        # contact inside the step: where the offset reaches the stop (linear in the step),
        # then the ball is pushed for the rest of the step
        e = 1 if d1 >= half else -1
        th = (e * half - d0) / (d1 - d0) if d1 != d0 else 1.0
        th = min(max(th, 0.0), 1.0)
        st[S_PHI] = e * half
        st[S_I] = i0 + th * (i1 - i0)
        w_c = w0 + th * (w1 - w0)
        ist[I_ENGAGED] = e
        if w_c * e > 0.0:
            ist[I_STUCK] = 0
            ist[I_SLIDE_DIR] = e
            st[S_V1] = w_c
        else:
            ist[I_STUCK] = 1
            st[S_V1] = 0.0
        if th < 1.0:
            motor_step_rk2(st, ist, u, (1.0 - th) * dt, p)
    else:
        st[S_PHI] = d1


@kernel_jit
def _lin2_at(
    t: float,
    z1: float,
    z2: float,
    a11: float,
    a12: float,
    a21: float,
    a22: float,
    s: float,
    q: float,
    kind: float,
    det: float,
) -> tuple[float, float, float]:
    """e^{At}·z and the second row of A⁻¹(e^{At} − I)·z for a 2×2 A (real or complex
    eigenvalues), closed form: e^{At} = e^{st}(c·I + sn·(A − s·I)), s = tr A / 2, with q
    and the sign ``kind`` of the discriminant as packed (``G_*``). Scalars only: an array
    argument would cost numba two reference-count calls per call."""
    if kind < 0.0:
        c = math.cos(q * t)
        sn = math.sin(q * t) / q
    elif kind > 0.0:
        c = math.cosh(q * t)
        sn = math.sinh(q * t) / q
    else:
        c = 1.0
        sn = t
    es = math.exp(s * t)
    e11 = es * (c + sn * (a11 - s))
    e12 = es * sn * a12
    e21 = es * sn * a21
    e22 = es * (c + sn * (a22 - s))
    y1 = e11 * z1 + e12 * z2
    y2 = e21 * z1 + e22 * z2
    # second row of A⁻¹ = (−a21, a11)/det, applied to (e^{At} − I)·z
    return y1, y2, (-a21 * (y1 - z1) + a11 * (y2 - z2)) / det


@kernel_jit
def _lin2_shift(
    delta: float,
    y1: float,
    y2: float,
    dx: float,
    a11: float,
    a12: float,
    a21: float,
    a22: float,
) -> tuple[float, float, float]:
    """:func:`_lin2_at`'s (y1, y2, dx) moved from t to t + ``delta`` by the Taylor series
    of e^{A·delta} (y' = A·y, dx' = y2), to the term in delta⁷: for |delta| ≤ GAP_SHIFT_S
    the first term left out is below 1e-15 of |y| (‖A‖·GAP_SHIFT_S ≈ 0.02)."""
    t1 = y1
    t2 = y2
    for k in range(1, 7):
        f = delta / k
        dx += t2 * f
        t1, t2 = (a11 * t1 + a12 * t2) * f, (a21 * t1 + a22 * t2) * f
        y1 += t1
        y2 += t2
    return y1, y2, dx + t2 * (delta / 7.0)


#: the longest shift [s] of a located stop done by :func:`_lin2_shift`, not the closed form
GAP_SHIFT_S: Final = 5e-7

#: |speed| [rad/s] at which the located stop of the motor in the play is accepted
GAP_STOP_TOL: Final = 1e-6


@kernel_jit_inline
def _hermite_zero(
    f0: float, df0: float, ddf0: float, f1: float, df1: float, ddf1: float, t1: float
) -> float:
    """The zero in (0, t1) of the quintic with values f0 > 0 ≥ f1 and first and second
    derivatives (df, ddf) at 0 and t1: Newton on the quintic from the secant's zero, kept
    inside the interval; the middle of the interval unless f0 > 0 (a motor that starts
    from rest has a zero at 0 too)."""
    if not (f0 > f1 and f0 > 0.0):
        return 0.5 * t1
    # in x = t/t1: c(x) = f0 + m0·x + h0·x² + k3·x³ + k4·x⁴ + k5·x⁵
    m0 = df0 * t1
    m1 = df1 * t1
    c0 = ddf0 * t1 * t1
    c1 = ddf1 * t1 * t1
    df = f1 - f0
    h0 = 0.5 * c0
    k3 = 10.0 * df - 6.0 * m0 - 4.0 * m1 - 1.5 * c0 + 0.5 * c1
    k4 = -15.0 * df + 8.0 * m0 + 7.0 * m1 + 1.5 * c0 - c1
    k5 = 6.0 * df - 3.0 * m0 - 3.0 * m1 - 0.5 * c0 + 0.5 * c1
    x = f0 / (f0 - f1)
    for _it in range(6):
        cx = f0 + x * (m0 + x * (h0 + x * (k3 + x * (k4 + x * k5))))
        dcx = m0 + x * (c0 + x * (3.0 * k3 + x * (4.0 * k4 + x * 5.0 * k5)))
        xn = x - cx / dcx if dcx != 0.0 else -1.0
        if not 0.0 < xn < 1.0:
            # left the interval (a quintic far from the speed): the secant's zero
            return t1 * f0 / (f0 - f1)
        if abs(xn - x) < 1e-12:
            return xn * t1
        x = xn
    return x * t1


@kernel_jit_inline
def _gap_motion(
    st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray, half: float
) -> float:
    """The motor alone in the play over ``dt``, exact (eqs 1–2 with the motor's own
    Coulomb friction Fg and damping C + the extra of the last macroscopic direction):
    held while |Bl·i| ≤ Fg, else linear in (i, w) between events. Returns the time left
    after it reaches a stop of the play (0: no contact in the step)."""
    g = P_GAP_UP if ist[I_DIR] > 0 else P_GAP_DOWN
    a11 = p[g + G_A11]
    a12 = p[g + G_A12]
    a21 = p[g + G_A21]
    a22 = p[g + G_A22]
    det = p[g + G_DET]
    s_half_tr = p[g + G_S]
    q = p[g + G_Q]
    kind = p[g + G_DISC]
    # e^{A·dt} of one whole sub-step
    e11 = p[g + G_E]
    e12 = p[g + G_E + 1]
    e21 = p[g + G_E + 2]
    e22 = p[g + G_E + 3]
    dt_sub = p[P_DT_SUB]
    tau_e = p[P_TAU_E]
    i_s = p[P_GAP_I_S]
    i_inf = u / p[P_R]
    i_eq_u = p[g + G_IEQ_U] * u
    w_eq_u = p[g + G_WEQ_U] * u
    remaining = dt
    i = st[S_I]
    w = st[S_VM]
    d = st[S_PHI]
    for _event in range(6):
        if remaining <= 0.0:
            break
        if w == 0.0:
            # held: the current relaxes; breakaway where Bl·i reaches Fg
            if abs(i) > i_s:
                t_b = 0.0
                mdir = 1 if i > 0.0 else -1
            elif abs(i_inf) > i_s:
                mdir = 1 if i_inf > 0.0 else -1
                t_b = tau_e * math.log((i - i_inf) / (mdir * i_s - i_inf))
            else:
                t_b = math.inf
                mdir = 0
            if t_b >= remaining:
                i = i_inf + (i - i_inf) * math.exp(-remaining / tau_e)
                break
            i = mdir * i_s if t_b > 0.0 else i
            remaining -= t_b
        else:
            mdir = 1 if w > 0.0 else -1
        # moving: w' = A·w + b, b = (u/L, −Fg·dir/I); equilibrium −A⁻¹·b (packed)
        i_eq = i_eq_u + p[g + G_IEQ_F] * mdir
        w_eq = w_eq_u + p[g + G_WEQ_F] * mdir
        z1 = i - i_eq
        z2 = w - w_eq
        t_end = remaining
        if t_end == dt_sub:
            # the same bits as _lin2_at at dt, without exp, sin or cos
            y1 = e11 * z1 + e12 * z2
            y2 = e21 * z1 + e22 * z2
            dx = (-a21 * (y1 - z1) + a11 * (y2 - z2)) / det
        else:
            y1, y2, dx = _lin2_at(t_end, z1, z2, a11, a12, a21, a22, s_half_tr, q, kind, det)
        stops = (w_eq + y2) * mdir <= 0.0
        if stops:
            # the speed's zero, by Halley's method kept inside the bracket, from the zero
            # of the quintic through the speed and its first two derivatives at both ends
            # (A·z, A·A·z: no closed-form evaluation), within ~0.4 µs of the stop: one
            # Halley step and two closed-form evaluations a stop (Newton from the secant
            # took five)
            ta, tb = 0.0, t_end
            g0 = w * mdir
            g1 = (w_eq + y2) * mdir
            v1 = a11 * z1 + a12 * z2
            v2 = a21 * z1 + a22 * z2
            u1 = a11 * y1 + a12 * y2
            u2 = a21 * y1 + a22 * y2
            tc = _hermite_zero(
                g0,
                v2 * mdir,
                (a21 * v1 + a22 * v2) * mdir,
                g1,
                u2 * mdir,
                (a21 * u1 + a22 * u2) * mdir,
                t_end,
            )
            at_tc = False  # (y1, y2, dx) are those at tc
            t_prev = -1.0  # where (y1, y2, dx) were evaluated, −1: not yet
            for _it in range(30):
                if t_prev >= 0.0 and abs(tc - t_prev) <= GAP_SHIFT_S:
                    # Halley's correction is small: shift the last evaluation instead of
                    # a new closed form (exp, sin, cos)
                    y1, y2, dx = _lin2_shift(tc - t_prev, y1, y2, dx, a11, a12, a21, a22)
                else:
                    y1, y2, dx = _lin2_at(tc, z1, z2, a11, a12, a21, a22, s_half_tr, q, kind, det)
                t_prev = tc
                gv = (w_eq + y2) * mdir
                if gv > 0.0:
                    ta = tc
                else:
                    tb = tc
                # the motor is held from the stop on, so an error δt in its time moves the
                # state by the speed times δt: second order, ~1e-15 rad and A at GAP_STOP_TOL
                if abs(gv) < GAP_STOP_TOL or tb - ta < 1e-9:
                    at_tc = True
                    break
                # Halley's step (the derivatives are A·y and A·A·y): cubic convergence
                v1 = a11 * y1 + a12 * y2
                v2 = a21 * y1 + a22 * y2
                dg = v2 * mdir
                ddg = (a21 * v1 + a22 * v2) * mdir
                den = 2.0 * dg * dg - gv * ddg
                tn = tc - 2.0 * gv * dg / den if den != 0.0 else -1.0
                tc = tn if ta < tn < tb else 0.5 * (ta + tb)
            t_end = tc
            if not at_tc:
                y1, y2, dx = _lin2_at(t_end, z1, z2, a11, a12, a21, a22, s_half_tr, q, kind, det)
        d_end = d + w_eq * t_end + dx
        side = 1 if d_end >= half else (-1 if d_end <= -half else 0)
        if side != 0:
            # contact: where the (monotone) offset reaches the stop, Newton in the bracket
            target = side * half
            ta, tb = 0.0, t_end
            tc = t_end * (target - d) / (d_end - d) if d_end != d else t_end
            at_tc = False
            for _it in range(30):
                y1, y2, dx = _lin2_at(tc, z1, z2, a11, a12, a21, a22, s_half_tr, q, kind, det)
                gv = (d + w_eq * tc + dx - target) * side
                if gv < 0.0:
                    ta = tc
                else:
                    tb = tc
                if abs(gv) < 1e-11 or tb - ta < 1e-9:
                    at_tc = True
                    break
                dg = (w_eq + y2) * side
                tn = tc - gv / dg if dg != 0.0 else -1.0
                tc = tn if ta < tn < tb else 0.5 * (ta + tb)
            if not at_tc:
                y1, y2, dx = _lin2_at(tc, z1, z2, a11, a12, a21, a22, s_half_tr, q, kind, det)
            st[S_PHI] = target
            st[S_VM] = w_eq + y2
            st[S_I] = i_eq + y1
            return remaining - tc
        i = i_eq + y1
        w = 0.0 if stops else w_eq + y2
        d = d_end
        remaining -= t_end
    st[S_I] = i
    st[S_VM] = w
    st[S_PHI] = d
    return 0.0


@kernel_jit_inline
def motor_step_backlash_exact(
    st: np.ndarray, ist: np.ndarray, u: float, dt: float, p: np.ndarray
) -> None:
    """:func:`motor_step_backlash` over a whole sub-step with exact phases: in contact the
    motor and ball are the direct drive (:func:`motor_step_exact`), leaving it where the
    current of the stuck ball crosses zero; in the play the first-order motion of
    :func:`_gap_motion`, entering the contact where the offset reaches the stop."""
    half = p[P_HALF_PLAY_RAD]
    remaining = dt
    for _phase in range(4):
        if remaining <= 0.0:
            break
        eng = ist[I_ENGAGED]
        if eng != 0:
            remaining = motor_step_exact_at(st, ist, u, remaining, p, 0, p[P_FC], eng)
            if remaining > 0.0:
                ist[I_ENGAGED] = 0
                st[S_VM] = 0.0
            continue
        left = _gap_motion(st, ist, u, remaining, p, half)
        if left <= 0.0:
            return
        # contact: the ball takes the motor's speed (inelastic), then eq 3 decides
        e = 1 if st[S_PHI] > 0.0 else -1
        ist[I_ENGAGED] = e
        w = st[S_VM]
        if w * e > 0.0:
            ist[I_STUCK] = 0
            ist[I_SLIDE_DIR] = e
            st[S_V1] = w
        else:
            ist[I_STUCK] = 1
            st[S_V1] = 0.0
        remaining = left
