"""The controllers, one sample each (1 kHz, zero-order hold), called from the kernel.

- SMC: observer eq 21 and control law eq 39; ``ctrl[C_SIGN_ZERO]`` is sign(0).
- PID (the paper's Fig. 4 baseline): a proportional angle loop around which a PID on the
  pressure error acts; derivative on the measurement through a first-order filter;
  conditional integration against wind-up.
The open loop is a schedule of voltages and needs no code here.
"""

from __future__ import annotations

import numpy as np

from recorder.sim._layout import (
    C_A,
    C_DFILT,
    C_E,
    C_HHAT_TICKS,
    C_INNER,
    C_KD,
    C_KI,
    C_KP,
    C_SIGN_ZERO,
    C_UD,
    C_UMAX,
    I_HW,
    I_TICK,
    S_PID_D,
    S_PID_I,
    S_XHAT,
    S_YPREV,
    kernel_jit,
)


@kernel_jit
def dead_zone(u: float, c0: float, c1: float) -> float:
    """f_d of eq 17."""
    if abs(u) < c1:
        return 0.0
    return u - c0 if u > 0.0 else u + c0


@kernel_jit
def smc_step(
    st: np.ndarray,
    ist: np.ndarray,
    hbuf: np.ndarray,
    ctrl: np.ndarray,
    x1m: float,
    xdes: float,
    km: float,
    c0: float,
    c1: float,
    T: float,
) -> tuple[float, float, float]:
    """One SMC sample: (applied voltage, x̂1, s). Advances x̂1 and its delay ring.

    ``km``, ``c0``, ``c1`` (and ``ctrl[C_UD]``) are the design model's, not the plant's
    when the plan fixes them (``controller.design_*``)."""
    nh_ring = hbuf.shape[0]
    xhat = st[S_XHAT]
    # the ring is h_hat + 2 long, so the read index is within one length below 0: a
    # compare, not the integer division of %
    i_del = ist[I_HW] - 1 - int(ctrl[C_HHAT_TICKS])
    xhat_del = hbuf[i_del + nh_ring if i_del < 0 else i_del]
    s = xhat - xdes
    if s > 0.0:
        sg = 1.0
    elif s < 0.0:
        sg = -1.0
    else:
        sg = ctrl[C_SIGN_ZERO]
    corr = x1m - xhat_del
    umax = ctrl[C_UMAX]
    u = -(ctrl[C_UD] * sg + ctrl[C_E] * corr + ctrl[C_A] * s) / km
    u = min(max(u, -umax), umax)
    # eq 21 over one sample with u held: the forward step is the exact ZOH of an integrator;
    # the dead zone of the voltage as applied (after saturation)
    xhat_next = xhat + T * (km * dead_zone(u, c0, c1) + ctrl[C_E] * corr)
    st[S_XHAT] = xhat_next
    hbuf[ist[I_HW]] = xhat_next
    i_next = ist[I_HW] + 1
    ist[I_HW] = 0 if i_next >= nh_ring else i_next
    return float(u), float(xhat), float(s)


@kernel_jit
def pid_step(
    st: np.ndarray,
    ist: np.ndarray,
    ctrl: np.ndarray,
    setpoint_bar: float,
    y_bar: float,
    x1m: float,
    xdes: float,
    T: float,
) -> float:
    """One PID sample: the applied voltage. Advances the integral and the filter."""
    e = setpoint_bar - y_bar
    dy = (y_bar - st[S_YPREV]) / T if ist[I_TICK] > 0 else 0.0
    tf = ctrl[C_DFILT]
    st[S_PID_D] += (T / (tf + T)) * (dy - st[S_PID_D])
    u_raw = ctrl[C_INNER] * (xdes - x1m) + ctrl[C_KP] * e + st[S_PID_I] - ctrl[C_KD] * st[S_PID_D]
    umax = ctrl[C_UMAX]
    u = min(max(u_raw, -umax), umax)
    # conditional integration: no wind-up while saturated in the same direction
    if not ((u_raw > umax and e > 0.0) or (u_raw < -umax and e < 0.0)):
        st[S_PID_I] += ctrl[C_KI] * e * T
    return float(u)
