"""The simulator as a :class:`trials.source.Source`: a plan in, blocks of messages out.

Same plan and seed give bit-identical arrays whatever ``block_ticks`` is: all kernel state
lives in arrays carried from block to block, and the sensor noise is drawn per tick, in
order, from one ``numpy.random.Generator(seed)``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from recorder.sim import _layout as K
from recorder.sim._layout import ControllerKind, DelayModel
from recorder.sim.kernel import run_ticks
from recorder.sim.params import PlantParams
from trials.contract import (
    NOZZLE_DTYPE,
    PLANT_DTYPE,
    SCHEMA_VERSION_TEXT,
    STATE_DTYPE,
    design_metadata_key,
)
from trials.controllers import ControllerGains, OpenLoopGains, PidGains, SmcGains
from trials.errors import PlanError, SimulationError
from trials.plans import Plan
from trials.source import Block, TrialEvent

__all__ = [
    "DesignModel",
    "SimSource",
    "controller_vector",
    "design_model",
    "initial_state",
    "pack_params",
    "simulate",
]


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def _inverse2(a11: float, a12: float, a21: float, a22: float) -> tuple[float, ...]:
    """The inverse of a 2×2 matrix, row major."""
    det = a11 * a22 - a12 * a21
    return (a22 / det, -a12 / det, -a21 / det, a11 / det)


def _eig2(
    a11: float, a12: float, a21: float, a22: float
) -> tuple[float, float, tuple[float, ...]] | None:
    """(λ1, λ2, V row major, eigenvectors in its columns, each of unit length) of a 2×2
    matrix with real, distinct eigenvalues; None otherwise.

    In closed form, with IEEE operations and square roots only, so the same bits on every
    CPU (LAPACK's ``dgeev`` behind ``numpy.linalg.eig`` runs CPU-tuned BLAS kernels)."""
    half_trace = 0.5 * (a11 + a22)
    half_diff = 0.5 * (a11 - a22)
    disc = half_diff * half_diff + a12 * a21
    if not disc > 0.0:
        return None
    q = math.sqrt(disc)
    # the root of larger magnitude without cancellation, the other from the determinant
    lam1 = half_trace - q if half_trace < 0.0 else half_trace + q
    lam2 = (a11 * a22 - a12 * a21) / lam1
    if abs(lam1 - lam2) <= 1e-6 * max(abs(lam1), abs(lam2)):
        return None
    cols = []
    for lam in (lam1, lam2):
        # (M − λI)·v = 0 by either row; the longer of the two candidates is the better
        # conditioned
        x1, y1 = a12, lam - a11
        x2, y2 = lam - a22, a21
        x, y = (x1, y1) if x1 * x1 + y1 * y1 >= x2 * x2 + y2 * y2 else (x2, y2)
        norm = math.sqrt(x * x + y * y)
        cols.append((x / norm, y / norm))
    (v11, v21), (v12, v22) = cols
    return lam1, lam2, (v11, v12, v21, v22)


def _pack_exact_motor(p: np.ndarray, params: PlantParams, dt_s: float) -> None:
    """Eigen-decomposition of the sliding motor/ball matrix, for the exact motor step.

    Falls back to RK2 (``P_EXACT = 0``) for the compliant support (three states) or when
    the eigenvalues are not real and distinct (an underdamped motor, by user choice). The
    backlash uses it in contact (``P_BACKLASH_EXACT``). Scalar ``math`` only: numpy's
    ``exp`` has its own AVX-512 code, so its last bit would depend on the CPU.
    """
    r, ind, inertia = params.motor_resistance_ohm, params.motor_inductance_h, params.inertia_kg_m2
    bl, c = params.Bl_nm_per_a, params.damping_nms_per_rad
    m = (-r / ind, -bl / ind, bl / inertia, -c / inertia)
    eig = _eig2(*m)
    p[K.P_EXACT] = 0.0
    p[K.P_BACKLASH_EXACT] = 0.0
    if (
        eig is None
        or params.delay_model is DelayModel.COMPLIANCE
        or params.motor_integrator != "exact"
    ):
        return
    lam1, lam2, vec = eig
    # the backlash's contact phase is the direct drive (its own exact step, motor.py)
    p[K.P_BACKLASH_EXACT if params.delay_model is DelayModel.BACKLASH else K.P_EXACT] = 1.0
    p[K.P_L1], p[K.P_L2] = lam1, lam2
    p[K.P_V : K.P_V + 4] = vec
    p[K.P_VI : K.P_VI + 4] = _inverse2(*vec)
    p[K.P_MI : K.P_MI + 4] = _inverse2(*m)
    e1, e2 = math.exp(lam1 * dt_s), math.exp(lam2 * dt_s)
    p[K.P_E1], p[K.P_E2] = e1, e2
    p[K.P_G1], p[K.P_G2] = (e1 - 1.0) / lam1, (e2 - 1.0) / lam2
    p[K.P_DECAY] = math.exp(-dt_s * r / ind)


def pack_params(params: PlantParams, *, full: bool, sample_rate_hz: float) -> np.ndarray:
    """The kernel's parameter vector (indices ``kernel.P_*``)."""
    p = np.zeros(K.N_PARAMS)
    dt_tick = 1.0 / sample_rate_hz
    p[K.P_FULL] = 1.0 if full else 0.0
    p[K.P_DELAY_MODEL] = float(params.delay_model)
    p[K.P_KM_DEG] = params.Km_deg_per_vs
    p[K.P_C0] = params.c0_v
    p[K.P_C1] = params.c1_v
    p[K.P_ALPHA] = params.alpha_sqrt_pa
    p[K.P_BETA] = params.beta_sqrt_pa_deg
    p[K.P_GAMMA] = params.gamma_deg
    p[K.P_DELAY_UP] = params.delay_up_s
    p[K.P_DELAY_DOWN] = params.delay_down_s
    p[K.P_HYST_DEG] = params.direction_hysteresis_deg
    p[K.P_K_SUP] = params.support_stiffness_nm_per_rad
    p[K.P_C_SUP] = params.support_damping_nms_per_rad
    p[K.P_TRANSPORT] = params.transport_delay_s
    p[K.P_TRANSPORT_DOWN] = params.transport_delay_down_extra_s
    p[K.P_R] = params.motor_resistance_ohm
    p[K.P_L] = params.motor_inductance_h
    p[K.P_I] = params.inertia_kg_m2
    p[K.P_BL] = params.Bl_nm_per_a
    p[K.P_C] = params.damping_nms_per_rad
    p[K.P_FC] = params.coulomb_nm
    p[K.P_FS] = params.stiction_nm
    # the exact motor step's constants, divided here as the kernel would (same IEEE
    # division, same bits) rather than 8 times a tick there
    p[K.P_TAU_E] = params.motor_inductance_h / params.motor_resistance_ohm
    p[K.P_I_STICK] = params.stiction_nm / params.Bl_nm_per_a
    p[K.P_KP] = params.pump_flow_m3_s
    p[K.P_RPM_NOM] = params.pump_rpm_nominal
    p[K.P_ACC_CONST] = params.accumulator_constant
    p[K.P_KAPPA] = params.kappa
    p[K.P_DUCT_W] = 2.0 * math.pi * params.duct_freq_hz
    p[K.P_DUCT_Z] = params.duct_damping
    p[K.P_RELIEF_PA] = params.relief_bar * 1e5
    p[K.P_RELIEF_G] = params.pump_flow_m3_s / (params.relief_full_flow_bar * 1e5)
    p[K.P_RET_B] = params.return_slope_per_deg
    p[K.P_X1_ZERO] = params.x1_zero_deg
    p[K.P_RET_MIN] = params.return_min_deg
    p[K.P_RN] = params.nozzle_resistance
    p[K.P_SQRT_EPS] = params.sqrt_linear_below_pa
    p[K.P_NSUB] = float(params.substeps_per_tick)
    dt_sub = dt_tick / params.substeps_per_tick
    p[K.P_MSUB] = float(max(1, math.ceil(dt_sub * 1e6 / params.motor_step_max_us - 1e-9)))
    _pack_exact_motor(p, params, dt_sub)
    p[K.P_DT_SUB] = dt_tick / params.substeps_per_tick
    p[K.P_DT_TICK] = dt_tick
    p[K.P_WINDUP_DEG] = params.play_deg
    p[K.P_HALF_PLAY_RAD] = 0.5 * params.play_deg * math.pi / 180.0
    p[K.P_GAP_F] = params.gap_friction_v * params.Bl_nm_per_a / params.motor_resistance_ohm
    p[K.P_GAP_C_AFTER_UP] = params.gap_damping_after_up_nms_per_rad
    p[K.P_GAP_C_AFTER_DOWN] = params.gap_damping_after_down_nms_per_rad
    if params.delay_model is DelayModel.BACKLASH:
        p[K.P_GAP_K_AFTER_UP] = params.gap_speed_factor(after_up=True)
        p[K.P_GAP_K_AFTER_DOWN] = params.gap_speed_factor(after_up=False)
    else:
        # the compliance's quasi-static play on the reduced plant: no extra damping
        p[K.P_GAP_K_AFTER_UP] = 1.0
        p[K.P_GAP_K_AFTER_DOWN] = 1.0
    _pack_gap(p)
    return p


def _pack_gap(p: np.ndarray) -> None:
    """The play's linear systems (``motor._gap_motion``), one per direction of the last
    macroscopic motion, from the parameters already packed.

    Each operation is the one the kernel's closed form would do, in its order (IEEE, no
    fused multiply-add), so a whole sub-step from these constants has the bits of the
    general-time evaluation at t = dt.
    """
    r, ind, inertia = float(p[K.P_R]), float(p[K.P_L]), float(p[K.P_I])
    bl, c, dt = float(p[K.P_BL]), float(p[K.P_C]), float(p[K.P_DT_SUB])
    p[K.P_GAP_I_S] = float(p[K.P_GAP_F]) / bl
    p[K.P_GAP_F_I] = float(p[K.P_GAP_F]) / inertia
    for block, c_extra in (
        (K.P_GAP_UP, float(p[K.P_GAP_C_AFTER_UP])),
        (K.P_GAP_DOWN, float(p[K.P_GAP_C_AFTER_DOWN])),
    ):
        a11, a12, a21, a22 = -r / ind, -bl / ind, bl / inertia, -(c + c_extra) / inertia
        s = 0.5 * (a11 + a22)
        h = 0.5 * (a11 - a22)
        disc = h * h + a12 * a21
        if disc < 0.0:
            q = math.sqrt(-disc)
            cq, sn, kind = math.cos(q * dt), math.sin(q * dt) / q, -1.0
        elif disc > 0.0:
            q = math.sqrt(disc)
            cq, sn, kind = math.cosh(q * dt), math.sinh(q * dt) / q, 1.0
        else:
            q, cq, sn, kind = 0.0, 1.0, dt, 0.0
        es = math.exp(s * dt)
        e = (es * (cq + sn * (a11 - s)), es * sn * a12, es * sn * a21, es * (cq + sn * (a22 - s)))
        p[block + K.G_A11] = a11
        p[block + K.G_A12] = a12
        p[block + K.G_A21] = a21
        p[block + K.G_A22] = a22
        p[block + K.G_S] = s
        p[block + K.G_Q] = q
        p[block + K.G_DISC] = kind
        det = a11 * a22 - a12 * a21
        p[block + K.G_DET] = det
        f_i = float(p[K.P_GAP_F_I])
        p[block + K.G_IEQ_U] = -a22 / (ind * det)
        p[block + K.G_IEQ_F] = -a12 * f_i / det
        p[block + K.G_WEQ_U] = a21 / (ind * det)
        p[block + K.G_WEQ_F] = a11 * f_i / det
        p[block + K.G_E : block + K.G_E + 4] = e


class DesignModel(NamedTuple):
    """The plant model an SMC was designed with (eqs 21 and 39), keyed as the plant's."""

    Km_deg_per_vs: float
    c0_v: float
    c1_v: float
    u_d_deg_s: float


def design_model(
    gains: ControllerGains, params: PlantParams, *, origin: str = "plan"
) -> DesignModel:
    """The SMC's design model: each ``controller.design_*`` key, or the plant's value
    where the plan leaves it out (every other controller: the plant's values).

    Raises :class:`PlanError` (naming ``origin``) when the dead zone it gives has
    c1 < c0 (eq 17)."""
    model = DesignModel(params.Km_deg_per_vs, params.c0_v, params.c1_v, params.u_d_deg_s)
    if not isinstance(gains, SmcGains):
        return model
    given = {
        key: value
        for key in DesignModel._fields
        if (value := getattr(gains, f"design_{key}")) is not None
    }
    model = model._replace(**given)
    if model.c1_v < model.c0_v:
        # one of the two is the plan's design key (the pair is checked by SmcGains), the
        # other the plant's: name the plan's
        if "c0_v" in given:
            key, rule = "design_c0_v", f"<= plant.c1_v ({model.c1_v:g})"
        else:
            key, rule = "design_c1_v", f">= plant.c0_v ({model.c0_v:g})"
        value = given[key.removeprefix("design_")]
        raise PlanError(
            f"{origin}: controller.{key} = {value:g}: must be {rule}, as eq 17 requires"
        )
    return model


def controller_vector(
    gains: ControllerGains, params: PlantParams, *, sample_rate_hz: float
) -> np.ndarray:
    """The kernel's controller vector (indices ``_layout.C_*``): the one place where a
    controller's typed gains become slots."""
    c = np.zeros(K.N_CTRL)
    c[K.C_UMAX] = gains.u_max_v
    model = design_model(gains, params)
    c[K.C_UD] = model.u_d_deg_s
    c[K.C_KM_DEG] = model.Km_deg_per_vs
    c[K.C_C0] = model.c0_v
    c[K.C_C1] = model.c1_v
    if isinstance(gains, SmcGains):
        c[K.C_KIND] = float(ControllerKind.SMC)
        c[K.C_E] = gains.E
        c[K.C_A] = gains.a
        c[K.C_HHAT_TICKS] = float(round(gains.h_hat_s * sample_rate_hz))
        c[K.C_SIGN_ZERO] = 0.0 if gains.sign_zero == "zero" else 1.0
    elif isinstance(gains, PidGains):
        c[K.C_KIND] = float(ControllerKind.PID)
        c[K.C_KP] = gains.kp_v_per_bar
        c[K.C_KI] = gains.ki_v_per_bar_s
        c[K.C_KD] = gains.kd_v_s_per_bar
        c[K.C_INNER] = gains.inner_kp_v_per_deg
        c[K.C_DFILT] = gains.derivative_filter_s
    else:
        c[K.C_KIND] = float(ControllerKind.OPEN_LOOP)
    return c


@dataclass
class _KernelState:
    st: np.ndarray
    ist: np.ndarray
    xbuf: np.ndarray
    hbuf: np.ndarray


def _mask_fraction(mask: int, sections: int) -> float:
    return bin(mask & ((1 << sections) - 1)).count("1") / sections


def initial_state(plan: Plan, params: PlantParams, p: np.ndarray, c: np.ndarray) -> _KernelState:
    """The quasi-steady state at the first set point (or at ``initial_angle_deg``)."""
    sp0 = plan.setpoint_schedule[0][1]
    rpm0 = plan.pump_schedule[0][1]
    frac0 = _mask_fraction(plan.nozzle_schedule[0][1], plan.nozzle_sections)
    kp = params.pump_flow_m3_s * rpm0 / params.pump_rpm_nominal
    rn = params.nozzle_resistance
    b = params.return_slope_per_deg
    x0 = params.x1_zero_deg
    if math.isnan(params.initial_angle_deg):
        # the angle at which the actual pump speed and nozzles give the first set point
        r = math.sqrt(sp0 * 1e5)
        inv_f = kp / r - frac0 / rn if r > 0 else math.inf
        angle = x0 + (1.0 / inv_f) / b if inv_f > 0 else 90.0
        angle = max(angle, x0 + params.return_min_deg)
    else:
        angle = params.initial_angle_deg
    f = b * max(angle - x0, params.return_min_deg)
    pressure_pa = min((kp / (1.0 / f + frac0 / rn)) ** 2, params.relief_bar * 1e5)
    st = np.zeros(K.N_STATE)
    ist = np.zeros(K.N_ISTATE, dtype=np.int64)
    st[K.S_X1] = angle * math.pi / 180.0
    st[K.S_PHI] = st[K.S_X1] if plan.plant_model == "reduced" else 0.0
    st[K.S_X3] = pressure_pa
    st[K.S_D1] = pressure_pa
    st[K.S_PUMP] = params.pump_phase_rad
    st[K.S_EXT] = angle
    st[K.S_YPREV] = pressure_pa * 1e-5
    # the observer starts where the measurement puts it
    xhat0 = params.angle_for_pressure_deg(pressure_pa * 1e-5)
    st[K.S_XHAT] = xhat0
    ist[K.I_STUCK] = 1
    ist[K.I_SLIDE_DIR] = 1
    ist[K.I_DIR] = 1
    dt = p[K.P_DT_SUB]
    max_delay = max(
        params.delay_up_s,
        params.delay_down_s,
        params.transport_delay_s + params.transport_delay_down_extra_s,
    )
    nx = math.ceil(max_delay / dt) + params.substeps_per_tick + 4
    if params.delay_model is DelayModel.PURE:
        ist[K.I_LAG] = round(params.delay_up_s / dt)
    elif params.delay_model in (DelayModel.COMPLIANCE, DelayModel.BACKLASH):
        ist[K.I_LAG] = round(params.transport_delay_s / dt)
    # backlash: start in contact on the upper side, as after a last upward motion
    ist[K.I_ENGAGED] = 1
    if params.delay_model is DelayModel.BACKLASH and plan.plant_model == "full":
        st[K.S_PHI] = 0.5 * params.backlash_deg * math.pi / 180.0
    xbuf = np.full(nx, angle)
    hbuf = np.full(int(c[K.C_HHAT_TICKS]) + 2, xhat0)
    return _KernelState(st, ist, xbuf, hbuf)


def _piecewise(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(times, t, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def _first_tick_at(t_s: float, rate_hz: float) -> int:
    # the first controller sample at or after t_s (a tiny tolerance absorbs 0.1*3 issues)
    return math.ceil(t_s * rate_hz - 1e-6)


class SimSource:
    """The bundled simulator running a :class:`Plan`.

    Raises :class:`PlanError` on bad ``[plant]`` keys or values.
    """

    def __init__(self, plan: Plan, *, block_ticks: int = 100) -> None:
        if block_ticks < 1:
            raise PlanError(f"block_ticks must be >= 1, got {block_ticks}")
        self.plan = plan
        self.block_ticks = int(block_ticks)
        self.params = PlantParams.from_overrides(
            plan.plant_params, origin=plan.name, plant_model=plan.plant_model
        )
        top = max(p for _, p in plan.setpoint_schedule)
        if top >= self.params.relief_bar:
            raise PlanError(
                f"{plan.name}: setpoint.schedule reaches {top:g} bar, at or above "
                f"plant.relief_bar = {self.params.relief_bar:g} bar (the relief valve opens)"
            )
        self._full = plan.plant_model == "full"
        self._p = pack_params(self.params, full=self._full, sample_rate_hz=plan.sample_rate_hz)
        # the kernel's scratch for the delay of each sub-step (it allocates nothing itself)
        self._lags = np.zeros(self.params.substeps_per_tick, dtype=np.int64)
        design_model(plan.gains, self.params, origin=plan.name)  # its one-line PlanError
        self._c = controller_vector(plan.gains, self.params, sample_rate_hz=plan.sample_rate_hz)
        self.expected_ticks: int | None = plan.ticks
        self._period_ns = round(1e9 / plan.sample_rate_hz)
        self.metadata: Mapping[str, str] = self._metadata()

    # ------------------------------------------------------------------------------
    def _metadata(self) -> dict[str, str]:
        plan, prm = self.plan, self.params
        g = plan.gains
        smc = g if isinstance(g, SmcGains) else None
        md = {
            "schema_version": SCHEMA_VERSION_TEXT,
            "source": "sim",
            "plan": plan.name,
            "plant": plan.plant_model,
            "controller": plan.controller_kind,
            "E": _fmt(smc.E) if smc else "",
            "a": _fmt(smc.a) if smc else "",
            "h_hat_s": _fmt(smc.h_hat_s) if smc else "",
            "u_d_deg_s": _fmt(prm.u_d_deg_s),
            "Km_deg_per_vs": _fmt(prm.Km_deg_per_vs),
            "c0_v": _fmt(prm.c0_v),
            "c1_v": _fmt(prm.c1_v),
            "h_min_s": _fmt(prm.h_min_s),
            "h_max_s": _fmt(prm.h_max_s),
            "sample_rate_hz": _fmt(plan.sample_rate_hz),
            # optional keys (contract.OPTIONAL_METADATA_KEYS): the simulated controller runs
            # at the log's rate, and its pump is the paper's two-piston |sin| (eq 12)
            "control_rate_hz": _fmt(plan.sample_rate_hz),
            "pump_pistons": "2",
            "seed": str(plan.seed),
            "delay_model": prm.delay_model.label,
            "pump_rpm": _fmt(plan.pump_schedule[0][1]),
            "nozzle_sections": str(plan.nozzle_sections),
            "substeps_per_tick": str(prm.substeps_per_tick),
            "u_max_v": _fmt(g.u_max_v),
            "pressure_noise_sd_bar": _fmt(plan.pressure_noise_sd_bar),
        }
        if smc:
            md["sign_zero"] = smc.sign_zero
            # what the controller was designed with: the plan's design_* or the plant's
            for key, value in design_model(smc, prm)._asdict().items():
                md[design_metadata_key(key)] = _fmt(value)
        if prm.delay_model is DelayModel.PURE:
            md["delay_up_s"] = _fmt(prm.delay_up_s)
            md["delay_down_s"] = _fmt(prm.delay_down_s)
        elif prm.delay_model is DelayModel.COMPLIANCE:
            md["support_stiffness_nm_per_rad"] = _fmt(prm.support_stiffness_nm_per_rad)
            md["transport_delay_s"] = _fmt(prm.transport_delay_s)
        if (
            prm.delay_model in (DelayModel.COMPLIANCE, DelayModel.BACKLASH)
            and prm.transport_delay_down_extra_s
        ):
            md["transport_delay_down_extra_s"] = _fmt(prm.transport_delay_down_extra_s)
        elif prm.delay_model is DelayModel.BACKLASH:
            md["backlash_deg"] = _fmt(prm.backlash_deg)
            md["gap_friction_v"] = _fmt(prm.gap_friction_v)
            md["gap_damping_after_up_nms_per_rad"] = _fmt(prm.gap_damping_after_up_nms_per_rad)
            md["gap_damping_after_down_nms_per_rad"] = _fmt(prm.gap_damping_after_down_nms_per_rad)
            md["transport_delay_s"] = _fmt(prm.transport_delay_s)
        if isinstance(g, PidGains):
            md["kp_v_per_bar"] = _fmt(g.kp_v_per_bar)
            md["ki_v_per_bar_s"] = _fmt(g.ki_v_per_bar_s)
            md["kd_v_s_per_bar"] = _fmt(g.kd_v_s_per_bar)
            md["inner_kp_v_per_deg"] = _fmt(g.inner_kp_v_per_deg)
        return md

    def _events(self) -> list[TrialEvent]:
        plan = self.plan
        n = plan.ticks
        rate = plan.sample_rate_hz
        per = self._period_ns
        ev: list[tuple[int, int, TrialEvent]] = []
        ev.append(
            (
                0,
                0,
                TrialEvent(
                    0,
                    "start",
                    f"plan {plan.name}: {plan.plant_model} plant, {plan.controller_kind}, "
                    f"{plan.duration_s:g} s",
                ),
            )
        )
        sched = plan.setpoint_schedule
        for (_, p_old), (t, p_new) in itertools.pairwise(sched):
            k = _first_tick_at(t, rate)
            if k < n and p_new != p_old:
                ev.append(
                    (k, 1, TrialEvent(k * per, "setpoint", f"{p_old:.3f} -> {p_new:.3f} bar"))
                )
        nz = plan.nozzle_schedule
        for (_, m_old), (t, m_new) in itertools.pairwise(nz):
            k = _first_tick_at(t, rate)
            if k < n and m_new != m_old:
                w = plan.nozzle_sections
                ev.append((k, 2, TrialEvent(k * per, "nozzles", f"{m_old:0{w}b} -> {m_new:0{w}b}")))
        pump = plan.pump_schedule
        for (_, r_old), (t, r_new) in itertools.pairwise(pump):
            k = _first_tick_at(t, rate)
            if k < n:
                ev.append(
                    (k, 3, TrialEvent(k * per, "pump", f"{r_old:g} -> {r_new:g} rpm (ramp end)"))
                )
        if n > 0:
            ev.append((n - 1, 9, TrialEvent((n - 1) * per, "stop", f"{n} ticks")))
        ev.sort(key=lambda e: (e[0], e[1]))
        return [e[2] for e in ev]

    def _nozzle_rows(self) -> list[tuple[int, int]]:
        plan = self.plan
        rows = [(0, plan.nozzle_schedule[0][1])]
        for t, m in plan.nozzle_schedule[1:]:
            k = _first_tick_at(t, plan.sample_rate_hz)
            if k < plan.ticks and m != rows[-1][1]:
                rows.append((k, m))
        return rows

    # ------------------------------------------------------------------------------
    def blocks(self) -> Iterator[Block]:
        """Yield the trial in blocks of ``block_ticks`` ticks (the last may be shorter)."""
        plan, prm = self.plan, self.params
        n_total = plan.ticks
        rate = plan.sample_rate_hz
        ks = initial_state(plan, prm, self._p, self._c)
        sp_t = np.array([t for t, _ in plan.setpoint_schedule])
        sp_v = np.array([v for _, v in plan.setpoint_schedule])
        nz_t = np.array([t for t, _ in plan.nozzle_schedule])
        nz_v = np.array([_mask_fraction(m, plan.nozzle_sections) for _, m in plan.nozzle_schedule])
        pu_t = np.array([t for t, _ in plan.pump_schedule])
        pu_v = np.array([v for _, v in plan.pump_schedule])
        if isinstance(plan.gains, OpenLoopGains):
            vs = plan.gains.voltage_schedule
            vo_t = np.array([t for t, _ in vs])
            vo_v = np.array([v for _, v in vs])
        else:
            vo_t, vo_v = np.zeros(1), np.zeros(1)
        events = self._events()
        nozzle_rows = self._nozzle_rows()
        rng = np.random.default_rng(plan.seed)
        sd = plan.pressure_noise_sd_bar
        ev_i = 0
        nz_i = 0
        per = self._period_ns
        first_sp = np.array([_first_tick_at(t, rate) for t in sp_t])
        first_nz = np.array([_first_tick_at(t, rate) for t in nz_t])
        for k0 in range(0, n_total, self.block_ticks):
            k1 = min(k0 + self.block_ticks, n_total)
            n = k1 - k0
            ticks = np.arange(k0, k1, dtype=np.int64)
            # schedules at tick times; exact tick indices avoid float drift in k/rate
            t_s = ticks / rate
            sp = sp_v[np.clip(np.searchsorted(first_sp, ticks, side="right") - 1, 0, None)]
            frac = nz_v[np.clip(np.searchsorted(first_nz, ticks, side="right") - 1, 0, None)]
            rpm = np.interp(t_s, pu_t, pu_v)
            volt = _piecewise(vo_t, vo_v, t_s)
            noise = rng.standard_normal(n) * sd if sd > 0.0 else np.zeros(n)
            out = np.empty((n, K.N_OUT))
            bad = run_ticks(
                self._p,
                self._c,
                np.ascontiguousarray(sp, dtype=np.float64),
                np.ascontiguousarray(frac, dtype=np.float64),
                np.ascontiguousarray(rpm, dtype=np.float64),
                np.ascontiguousarray(volt, dtype=np.float64),
                noise,
                ks.st,
                ks.ist,
                ks.xbuf,
                ks.hbuf,
                out,
                self._lags,
            )
            if bad:
                raise SimulationError(
                    f"plan {plan.name}: the simulation diverged (non-finite state) before "
                    f"t = {k1 / rate:.3f} s; check the [plant] and [controller] values"
                )
            block = Block()
            time_ns = ticks * per
            state = np.empty(n, dtype=STATE_DTYPE)
            state["time_ns"] = time_ns
            state["tick"] = ticks.astype(np.uint64)
            state["pressure_bar"] = out[:, K.O_P_MEAS]
            state["setpoint_bar"] = out[:, K.O_SETPOINT]
            state["voltage_v"] = out[:, K.O_VOLT]
            state["angle_est_deg"] = out[:, K.O_XHAT]
            state["angle_meas_deg"] = out[:, K.O_X1MEAS]
            state["sliding_deg"] = out[:, K.O_SLIDING]
            plant = np.empty(n, dtype=PLANT_DTYPE)
            plant["time_ns"] = time_ns
            plant["valve_angle_deg"] = out[:, K.O_ANGLE]
            plant["delay_s"] = out[:, K.O_DELAY]
            plant["valve_pressure_bar"] = out[:, K.O_P_VALVE]
            plant["motor_current_a"] = out[:, K.O_CURRENT]
            plant["pump_flow_lpm"] = out[:, K.O_Q_PUMP]
            plant["return_flow_lpm"] = out[:, K.O_Q_RET]
            plant["nozzle_flow_lpm"] = out[:, K.O_Q_NOZ]
            block.state = state
            block.plant = plant
            rows = []
            while nz_i < len(nozzle_rows) and nozzle_rows[nz_i][0] < k1:
                k, m = nozzle_rows[nz_i]
                rows.append((k * per, m, plan.nozzle_sections))
                nz_i += 1
            block.nozzles = np.array(rows, dtype=NOZZLE_DTYPE)
            evs = []
            while ev_i < len(events) and events[ev_i].time_ns < k1 * per:
                evs.append(events[ev_i])
                ev_i += 1
            block.events = evs
            yield block


def simulate(plan: Plan) -> Block:
    """Run the whole plan and return it as one :class:`Block` (tests, benchmarks)."""
    src = SimSource(plan, block_ticks=max(plan.ticks, 1))
    blocks = list(src.blocks())
    if len(blocks) == 1:
        return blocks[0]
    return Block()
