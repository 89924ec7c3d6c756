"""The fixed-step kernel: plant, delay line and controller in one flat numba loop.

One call advances ``n`` controller ticks. Everything that survives a call lives in the
caller's arrays (``st`` float state, ``ist`` integer state, the two ring buffers), so a
trial cut into blocks of any size gives bit-identical results. The controller runs once a
tick (zero-order hold). The motor and valve (eqs 1–3) do not feel the hydraulics, so each
tick first runs them alone on fine RK2 steps (the stick/slip events located inside a step:
speed zero crossing → stick, |torque| crossing Fs → slip), writing the valve angle into
the delay line, then the hydraulics (eqs 5–14) on coarser RK2 steps read the delayed angle.

Every function here, in ``motor.py`` and in ``controllers.py`` is compiled without numba's
runtime (``_layout.kernel_jit``, numba's ``_nrt=False``): it allocates nothing, and numba
then emits no reference counting for its array arguments, which with the inlined helpers
was 64 calls a tick, 8 % of the instructions (about a quarter of the CPU time;
``bench/README.md``).

No function here, in ``motor.py`` or in ``controllers.py`` uses numba's ``fastmath``: every
floating-point operation is IEEE as written, so the same plan gives the same bits on any
x86-64 CPU with FMA and whether the kernel was compiled in the process or loaded from
numba's cache.
With fastmath (``reassoc``, ``contract``, ``arcp``, ``afn``) LLVM chose the order, the fused
multiply-adds and the reciprocals per optimisation context, and the results moved with it:
in a comparison of 238 columns of 15 plans, 95 differed (the controller's state too) when
the kernel was compiled for a CPU without FMA (``NUMBA_CPU_NAME=generic``) and 14 between a
fresh compile and a cache load on the same CPU; without fastmath none differ
(tests/test_sim_reproducible.py). It cost about 1 % of speed, which the pump rotation
(recomputed only when the speed changes) and the delay line's index (no integer division)
took back (``bench/README.md``). What is left to the machine: the C library's ``exp``,
``log``, ``sin``, ``cos``, ``sinh``, ``cosh`` and ``pow`` (glibc picks its FMA or SSE2 code
by CPU).
"""

from __future__ import annotations

import math

import numpy as np

from recorder.sim._layout import (
    C_C0,
    C_C1,
    C_KIND,
    C_KM_DEG,
    C_UMAX,
    I_DIR,
    I_LAG,
    I_TICK,
    I_XW,
    O_ANGLE,
    O_CURRENT,
    O_DELAY,
    O_P_MEAS,
    O_P_VALVE,
    O_Q_NOZ,
    O_Q_PUMP,
    O_Q_RET,
    O_SETPOINT,
    O_SLIDING,
    O_VOLT,
    O_X1MEAS,
    O_XHAT,
    P_ACC_CONST,
    P_ALPHA,
    P_BACKLASH_EXACT,
    P_BETA,
    P_C0,
    P_C1,
    P_DELAY_DOWN,
    P_DELAY_MODEL,
    P_DELAY_UP,
    P_DT_SUB,
    P_DT_TICK,
    P_DUCT_W,
    P_DUCT_Z,
    P_EXACT,
    P_FULL,
    P_GAMMA,
    P_GAP_K_AFTER_DOWN,
    P_GAP_K_AFTER_UP,
    P_HYST_DEG,
    P_KAPPA,
    P_KM_DEG,
    P_KP,
    P_MSUB,
    P_NSUB,
    P_RELIEF_G,
    P_RELIEF_PA,
    P_RET_B,
    P_RET_MIN,
    P_RN,
    P_RPM_NOM,
    P_SQRT_EPS,
    P_TRANSPORT,
    P_TRANSPORT_DOWN,
    P_WINDUP_DEG,
    P_X1_ZERO,
    S_D1,
    S_D2,
    S_EXT,
    S_I,
    S_PHI,
    S_PUMP,
    S_X1,
    S_X3,
    S_XHAT,
    S_YPREV,
    ControllerKind,
    DelayModel,
    kernel_jit,
    kernel_jit_inline,
)
from recorder.sim.controllers import dead_zone, pid_step, smc_step
from recorder.sim.motor import (
    motor_step_backlash,
    motor_step_backlash_exact,
    motor_step_exact,
    motor_step_rk2,
)

#: SHA-256 (first 16 hex digits) of the modules whose numba functions this kernel inlines
#: (_layout.py, controllers.py, motor.py). numba's on-disk cache is keyed on this file
#: only, so a change there would silently keep running the old compiled kernel: the test
#: tests/test_sim_cache_stamp.py fails until this stamp is updated, and updating it
#: changes this file, which invalidates the cache.
DEPENDENCY_STAMP = "ce59ad84520e24fe"

_DEG = math.pi / 180.0
#: degrees per radian: the angle in degrees by a product, not a division, 5 times a tick
_DEG_PER_RAD = 180.0 / math.pi
_LPM = 60_000.0


@kernel_jit
def _ring(i: int, n: int) -> int:
    # i mod n for −n <= i < 2n (every index into the delay line: the line is longer than
    # the longest delay plus a tick), without the integer division of Python's %
    if i < 0:
        return i + n
    if i >= n:
        return i - n
    return i


@kernel_jit
def _sqrt_reg(p: float, eps: float) -> float:
    # √p has an infinite slope at 0; below eps use the line through 0 and (eps, √eps).
    if p >= eps:
        return math.sqrt(p)
    return p / math.sqrt(eps)


@kernel_jit
def _angle_from_sqrt_p(r: float, alpha: float, beta: float, gamma: float) -> float:
    # eq 20 inverted (eq 23)
    return (beta - gamma * r) / (r - alpha)


@kernel_jit
def _return_resistance(xd_deg: float, p: np.ndarray) -> float:
    # eq 19, clamped at a residual opening so the fully open valve keeps a resistance
    return float(p[P_RET_B] * max(xd_deg - p[P_X1_ZERO], p[P_RET_MIN]))


@kernel_jit
def _hydraulic_derivs(
    x3: float,
    d1: float,
    d2: float,
    q_pump: float,
    inv_f_ret: float,
    noz_per_rn: float,
    k_acc: float,
    hc: tuple[float, float, float, float, float],
) -> tuple[float, float, float]:
    """Eqs 5–14: (dx3, dd1, dd2) with the relief valve; ``hc`` the constants of
    :func:`_hydraulic_consts`, the resistances as reciprocals (a product, not a division,
    four times a sub-step)."""
    eps, relief_g, relief_pa, w2, damp = hc
    q_ret = _sqrt_reg(x3, eps) * inv_f_ret
    q_noz = noz_per_rn * _sqrt_reg(d1, eps)
    q_rel = relief_g * max(x3 - relief_pa, 0.0)
    q_acc = q_pump - q_ret - q_noz - q_rel
    # eq 10: ẋ3 = K_acc (10⁵ + x3)^(1/κ + 1) q_acc, the stiffness k_acc given by the caller
    dx3 = k_acc * q_acc
    dd2 = w2 * (x3 - d1) - damp * d2
    return dx3, d2, dd2


@kernel_jit
def _hydraulic_consts(p: np.ndarray) -> tuple[float, float, float, float, float]:
    """(√ linearisation bound, relief conductance, relief pressure, ω², 2ζω) of the
    hydraulics, read once a call: the kernel's stores to its state arrays would otherwise
    make LLVM reload them from ``p`` at every use."""
    w = p[P_DUCT_W]
    return (p[P_SQRT_EPS], p[P_RELIEF_G], p[P_RELIEF_PA], w * w, 2.0 * p[P_DUCT_Z] * w)


@kernel_jit_inline
def _write_angle(
    st: np.ndarray,
    ist: np.ndarray,
    xbuf: np.ndarray,
    lag_up: int,
    lag_down: int,
    lag_tr: int,
    lag_extra: int,
    dmodel: int,
    hyst: float,
) -> None:
    """Append the valve angle to the delay line and update the delay (in line entries)."""
    x1_deg = st[S_X1] * _DEG_PER_RAD
    nx = xbuf.shape[0]
    xbuf[ist[I_XW]] = x1_deg
    ist[I_XW] = _ring(ist[I_XW] + 1, nx)
    # direction of the last macroscopic motion, with hysteresis (it sets the pure delay
    # and the speed at which the backlash is crossed)
    if ist[I_DIR] > 0:
        if x1_deg > st[S_EXT]:
            st[S_EXT] = x1_deg
        elif st[S_EXT] - x1_deg > hyst:
            ist[I_DIR] = -1
            st[S_EXT] = x1_deg
    else:
        if x1_deg < st[S_EXT]:
            st[S_EXT] = x1_deg
        elif x1_deg - st[S_EXT] > hyst:
            ist[I_DIR] = 1
            st[S_EXT] = x1_deg
    if dmodel == DelayModel.PURE:
        target = lag_up if ist[I_DIR] > 0 else lag_down
    elif dmodel == DelayModel.COMPLIANCE or dmodel == DelayModel.BACKLASH:
        target = lag_tr if ist[I_DIR] > 0 else lag_tr + lag_extra
    else:
        target = 0
    # a longer delay holds the read point (time never runs backwards in the delay
    # line); a shorter one makes it jump forward
    if ist[I_LAG] < target:
        ist[I_LAG] += 1
    elif ist[I_LAG] > target:
        ist[I_LAG] = target


@kernel_jit
def run_ticks(
    p: np.ndarray,
    ctrl: np.ndarray,
    setpoint_bar: np.ndarray,
    nozzle_frac: np.ndarray,
    pump_rpm: np.ndarray,
    voltage_cmd: np.ndarray,
    noise_bar: np.ndarray,
    st: np.ndarray,
    ist: np.ndarray,
    xbuf: np.ndarray,
    hbuf: np.ndarray,
    out: np.ndarray,
    lags: np.ndarray,
) -> int:
    """Advance ``len(setpoint_bar)`` ticks; fill ``out`` (n, N_OUT). Returns 0, or 1 on NaN.

    ``lags`` (int64, at least ``P_NSUB`` long) is scratch for the delay of each sub-step of
    a tick: the kernel allocates nothing (it is compiled without numba's runtime)."""
    n = setpoint_bar.shape[0]
    nh = int(p[P_NSUB])
    mph = int(p[P_MSUB])
    dt = p[P_DT_SUB]
    dtm = dt / mph
    exact = p[P_EXACT] == 1.0
    T = p[P_DT_TICK]
    full = p[P_FULL] == 1.0
    dmodel = int(p[P_DELAY_MODEL])
    alpha = p[P_ALPHA]
    beta = p[P_BETA]
    gamma = p[P_GAMMA]
    km = p[P_KM_DEG]
    c0 = p[P_C0]
    c1 = p[P_C1]
    # the SMC's design model, apart from the plant's own motion (km, c0, c1 above)
    design_km = ctrl[C_KM_DEG]
    design_c0 = ctrl[C_C0]
    design_c1 = ctrl[C_C1]
    nx = xbuf.shape[0]
    kind = int(ctrl[C_KIND])
    umax = ctrl[C_UMAX]
    lag_up = round(p[P_DELAY_UP] / dt)
    lag_down = round(p[P_DELAY_DOWN] / dt)
    lag_tr = round(p[P_TRANSPORT] / dt)
    lag_extra = round(p[P_TRANSPORT_DOWN] / dt)
    hyst = p[P_HYST_DEG]
    half_w = 0.5 * p[P_WINDUP_DEG] * _DEG
    eps = p[P_SQRT_EPS]
    hc = _hydraulic_consts(p)
    inv_rn = 1.0 / p[P_RN]
    h2 = 0.5 * dt
    # the pump's rotation over half a sub-step, recomputed only when the speed changes
    rpm_rot = math.nan
    omega = rc = rs = 0.0
    sp_prev = math.nan
    xdes = 0.0
    for k in range(n):
        rpm = pump_rpm[k]
        gfrac = nozzle_frac[k]
        if rpm != rpm_rot:
            rpm_rot = rpm
            omega = 2.0 * math.pi * rpm / 60.0
            rc = math.cos(omega * h2)
            rs = math.sin(omega * h2)
        _write_angle(st, ist, xbuf, lag_up, lag_down, lag_tr, lag_extra, dmodel, hyst)
        lags[0] = ist[I_LAG]
        base = ist[I_XW] - 1
        # ---- the sample: sensor, eq 20 inverted -------------------------------------
        xd_deg = xbuf[_ring(base - lags[0], nx)]
        if full:
            y_pa = st[S_D1]
        else:
            # reduced plant: quasi-steady state of eqs 11–14 at the delayed angle; with all
            # nozzles open at the nominal pump speed this is eq 20 exactly
            f_ret = _return_resistance(xd_deg, p)
            kp_eff = p[P_KP] * rpm / p[P_RPM_NOM]
            r = kp_eff / (1.0 / f_ret + gfrac / p[P_RN])
            y_pa = min(r * r, p[P_RELIEF_PA])
            st[S_X3] = y_pa
            st[S_D1] = y_pa
        y_bar = y_pa * 1e-5 + noise_bar[k]
        r_meas = math.sqrt(max(y_bar, 0.0) * 1e5)
        x1m = _angle_from_sqrt_p(r_meas, alpha, beta, gamma)
        sp = setpoint_bar[k]
        if sp != sp_prev:
            # the set point's angle (a square root and a division) only when it changes
            sp_prev = sp
            xdes = _angle_from_sqrt_p(math.sqrt(max(sp, 0.0) * 1e5), alpha, beta, gamma)
        # ---- the controller ---------------------------------------------------------
        if kind == ControllerKind.SMC:
            u, xhat_out, s_out = smc_step(
                st, ist, hbuf, ctrl, x1m, xdes, design_km, design_c0, design_c1, T
            )
        elif kind == ControllerKind.PID:
            u = pid_step(st, ist, ctrl, sp, y_bar, x1m, xdes, T)
            xhat_out = math.nan
            s_out = math.nan
        else:
            u = min(max(voltage_cmd[k], -umax), umax)
            xhat_out = math.nan
            s_out = math.nan
        st[S_YPREV] = y_bar
        # ---- plant truth at the sample -------------------------------------------------
        if full:
            f_ret = _return_resistance(xd_deg, p)
            # eq 12; the flow scales with the shaft speed (sin(phase) serves the
            # hydraulics below too: the motor does not move the pump)
            ph = st[S_PUMP]
            sn = math.sin(ph)
            q_scale = p[P_KP] * (rpm / p[P_RPM_NOM]) * (0.5 * math.pi)
            q_pump_now = q_scale * abs(sn)
            q_ret_now = _sqrt_reg(st[S_X3], eps) / f_ret
            q_noz_now = gfrac * _sqrt_reg(st[S_D1], eps) / p[P_RN]
            current = st[S_I]
        else:
            q_pump_now = p[P_KP] * rpm / p[P_RPM_NOM]
            q_noz_now = gfrac * math.sqrt(y_pa) / p[P_RN]
            q_ret_now = q_pump_now - q_noz_now
            current = math.nan
        out[k, O_P_MEAS] = y_bar
        out[k, O_SETPOINT] = sp
        out[k, O_VOLT] = u
        out[k, O_XHAT] = xhat_out
        out[k, O_X1MEAS] = x1m
        out[k, O_SLIDING] = s_out
        out[k, O_ANGLE] = st[S_X1] * _DEG_PER_RAD
        out[k, O_DELAY] = lags[0] * dt
        out[k, O_P_VALVE] = st[S_X3] * 1e-5
        out[k, O_CURRENT] = current
        out[k, O_Q_PUMP] = q_pump_now * _LPM
        out[k, O_Q_RET] = q_ret_now * _LPM
        out[k, O_Q_NOZ] = q_noz_now * _LPM
        # ---- motor and valve over the tick (they do not feel the hydraulics) ----------
        for j in range(nh):
            if j > 0:
                _write_angle(st, ist, xbuf, lag_up, lag_down, lag_tr, lag_extra, dmodel, hyst)
                lags[j] = ist[I_LAG]
            if full and exact:
                motor_step_exact(st, ist, u, dt, p)
            elif full and dmodel == DelayModel.BACKLASH and p[P_BACKLASH_EXACT] == 1.0:
                motor_step_backlash_exact(st, ist, u, dt, p)
            elif full and dmodel == DelayModel.BACKLASH:
                for _m in range(mph):
                    motor_step_backlash(st, ist, u, dtm, p)
            elif full:
                for _m in range(mph):
                    motor_step_rk2(st, ist, u, dtm, p)
            else:
                # reduced plant eq 16: the motor angle integrates Km·f_d(u) exactly
                dphi = dt * km * dead_zone(u, c0, c1) * _DEG
                if dmodel == DelayModel.COMPLIANCE or dmodel == DelayModel.BACKLASH:
                    # compliance or backlash, quasi-static: the ball follows the motor with
                    # a play (the wind-up from −Fc to +Fs, or the backlash), the motor
                    # slowed in the play as the full model's (backlash)
                    gap = st[S_PHI] - st[S_X1]
                    touch = half_w - 1e-12
                    pushing = (gap >= touch and dphi > 0.0) or (gap <= -touch and dphi < 0.0)
                    if not pushing:
                        dphi *= p[P_GAP_K_AFTER_UP] if ist[I_DIR] > 0 else p[P_GAP_K_AFTER_DOWN]
                    st[S_PHI] += dphi
                    gap = st[S_PHI] - st[S_X1]
                    if gap > half_w:
                        st[S_X1] = st[S_PHI] - half_w
                    elif gap < -half_w:
                        st[S_X1] = st[S_PHI] + half_w
                else:
                    st[S_PHI] += dphi
                    st[S_X1] = st[S_PHI]
        # ---- hydraulics over the tick, driven by the delayed angle -------------------
        if full:
            # the pump's |sin| by rotation: 2 trig calls a tick (sin(ph) from the sample)
            # instead of 2 a sub-step
            cs = math.cos(ph)
            inv_kappa = 1.0 / p[P_KAPPA]
            # eq 10's stiffness K(x3) = κ(10⁵ + x3)^(1/κ + 1)/const^(1/κ): one pow a tick,
            # carried through the tick by its first-order Taylor term (x3 moves < 2 % of
            # the absolute pressure in 1 ms, so the error is < 10⁻⁴ of K)
            pabs0 = max(1e5 + st[S_X3], 1e3)
            k0 = p[P_KAPPA] * pabs0 * (pabs0 / p[P_ACC_CONST]) ** inv_kappa
            k_slope = k0 * (1.0 + inv_kappa) / pabs0
            x3_ref = st[S_X3]
            noz_per_rn = gfrac * inv_rn
            for j in range(nh):
                xd_deg = xbuf[_ring(base + j - lags[j], nx)]
                inv_f_ret = 1.0 / _return_resistance(xd_deg, p)
                x30 = st[S_X3]
                d10 = st[S_D1]
                d20 = st[S_D2]
                k_acc = max(k0 + k_slope * (x30 - x3_ref), 0.0)
                a3, ad1, ad2 = _hydraulic_derivs(
                    x30, d10, d20, q_scale * abs(sn), inv_f_ret, noz_per_rn, k_acc, hc
                )
                sn_m = sn * rc + cs * rs
                cs_m = cs * rc - sn * rs
                x3m = x30 + h2 * a3
                k_mid = max(k0 + k_slope * (x3m - x3_ref), 0.0)
                b3, bd1, bd2 = _hydraulic_derivs(
                    x3m,
                    d10 + h2 * ad1,
                    d20 + h2 * ad2,
                    q_scale * abs(sn_m),
                    inv_f_ret,
                    noz_per_rn,
                    k_mid,
                    hc,
                )
                sn = sn_m * rc + cs_m * rs
                cs = cs_m * rc - sn_m * rs
                st[S_X3] = x30 + dt * b3
                st[S_D1] = d10 + dt * bd1
                st[S_D2] = d20 + dt * bd2
            st[S_PUMP] = (ph + nh * dt * omega) % (2.0 * math.pi)
        ist[I_TICK] += 1
        if not (math.isfinite(st[S_X3]) and math.isfinite(st[S_I]) and math.isfinite(st[S_XHAT])):
            return 1
    return 0
