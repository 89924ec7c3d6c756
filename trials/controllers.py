"""A plan's ``[controller]`` table, typed: one frozen dataclass a controller kind.

``kind = "smc" | "pid" | "open_loop"`` picks the class (:data:`CONTROLLERS`); the other
keys of the table are its field names, and a key the plan leaves out takes the field's
default (a field without one is required). Each class checks its own values when it is
built (:class:`PlanError` naming ``controller.<key>``), so a gain that reaches the
simulator is valid whoever built it. The simulator packs them into its kernel's slots
in one place (``recorder.sim.source.controller_vector``).

The SMC's ``design_*`` fields are its design model (Km, c0, c1, u_d of eqs 21 and 39):
None, the default, is "the plant's own value" (``plant.<key>``), so a controller left
alone is redesigned for every plant a sweep draws; a value keeps one fixed design while
the plant varies (``trial robustness`` of one design, not of the design method).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from typing import Any, ClassVar, Final

from trials.errors import PlanError

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_KEYS",
    "DESIGN_KEYS",
    "REQUIRED",
    "ControllerGains",
    "OpenLoopGains",
    "PidGains",
    "SmcGains",
]

#: sign(0) of the SMC's switching term: "zero" (sign(0) = 0) or "one" (sign(0) = +1).
SIGN_ZERO_CHOICES: Final = ("zero", "one")


def _check_gains(gains: ControllerGains, *, positive: tuple[str, ...] = ("u_max_v",)) -> None:
    """Every float field finite and >= 0, those in ``positive`` > 0."""
    for f in fields(gains):
        value = getattr(gains, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue  # sign_zero, voltage_schedule, an unset design key: checked by their class
        if not math.isfinite(value):
            raise PlanError(f"controller.{f.name}: must be finite, got {value!r}")
        if f.name in positive and value <= 0.0:
            raise PlanError(f"controller.{f.name}: must be > 0, got {value!r}")
        if value < 0.0:
            raise PlanError(f"controller.{f.name}: must be >= 0, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class SmcGains:
    """The sliding-mode controller: observer eq 21 and control law eq 39 (the paper's
    design: E = 7, a = 10, ĥ = 0)."""

    KIND: ClassVar[str] = "smc"

    #: Observer gain E of eqs 21 and 39 [1/s].
    E: float = 7.0
    #: Gain a of the sliding variable s = x̂1 − x̂d in eq 39 [1/s].
    a: float = 10.0
    #: The observer's estimate ĥ of the delay [s] (rounded to whole samples).
    h_hat_s: float = 0.0
    #: sign(0) in eq 39: one of :data:`SIGN_ZERO_CHOICES`.
    sign_zero: str = "zero"
    #: The applied voltage saturates at ±u_max_v [V].
    u_max_v: float = 14.0
    #: The design model's motor gain Km of eqs 21 and 39 [°/(V·s)]; None: plant.Km_deg_per_vs.
    design_Km_deg_per_vs: float | None = None
    #: The design model's dead-zone offset c0 of eq 17 [V]; None: plant.c0_v.
    design_c0_v: float | None = None
    #: The design model's dead-zone threshold c1 of eq 17 [V]; None: plant.c1_v.
    design_c1_v: float | None = None
    #: The design model's switching gain u_d of eq 39 [°/s]; None: plant.u_d_deg_s.
    design_u_d_deg_s: float | None = None

    def __post_init__(self) -> None:
        _check_gains(self, positive=("u_max_v", "design_Km_deg_per_vs"))
        c0, c1 = self.design_c0_v, self.design_c1_v
        if c0 is not None and c1 is not None and c1 < c0:
            raise PlanError(
                f"controller.design_c1_v: must be >= design_c0_v ({c0:g}), as eq 17 requires, "
                f"got {c1!r}"
            )
        if self.sign_zero not in SIGN_ZERO_CHOICES:
            raise PlanError(
                f"controller.sign_zero: expected 'zero' or 'one', got {self.sign_zero!r}"
            )


@dataclass(frozen=True, kw_only=True)
class PidGains:
    """The paper's Fig. 4 baseline: a proportional angle loop with a PID on the pressure
    error around it; derivative on the measurement through a first-order filter."""

    KIND: ClassVar[str] = "pid"

    #: Proportional gain on the pressure error [V/bar].
    kp_v_per_bar: float
    #: Integral gain [V/(bar·s)].
    ki_v_per_bar_s: float
    #: Derivative gain on the measured pressure [V·s/bar].
    kd_v_s_per_bar: float = 0.0
    #: Gain of the inner angle loop [V/°].
    inner_kp_v_per_deg: float
    #: Time constant of the derivative's first-order filter [s].
    derivative_filter_s: float = 0.02
    #: The applied voltage saturates at ±u_max_v [V].
    u_max_v: float = 14.0

    def __post_init__(self) -> None:
        _check_gains(self)


@dataclass(frozen=True, kw_only=True)
class OpenLoopGains:
    """A schedule of voltages, no feedback."""

    KIND: ClassVar[str] = "open_loop"

    #: Piecewise constant (time_s, voltage_v) pairs, the first at 0, times increasing.
    voltage_schedule: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    #: The applied voltage saturates at ±u_max_v [V].
    u_max_v: float = 14.0

    def __post_init__(self) -> None:
        _check_gains(self)
        if not self.voltage_schedule or self.voltage_schedule[0][0] != 0.0:
            raise PlanError("controller.voltage_schedule: the first entry must be at time 0")


#: The gains of one controller kind.
ControllerGains = SmcGains | PidGains | OpenLoopGains

#: Each controller kind's gains class, by the plan's name for it.
CONTROLLERS: Final[dict[str, type[SmcGains] | type[PidGains] | type[OpenLoopGains]]] = {
    cls.KIND: cls for cls in (SmcGains, PidGains, OpenLoopGains)
}

#: The default of a key a plan must give (:data:`CONTROLLER_KEYS`).
REQUIRED: Final = MISSING

#: The keys each controller kind takes, with their defaults (:data:`REQUIRED`: none; None:
#: the plant's own value, a ``design_*`` key).
CONTROLLER_KEYS: Final[dict[str, dict[str, Any]]] = {
    kind: {f.name: f.default for f in fields(cls)} for kind, cls in CONTROLLERS.items()
}

#: The SMC's design-model keys, each named ``design_`` + the plant key it stands for.
DESIGN_KEYS: Final = tuple(k for k in CONTROLLER_KEYS["smc"] if k.startswith("design_"))


def gains_table(gains: ControllerGains) -> dict[str, Any]:
    """The gains as a ``[controller]`` table without ``kind``: field name → value; a
    design key left to the plant's value (None, not a TOML value) is absent."""
    table = {f.name: getattr(gains, f.name) for f in fields(gains)}
    return {k: v for k, v in table.items() if v is not None}
