"""Plant parameters: Table II of the paper, the full-plant constants derived from it, and
the choices the paper leaves open (each with its reason; see ``docs/simulator.md``).

Angles are in degrees where the paper uses degrees (Table II, eq 20); the motor and
rotor mechanics work in SI (rad, N·m) inside the kernel. Pressures are gauge.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any, Final

from recorder.sim._layout import DelayModel
from trials.errors import PlanError

__all__ = ["DELAY_MODELS", "DELAY_MODEL_KEYS", "FULL_PLANT_KEYS", "DelayModel", "PlantParams"]

#: The names of the :class:`DelayModel` members, as a plan's ``plant.delay_model`` gives them.
#: ``pure``: the paper's literal transport delay on x1 (eq 5), 0.15 s / 0.23 s by direction.
#: ``compliance``: no transport delay; the motor support turns on rubber pins, so the
#: motor winds the rubber up before the ball moves after every reversal (see docs).
#: ``none``: no delay at all (the ideal plant of the observer).
#: ``backlash`` (default): no transport delay; a free play between motor and ball, crossed
#: by the motor (with its own friction) after every reversal, more slowly after an upward
#: motion than after a downward one (the paper's two dead times; see docs).
DELAY_MODELS: Final = tuple(m.label for m in DelayModel)

_PURE, _BACKLASH, _COMPLIANCE = DelayModel.PURE, DelayModel.BACKLASH, DelayModel.COMPLIANCE
#: The ``[plant]`` keys that only some delay models read (the kernel's delay line and
#: motor, ``source.pack_params``). A plan that sets one its delay model does not read is
#: refused: the key would do nothing, and a sweep over it would vary nothing.
#: ``direction_hysteresis_deg`` sets the pure delay's direction and the backlash's
#: crossing speed; under ``compliance`` it acts only through
#: ``transport_delay_down_extra_s``.
DELAY_MODEL_KEYS: Final[Mapping[str, frozenset[DelayModel]]] = {
    "delay_up_s": frozenset({_PURE}),
    "delay_down_s": frozenset({_PURE}),
    "direction_hysteresis_deg": frozenset({_PURE, _BACKLASH, _COMPLIANCE}),
    "support_stiffness_nm_per_rad": frozenset({_COMPLIANCE}),
    "support_damping_nms_per_rad": frozenset({_COMPLIANCE}),
    "transport_delay_s": frozenset({_BACKLASH, _COMPLIANCE}),
    "transport_delay_down_extra_s": frozenset({_BACKLASH, _COMPLIANCE}),
    "backlash_deg": frozenset({_BACKLASH}),
    "gap_friction_v": frozenset({_BACKLASH}),
    "gap_damping_after_up_nms_per_rad": frozenset({_BACKLASH}),
    "gap_damping_after_down_nms_per_rad": frozenset({_BACKLASH}),
}
#: The ``[plant]`` keys only the full plant reads: the reduced plant (eqs 16, 20) has no
#: motor electrics or inertia, no accumulator, duct or pump ripple, and a quasi-static play.
FULL_PLANT_KEYS: Final = frozenset(
    {
        "motor_inductance_h",
        "inertia_kg_m2",
        "motor_step_max_us",
        "motor_integrator",
        "pump_phase_rad",
        "accumulator_gas_l",
        "accumulator_ref_bar",
        "kappa",
        "duct_freq_hz",
        "duct_damping",
        "relief_full_flow_bar",
        "gap_friction_v",
        "support_damping_nms_per_rad",
    }
)

_DEG: Final = math.pi / 180.0


def _repr(value: object) -> str:
    # a plan's spelling of a code: "backlash", not <DelayModel.BACKLASH: 3>
    return repr(value.label) if isinstance(value, DelayModel) else repr(value)


@dataclass(frozen=True)
class PlantParams:
    """Every number of the plant models. Keys of a plan's ``[plant]`` table are field names.

    Table II values come first and are the paper's; the rest are this simulator's
    choices, each derived so that the quasi-steady state of the full model is eq 20 and
    Km, c0, c1 follow from the motor constants (``R·C``, ``Bl``, ``Fc``, ``Fs``).
    """

    # --- Table II (the reduced model and the controller's design model) -----------------
    #: u_d = m1 + Km·c1 of eq 29 [°/s] (Table II).
    u_d_deg_s: float = 6.84
    #: Km of eq 16 [°/(V·s)] (Table II).
    Km_deg_per_vs: float = 1.71
    #: Coulomb part of the dead zone, c0 = Fc·R/Bl [V] (Table II).
    c0_v: float = 2.72
    #: Stiction threshold of the dead zone, c1 = Fs·R/Bl [V] (Table II).
    c1_v: float = 2.72
    #: Smallest open-loop delay [s] (Table II).
    h_min_s: float = 0.1
    #: Largest open-loop delay [s] (Table II; the paper's design bound, Theorem 2).
    h_max_s: float = 0.2
    #: α of eq 20 [√Pa] (Table II prints °⁻¹·√Pa, but eq 20 needs √Pa).
    alpha_sqrt_pa: float = 1.59e3
    #: β of eq 20 [√Pa·°] (Table II prints √Pa, but eq 20 needs √Pa·°).
    beta_sqrt_pa_deg: float = -1.04e5
    #: γ of eq 20 [°] (Table II).
    gamma_deg: float = -53.9

    # --- the direction-dependent "delay" ------------------------------------------------
    #: Which model of the delay between motor and valve (a plan names it by its label, one
    #: of :data:`DELAY_MODELS`). ``backlash`` (a play crossed at a direction-dependent
    #: speed) is the one under which the paper's design E = 7 works robustly; ``pure`` is
    #: the paper's literal model.
    delay_model: DelayModel = DelayModel.BACKLASH
    #: ``pure``: transport delay while the valve last moved toward larger angles (closing
    #: the return, pressure rising) [s]. The paper's 0.15 s / 0.23 s are dead times
    #: measured from voltage to pressure, which include the accumulator and duct lag
    #: (0.04–0.05 s in this model); 0.106 s / 0.182 s reproduce 0.150 s / 0.230 s measured
    #: that way (docs/simulator.md). Which direction is the slow one the paper does not say.
    delay_up_s: float = 0.106
    #: ``pure``: transport delay while the valve last moved toward smaller angles [s].
    delay_down_s: float = 0.182
    #: How far the valve must move against its last direction before the direction of
    #: its last macroscopic motion switches (the ``pure`` delay, the ``backlash``
    #: crossing speed) [°]: keeps the sliding mode's sub-millidegree jitter from toggling
    #: it every tick.
    direction_hysteresis_deg: float = 0.01
    #: Rubber stiffness of the motor support (``compliance`` model) [N·m/rad]: a reversal
    #: winds the rubber from −Fc to +Fs, 2.6° of motor travel; with the damping below this
    #: gives the paper's open-loop dead times (0.19 s / 0.17 s measured, docs/simulator.md).
    support_stiffness_nm_per_rad: float = 500.0
    #: Rubber damping of the motor support (``compliance`` model) [N·m·s/rad]: the best of
    #: the values tried (5 … 300) for reproducing both the dead time and a stable E = 30.
    support_damping_nms_per_rad: float = 30.0
    #: A transport delay kept in the ``compliance`` and ``backlash`` models [s].
    transport_delay_s: float = 0.0
    #: Extra transport delay of ``compliance`` / ``backlash`` while the valve last moved
    #: down (opening) [s] (for trying a play plus a direction-dependent delay).
    transport_delay_down_extra_s: float = 0.0
    #: Free play between motor and ball (``backlash`` model) [°]: with the crossing speeds
    #: below it gives the paper's dead times, 0.14 s / 0.23 s measured at ±8 V.
    backlash_deg: float = 0.9
    #: Coulomb friction of the motor and gearbox, felt by the motor alone in the play
    #: (``backlash``) [V of motor voltage]: c0, i.e. all of the dead zone sits in the motor
    #: and gearbox, so in the play the motor moves at Km·f_d(u) as the observer assumes.
    gap_friction_v: float = 2.72
    #: Extra damping of the motor crossing the play after an upward motion (so crossing
    #: downward) [N·m·s/rad]: 112 slows the crossing 1.8× (C + Bl²/R = 140), the paper's
    #: 0.23 s against 0.15 s. Chosen by the direction of the last macroscopic motion,
    #: not the instantaneous one: a speed that follows the instantaneous direction
    #: ratchets the motor under the sliding-mode switching (offsets of 0.12–0.28 bar).
    gap_damping_after_up_nms_per_rad: float = 112.0
    #: The same after a downward motion (so crossing upward) [N·m·s/rad].
    gap_damping_after_down_nms_per_rad: float = 0.0

    # --- motor and rotor (eqs 1–3), output-shaft referred ----------------------------
    #: Armature resistance R [Ω]: a 12 V, ~3 A gear motor.
    motor_resistance_ohm: float = 4.0
    #: Armature inductance L [H]: L/R = 0.1 ms. The observer applies the dead zone to
    #: every 1 ms sample, which is only right if the motor follows the sample-rate
    #: switching of u; with L/R = 0.5 ms and I = 1 kg·m² it averages the switching, the
    #: valve sees a dead band on the mean voltage, and E = 7 stops 0.1 bar off (measured).
    motor_inductance_h: float = 0.4e-3
    #: Rotor + gearbox + ball inertia at the valve shaft I [kg·m²]: a 5·10⁻⁸ kg·m² rotor
    #: (a 20 mm motor) times a ~1000:1 gear squared; mechanical time constant 0.36 ms.
    inertia_kg_m2: float = 0.05
    #: Share of the back-EMF in the motor's damping, Bl²/(R·C + Bl²) [-]. Km fixes only
    #: Bl/(R·C + Bl²); 0.5 puts half the damping in the gearbox (the paper assumes a large
    #: viscous C), and gives Bl = 16.8 N·m/A, C = 70 N·m·s/rad, Fc = Fs = 11.4 N·m.
    back_emf_share: float = 0.5

    # --- hydraulics (eqs 4–14) ------------------------------------------------------------
    #: Mean pump flow Kp at the nominal shaft speed [L/min]: a free scale (α = Rn·Kp).
    pump_flow_lpm: float = 100.0
    #: Shaft speed at which the pump delivers ``pump_flow_lpm`` [rpm]; 690 rpm gives the
    #: paper's 23 Hz harmonic (two pistons: |sin| at twice the shaft frequency).
    pump_rpm_nominal: float = 690.0
    #: Phase φ of the pump at t = 0 (eq 12) [rad].
    pump_phase_rad: float = 0.0
    #: Gas volume of the accumulator at the reference pressure [L]: sets the 23 Hz ripple
    #: (0.07 bar at the sensor at 690 rpm) and the hydraulic lag (0.044–0.048 s). With
    #: 0.12 L (0.04 bar) the default play overshot 24 % / 31 % on paper-fig2 instead of
    #: 0 % / 1 % and E = 7 failed at 900 rpm (docs/simulator.md).
    accumulator_gas_l: float = 0.07
    #: Gauge pressure at which the gas volume is ``accumulator_gas_l`` [bar].
    accumulator_ref_bar: float = 2.0
    #: Polytropic exponent κ of eq 8 [-]: 1.4 (adiabatic) for the fast pump ripple.
    kappa: float = 1.4
    #: Natural frequency of the flexible duct (eq 6, second order, unit DC gain) [Hz].
    duct_freq_hz: float = 9.0
    #: Damping ratio of the flexible duct [-].
    duct_damping: float = 0.7
    #: Opening pressure of the relief (check) valve [bar] (the paper's 7 bar).
    relief_bar: float = 7.0
    #: Overpressure at which the relief valve passes the mean pump flow [bar].
    relief_full_flow_bar: float = 0.3
    #: Smallest effective opening of f_return above its zero (x1 − x1_zero) [°]: eq 19 is
    #: linear and reaches zero resistance at x1_zero; a real valve keeps some.
    return_min_deg: float = 0.2
    #: Below this pressure √p is replaced by a line through 0 [Pa]: √p has an infinite
    #: slope at 0, which would make the step size unbounded.
    sqrt_linear_below_pa: float = 1.0e3

    # --- start and integration ------------------------------------------------------------
    #: Valve angle at t = 0 [°]; NaN: the quasi-steady angle of the first set point.
    initial_angle_deg: float = math.nan
    #: Hydraulic integration sub-steps per controller sample (fixed-step RK2) [-]; also
    #: the resolution of the delay line. 4 (0.25 ms) keeps the pressure within 0.005 bar
    #: of a 1 µs reference on paper-fig2 at ≥ 1000× real time (bench/bench_sim.py).
    substeps_per_tick: int = 4
    #: Largest RK2 step of motor and valve where they are not integrated exactly (the
    #: ``compliance`` model, or ``motor_integrator = "rk2"``) [µs]: the motor's poles
    #: (L/R, I/C) are fast. Elsewhere the motor (in contact, or alone in the play) is
    #: linear between stick/slip/contact events and is solved exactly.
    motor_step_max_us: float = 25.0
    #: ``exact`` (default; falls back to ``rk2`` where the motor is not linear between
    #: events) or ``rk2`` (fixed steps of at most ``motor_step_max_us``, for checking).
    motor_integrator: str = "exact"

    # ------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        self._validate()

    @classmethod
    def from_overrides(
        cls, overrides: Mapping[str, Any], *, origin: str = "plan", plant_model: str = "full"
    ) -> PlantParams:
        """Defaults with a plan's ``[plant]`` keys applied; :class:`PlanError` on bad keys,
        and on a key that ``plant_model`` (``"full"`` or ``"reduced"``) or the delay model
        does not read (:data:`DELAY_MODEL_KEYS`, :data:`FULL_PLANT_KEYS`)."""
        valid = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in overrides.items():
            if key not in valid:
                names = ", ".join(f"plant.{k}" for k in ["model", *valid])
                raise PlanError(f"{origin}: unknown key plant.{key}; valid: {names}")
            default = valid[key].default
            where = f"{origin}: plant.{key}"
            if isinstance(default, DelayModel):
                if value not in DELAY_MODELS:
                    raise PlanError(
                        f"{where} = {value!r}: must be one of {', '.join(DELAY_MODELS)}"
                    )
                kwargs[key] = DelayModel[str(value).upper()]
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise PlanError(f"{where}: expected a string, got {value!r}")
                kwargs[key] = value
            elif isinstance(default, (bool, int)):
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise PlanError(f"{where}: expected an integer, got {value!r}")
                if value != int(value):
                    raise PlanError(f"{where}: expected an integer, got {value!r}")
                kwargs[key] = int(value)
            else:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise PlanError(f"{where}: expected a number, got {value!r}")
                kwargs[key] = float(value)
        try:
            params = cls(**kwargs)
        except PlanError as exc:
            raise PlanError(f"{origin}: {exc}") from None
        params._refuse_unread(overrides, origin=origin, plant_model=plant_model)
        return params

    def _refuse_unread(self, keys: Iterable[str], *, origin: str, plant_model: str) -> None:
        model = self.delay_model
        for key in keys:
            readers = DELAY_MODEL_KEYS.get(key)
            if readers is not None and model not in readers:
                which = " or ".join(sorted(m.label for m in readers))
                raise PlanError(
                    f"{origin}: plant.{key} does nothing under plant.delay_model = "
                    f"{model.label!r}; it is read by {which} only"
                )
            if plant_model == "reduced" and key in FULL_PLANT_KEYS:
                raise PlanError(
                    f"{origin}: plant.{key} does nothing on the reduced plant "
                    "(plant.model = 'reduced'); it is read by the full plant only"
                )

    def _validate(self) -> None:
        def need(ok: bool, key: str, rule: str) -> None:
            if not ok:
                raise PlanError(f"plant.{key} = {getattr(self, key)!r}: must be {rule}")

        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and f.name != "initial_angle_deg":
                need(math.isfinite(v), f.name, "finite")
        need(self.motor_integrator in ("exact", "rk2"), "motor_integrator", "exact or rk2")
        need(
            isinstance(self.delay_model, DelayModel),
            "delay_model",
            f"a DelayModel ({', '.join(DELAY_MODELS)})",
        )
        for key in (
            "Km_deg_per_vs",
            "alpha_sqrt_pa",
            "motor_resistance_ohm",
            "motor_inductance_h",
            "inertia_kg_m2",
            "pump_flow_lpm",
            "pump_rpm_nominal",
            "accumulator_gas_l",
            "duct_freq_hz",
            "duct_damping",
            "relief_full_flow_bar",
            "return_min_deg",
            "sqrt_linear_below_pa",
            "support_stiffness_nm_per_rad",
            "backlash_deg",
        ):
            need(getattr(self, key) > 0.0, key, "> 0")
        for key in (
            "u_d_deg_s",
            "c0_v",
            "h_min_s",
            "delay_up_s",
            "delay_down_s",
            "direction_hysteresis_deg",
            "support_damping_nms_per_rad",
            "transport_delay_s",
            "transport_delay_down_extra_s",
            "gap_friction_v",
            "gap_damping_after_up_nms_per_rad",
            "gap_damping_after_down_nms_per_rad",
            "accumulator_ref_bar",
        ):
            need(getattr(self, key) >= 0.0, key, ">= 0")
        need(self.c1_v >= self.c0_v, "c1_v", f">= c0_v ({self.c0_v:g}), as eq 17 requires")
        need(self.h_max_s >= self.h_min_s, "h_max_s", f">= h_min_s ({self.h_min_s:g})")
        for key in ("delay_up_s", "delay_down_s", "transport_delay_s"):
            need(getattr(self, key) <= 2.0, key, "<= 2 s (the delay line's length)")
        need(
            self.transport_delay_s + self.transport_delay_down_extra_s <= 2.0,
            "transport_delay_down_extra_s",
            "<= 2 s − transport_delay_s (the delay line's length)",
        )
        need(0.0 < self.back_emf_share < 1.0, "back_emf_share", "in (0, 1)")
        need(1.0 <= self.kappa <= 1.67, "kappa", "in [1, 1.67] (isothermal .. monatomic)")
        need(0.0 < self.relief_bar <= 20.0, "relief_bar", "in (0, 20] bar")
        need(1 <= self.substeps_per_tick <= 10_000, "substeps_per_tick", "in 1..10000")
        need(0.01 <= self.motor_step_max_us <= 1000.0, "motor_step_max_us", "in [0.01, 1000] µs")
        need(
            self.return_gap_deg > 0.0,
            "gamma_deg",
            "such that Rn/b = γ − β/α > 0 (eq 20 must rise with the angle)",
        )
        if not math.isnan(self.initial_angle_deg):
            need(0.0 <= self.initial_angle_deg <= 180.0, "initial_angle_deg", "in [0, 180]°")

    # --- derived quantities -----------------------------------------------------------------
    @property
    def Km_rad_per_vs(self) -> float:
        """Km in rad/(V·s)."""
        return self.Km_deg_per_vs * _DEG

    @property
    def Bl_nm_per_a(self) -> float:
        """Torque (= back-EMF) constant Bl [N·m/A = V·s/rad], from Km and the share."""
        return self.back_emf_share / self.Km_rad_per_vs

    @property
    def damping_nms_per_rad(self) -> float:
        """Viscous friction C [N·m·s/rad] such that Km = Bl/(R·C + Bl²)."""
        bl = self.Bl_nm_per_a
        return (
            bl
            * bl
            * (1.0 - self.back_emf_share)
            / (self.back_emf_share * self.motor_resistance_ohm)
        )

    @property
    def coulomb_nm(self) -> float:
        """Coulomb friction Fc = c0·Bl/R [N·m]."""
        return self.c0_v * self.Bl_nm_per_a / self.motor_resistance_ohm

    @property
    def stiction_nm(self) -> float:
        """Stiction Fs = c1·Bl/R [N·m]."""
        return self.c1_v * self.Bl_nm_per_a / self.motor_resistance_ohm

    @property
    def x1_zero_deg(self) -> float:
        """Angle at which the linear f_return of eq 19 is zero, −β/α [°] (p = 0 there)."""
        return -self.beta_sqrt_pa_deg / self.alpha_sqrt_pa

    @property
    def return_gap_deg(self) -> float:
        """Rn/b = γ − β/α [°]: the nozzle resistance in angle units of f_return."""
        return self.gamma_deg + self.x1_zero_deg

    @property
    def pump_flow_m3_s(self) -> float:
        """Kp [m³/s]."""
        return self.pump_flow_lpm / 60_000.0

    @property
    def nozzle_resistance(self) -> float:
        """Rn [√Pa·s/m³] of all nozzles open: α = Rn·Kp (Table I with a unit-gain duct)."""
        return self.alpha_sqrt_pa / self.pump_flow_m3_s

    @property
    def return_slope_per_deg(self) -> float:
        """b_return [√Pa·s/(m³·°)] of eq 19."""
        return self.nozzle_resistance / self.return_gap_deg

    @property
    def accumulator_constant(self) -> float:
        """(10⁵ + p)·V^κ of eq 8 [Pa·m^(3κ)]."""
        v = self.accumulator_gas_l * 1e-3
        return float((1e5 + self.accumulator_ref_bar * 1e5) * v**self.kappa)

    @property
    def play_deg(self) -> float:
        """Width of the play the reduced plant uses for ``compliance`` / ``backlash`` [°]."""
        if self.delay_model is DelayModel.BACKLASH:
            return self.backlash_deg
        return self.support_windup_deg

    def gap_speed_factor(self, *, after_up: bool) -> float:
        """Speed of the motor in the play relative to Km·f_d(u), after an up / down motion."""
        extra = (
            self.gap_damping_after_up_nms_per_rad
            if after_up
            else self.gap_damping_after_down_nms_per_rad
        )
        base = self.damping_nms_per_rad + self.Bl_nm_per_a**2 / self.motor_resistance_ohm
        return base / (base + extra)

    @property
    def support_windup_deg(self) -> float:
        """Motor travel that winds the rubber from −Fc to +Fs on a reversal [°]."""
        return (self.coulomb_nm + self.stiction_nm) / self.support_stiffness_nm_per_rad / _DEG

    def angle_for_pressure_deg(self, pressure_bar: float) -> float:
        """Eq 23: the angle at which eq 20 gives ``pressure_bar``."""
        r = math.sqrt(max(pressure_bar, 0.0) * 1e5)
        return (self.beta_sqrt_pa_deg - self.gamma_deg * r) / (r - self.alpha_sqrt_pa)

    def pressure_for_angle_bar(self, angle_deg: float) -> float:
        """Eq 20: the quasi-steady pressure at the (delayed) angle, 0 below x1_zero."""
        r = (self.alpha_sqrt_pa * angle_deg + self.beta_sqrt_pa_deg) / (angle_deg + self.gamma_deg)
        return max(r, 0.0) ** 2 / 1e5 if angle_deg > self.x1_zero_deg else 0.0

    def replace(self, **changes: Any) -> PlantParams:
        """A copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)

    def table(self) -> list[tuple[str, str]]:
        """Every field and derived constant as (name, value) strings, for docs and logs."""
        rows = [(f.name, _repr(getattr(self, f.name))) for f in fields(self)]
        for name in (
            "Bl_nm_per_a",
            "damping_nms_per_rad",
            "coulomb_nm",
            "stiction_nm",
            "x1_zero_deg",
            "return_gap_deg",
            "nozzle_resistance",
            "return_slope_per_deg",
            "support_windup_deg",
        ):
            rows.append((name, f"{getattr(self, name):.6g}"))
        return rows
