"""Stage 7: the controller's gains against the paper's stability bounds.

From the ``trial`` metadata (Table II of the paper and the gains E, a of the SMC; u_d,
Km, c0, c1 those the controller was designed with, ``controller_design_*`` when the log
has them, else the log's ``u_d_deg_s`` …):

- Theorem 1 (LMI (31), solved by hand in eq 34): E < 1/h_max.
- Theorem 2 (eq 35, proof eqs 48–53): E < π/(2·h_max). Exact for a *constant* delay h_max.
- A delay that varies in [h_min, h_max] (the paper's direction-dependent one): the
  classical sufficient condition for ẋ = −E·x(t − h(t)) is E·h_max < 3/2 (Myshkis 1949,
  Yorke 1970: the "3/2 theorem"), ``bound_time_varying_delay``. Between 3/2 and π/2 the
  design holds for a constant delay but is not proven for a varying one: a warning.
- Theorem 4 (eq 47, dead-zone uncertainty Δ_max ≤ c1 − c0, eq 42):
  E < π(c1 − c0) / (2·h_max·(c1 − c0 + Δ_max)), with Δ_max the explicit parameter
  ``DesignParams.delta_max_v`` (the result says which value was used). Comment 1's
  relaxation for sign(0) = 0 is not applied: in a sampled loop s is never exactly 0.
- Eqs 29–30: m1 = u_d − Km·c1 > 0 and a > 0.

Then the same Theorem 2 / 3/2 bounds with the *plant's* delay, so that a user learns when
the real delay voids the design (the paper's own 0.23 s exceeds its h_max = 0.2 s, and
π/(2·0.23) = 6.83 < E = 7). The plant's delay comes from, in this order, an identified
plant (``trial identify``, passed as ``plant``) or the delays the log's metadata declares
(the simulator's ``pure`` model: ``delay_up_s``, ``delay_down_s``); the result names the
source. The closed-loop lag of stage 3 is not such a delay (it is the play or compliance
plus the hydraulics at whatever voltages the loop used: 0.133 s on paper-fig2 where an
open-loop test of the same plant gives 0.227 s down): it is carried along as information
and gets no verdict.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Self

import numpy as np

from pipeline.stages._check import Check, Status
from pipeline.stages._result import build, one_row_frame
from trials.contract import designed_value

__all__ = [
    "DesignCheck",
    "DesignParams",
    "PlantDelay",
    "design_check",
    "lmi31_max_gain",
    "plant_delay_from_metadata",
]

#: E·h_max below this is stable for any delay varying in [0, h_max] (the 3/2 theorem).
TIME_VARYING_LIMIT: float = 1.5


@dataclass(frozen=True)
class DesignParams:
    """Parameters of :func:`design_check`."""

    #: Δ_max of Theorem 4 (eq 42), V: the largest deviation of the Coulomb level c0 the
    #: design must tolerate. Explicit, 0 by default (the dead zone as Table II gives it):
    #: taking c1 − c0 instead made the bound jump from π/(2h) at c1 = c0 to π/(4h) when
    #: c1 exceeds c0 by a millivolt.
    delta_max_v: float = 0.0
    #: Solve LMI (31) numerically (only when cvxpy is importable; it is not a dependency).
    lmi: bool = True
    #: How far past h_max a plant delay must lie to exceed it, s. Half the last digit
    #: the check prints (h = 0.200 s), so that the verdict and the printed figure agree: a
    #: delay of 0.2000008 s against h_max = 0.2 s does not "exceed" it.
    h_max_tolerance_s: float = 0.0005

    def __post_init__(self) -> None:
        if not (math.isfinite(self.h_max_tolerance_s) and self.h_max_tolerance_s >= 0):
            msg = f"DesignParams: h_max_tolerance_s must be ≥ 0, not {self.h_max_tolerance_s!r}"
            raise ValueError(msg)
        if not (math.isfinite(self.delta_max_v) and self.delta_max_v >= 0):
            msg = f"DesignParams: delta_max_v must be ≥ 0, not {self.delta_max_v!r}"
            raise ValueError(msg)


class PlantDelay(NamedTuple):
    """The plant's dead time per direction of valve motion [s] and where it came from."""

    up_s: float
    down_s: float
    #: e.g. ``"identified: plant.toml"``, ``"metadata: delay_model pure"``
    source: str

    @property
    def max_s(self) -> float:
        return max(self.up_s, self.down_s)

    @property
    def min_s(self) -> float:
        return min(self.up_s, self.down_s)


def plant_delay_from_metadata(metadata: Mapping[str, str]) -> PlantDelay | str:
    """The dead time the log's metadata declares, or why there is none.

    Only a transport delay is a delay in Theorem 2's sense: the simulator's ``pure``
    model declares ``delay_up_s`` / ``delay_down_s``, ``none`` declares no delay at all;
    a play (``backlash``) or a compliant support (``compliance``) has a dead time that
    depends on the voltage and is not declared (identify it: ``trial identify``).
    """
    model = metadata.get("delay_model") or None
    if model == "pure":
        up, down = _num(metadata, "delay_up_s"), _num(metadata, "delay_down_s")
        if up is not None and down is not None and up >= 0 and down >= 0:
            return PlantDelay(up, down, "metadata: delay_model pure (delay_up_s, delay_down_s)")
        return "delay_model is pure but delay_up_s / delay_down_s are missing"
    if model == "none":
        return PlantDelay(0.0, 0.0, "metadata: delay_model none")
    if model is None:
        return "the metadata declares no plant delay (no delay_model): identify the plant"
    return (
        f"the metadata declares no plant delay (delay_model {model}: a dead time that depends "
        "on the voltage, not a delay): identify the plant"
    )


@dataclass(frozen=True)
class DesignCheck:
    """Result of :func:`design_check`; ``None`` fields come with ``reason``."""

    controller: str | None
    applies: bool
    E: float | None
    a: float | None
    h_min_s: float | None
    h_max_s: float | None
    u_d_deg_s: float | None
    Km_deg_per_vs: float | None
    c0_v: float | None
    c1_v: float | None
    delta_max_v: float | None
    sign_zero: str | None
    m1_deg_s: float | None
    bound_theorem1: float | None
    bound_theorem2: float | None
    bound_time_varying_delay: float | None
    bound_theorem4: float | None
    theorem4_reason: str | None
    max_delay_theorem2_s: float | None
    closed_loop_lag_s: float | None
    plant_delay: PlantDelay | None
    plant_delay_reason: str | None
    bound_theorem2_plant: float | None
    bound_time_varying_plant: float | None
    lmi31_max_E: float | None
    lmi31_reason: str
    reason: str | None
    params: DesignParams = field(default=DesignParams(), repr=False)

    def _passes(self, bound: float | None) -> bool | None:
        return None if bound is None or self.E is None else bound > self.E

    @property
    def varying(self) -> bool:
        """The design's delay varies (h_min < h_max by more than the tolerance)."""
        if self.h_min_s is None or self.h_max_s is None:
            return True
        return self.h_max_s - self.h_min_s > self.params.h_max_tolerance_s

    @property
    def plant_varying(self) -> bool:
        p = self.plant_delay
        return p is not None and p.max_s - p.min_s > self.params.h_max_tolerance_s

    @property
    def plant_delay_max_s(self) -> float | None:
        """The plant's longer dead time (None: no plant delay known)."""
        return None if self.plant_delay is None else self.plant_delay.max_s

    @property
    def passes_theorem2(self) -> bool | None:
        """E below Theorem 2's bound (None: not an SMC log, or no bound)."""
        return self._passes(self.bound_theorem2)

    @property
    def exceeds_h_max(self) -> bool | None:
        """The plant's delay lies beyond h_max by more than ``h_max_tolerance_s``."""
        if self.plant_delay is None or self.h_max_s is None:
            return None
        return self.plant_delay.max_s > self.h_max_s + self.params.h_max_tolerance_s

    def to_dict(self) -> dict[str, Any]:
        p = self.plant_delay
        return {
            "controller": self.controller,
            "applies": self.applies,
            "E": self.E,
            "a": self.a,
            "h_min_s": self.h_min_s,
            "h_max_s": self.h_max_s,
            "u_d_deg_s": self.u_d_deg_s,
            "Km_deg_per_vs": self.Km_deg_per_vs,
            "c0_v": self.c0_v,
            "c1_v": self.c1_v,
            "delta_max_v": self.delta_max_v,
            "sign_zero": self.sign_zero,
            "m1_deg_s": self.m1_deg_s,
            "m1_positive": None if self.m1_deg_s is None else self.m1_deg_s > 0,
            "bound_theorem1": self.bound_theorem1,
            "bound_theorem2": self.bound_theorem2,
            "bound_time_varying_delay": self.bound_time_varying_delay,
            "bound_theorem4": self.bound_theorem4,
            "theorem4_reason": self.theorem4_reason,
            "passes_theorem1": self._passes(self.bound_theorem1),
            "passes_theorem2": self.passes_theorem2,
            "passes_time_varying_delay": self._passes(self.bound_time_varying_delay),
            "passes_theorem4": self._passes(self.bound_theorem4),
            "max_delay_theorem2_s": self.max_delay_theorem2_s,
            "closed_loop_lag_s": self.closed_loop_lag_s,
            "plant_delay_up_s": None if p is None else p.up_s,
            "plant_delay_down_s": None if p is None else p.down_s,
            "plant_delay_max_s": self.plant_delay_max_s,
            "plant_delay_source": None if p is None else p.source,
            "plant_delay_reason": self.plant_delay_reason,
            "plant_delay_exceeds_h_max": self.exceeds_h_max,
            "bound_theorem2_plant": self.bound_theorem2_plant,
            "bound_time_varying_plant": self.bound_time_varying_plant,
            "passes_theorem2_plant": self._passes(self.bound_theorem2_plant),
            "passes_time_varying_plant": self._passes(self.bound_time_varying_plant),
            "lmi31_max_E": self.lmi31_max_E,
            "lmi31_reason": self.lmi31_reason,
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, params: DesignParams | None = None) -> Self:
        """The result of :meth:`to_dict`; ``params`` (not in the JSON: the report's
        parameters hold them) default to the defaults."""
        up, down = d["plant_delay_up_s"], d["plant_delay_down_s"]
        plant = None if up is None else PlantDelay(up, down, d["plant_delay_source"])
        return build(cls, d, plant_delay=plant, params=params or DesignParams())

    def to_dataframe(self) -> Any:
        return one_row_frame(self.to_dict())

    def checks(self) -> list[Check]:
        if not self.applies or self.E is None:
            return [Check("Design bounds", Status.SKIP, self.reason or "not an SMC log")]
        e = self.E
        out: list[Check] = []
        if self.bound_theorem2 is None:
            out.append(Check("Design bounds", Status.SKIP, self.reason or "no h_max"))
        if e < 0:
            out.append(Check("E ≥ 0 (Theorem 2)", Status.FAIL, f"E = {e:g}"))
        if self.m1_deg_s is not None:
            ok = self.m1_deg_s > 0
            out.append(
                Check(
                    "m1 = u_d − Km·c1 > 0 (eq 29)",
                    Status.PASS if ok else Status.FAIL,
                    f"m1 = {self.m1_deg_s:.3f} °/s",
                )
            )
        if self.a is not None:
            out.append(
                Check(
                    "a > 0 (eq 30)", Status.PASS if self.a > 0 else Status.FAIL, f"a = {self.a:g}"
                )
            )
        for name, bound, fail in (
            ("Theorem 1: E < 1/h_max", self.bound_theorem1, Status.WARN),
            ("Theorem 2: E < π/(2·h_max)", self.bound_theorem2, Status.FAIL),
        ):
            if bound is None:
                continue
            ok = e < bound
            detail = f"E = {e:g} {'<' if ok else '≥'} {bound:.3f}"
            if name.startswith("Theorem 1") and not ok:
                detail += " (the LMI bound is conservative; Theorem 2 decides)"
            out.append(Check(name, Status.PASS if ok else fail, detail))
        if self.bound_time_varying_delay is not None and self.bound_theorem2 is not None:
            out.append(
                _varying_check(
                    "Time-varying delay: E·h_max < 3/2",
                    e,
                    self.bound_time_varying_delay,
                    self.bound_theorem2,
                    varying=self.varying,
                    prefix=f"h ∈ [{self.h_min_s:g}, {self.h_max_s:g}] s: ",
                )
            )
        out.append(self._theorem4_check(e))
        out.append(self._plant_check(e))
        return out

    def _theorem4_check(self, e: float) -> Check:
        name = "Theorem 4: dead-zone margin"
        if self.bound_theorem4 is None:
            return Check(name, Status.SKIP, self.theorem4_reason or "no dead zone in the metadata")
        ok = e < self.bound_theorem4
        detail = f"E = {e:g} {'<' if ok else '≥'} {self.bound_theorem4:.3f}"
        detail += f" with Δ_max = {self.delta_max_v:g} V (design.delta_max_v)"
        if self.sign_zero == "zero":
            detail += "; sign(0) = 0 is no relaxation here: s is never exactly 0 when sampled"
        return Check(name, Status.PASS if ok else Status.WARN, detail)

    def _plant_check(self, e: float) -> Check:
        name = "Theorem 2 with the plant's delay"
        p = self.plant_delay
        if p is None:
            return Check(name, Status.SKIP, self.plant_delay_reason or "no plant delay")
        where = f"{p.source}; up {p.up_s:.3f} s, down {p.down_s:.3f} s"
        if self.bound_theorem2_plant is None or self.bound_time_varying_plant is None:
            return Check(name, Status.PASS, f"no delay ({where}): any E ≥ 0")
        check = _varying_check(
            name,
            e,
            self.bound_time_varying_plant,
            self.bound_theorem2_plant,
            varying=self.plant_varying,
            prefix=f"h_max = {p.max_s:.3f} s ({where}): ",
        )
        detail = check.detail
        if self.exceeds_h_max:
            detail += f"; h exceeds the design's h_max = {self.h_max_s:g} s"
        if check.status is Status.FAIL:
            detail += ": the plant's delay voids the design"
        return Check(name, check.status, detail)


def _varying_check(
    name: str, e: float, b_varying: float, b_constant: float, *, varying: bool, prefix: str
) -> Check:
    """PASS below 3/(2h), FAIL from π/(2h) on, between them WARN for a varying delay (for
    a constant one Theorem 2 is exact and it passes)."""
    if e >= b_constant:
        return Check(name, Status.FAIL, f"{prefix}E = {e:g} ≥ π/(2h) = {b_constant:.3f}")
    if e < b_varying:
        return Check(name, Status.PASS, f"{prefix}E = {e:g} < 3/(2h) = {b_varying:.3f}")
    if not varying:
        return Check(
            name,
            Status.PASS,
            f"{prefix}E = {e:g} < π/(2h) = {b_constant:.3f} (a constant delay: Theorem 2 is exact)",
        )
    return Check(
        name,
        Status.WARN,
        f"{prefix}3/(2h) = {b_varying:.3f} ≤ E = {e:g} < π/(2h) = {b_constant:.3f}: "
        "stable for a constant delay, not proven for one that varies",
    )


def _num(meta: Mapping[str, str], key: str) -> float | None:
    return _finite(meta.get(key))


def _finite(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        x = float(text)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def _design_num(meta: Mapping[str, str], key: str) -> float | None:
    """``key`` of the model the controller was designed with: the simulator writes it as
    ``controller_design_KEY`` (the plan's ``controller.design_*``, else the plant's value)
    beside the plant's own ``KEY``; a rig's log and an older one carry ``KEY`` alone (a
    rig announces the values its controller is configured with)."""
    return _finite(designed_value(meta, key))


def _bounds(
    h: float | None, c0: float | None, c1: float | None, delta: float | None
) -> tuple[float | None, float | None, float | None, float | None]:
    """(Theorem 1, Theorem 2, 3/2 theorem, Theorem 4) bounds on E for the delay h."""
    if h is None or h <= 0:
        return None, None, None, None
    b1 = 1.0 / h
    b2 = math.pi / (2.0 * h)
    b4 = None
    if c0 is not None and c1 is not None and delta is not None:
        gap = c1 - c0
        # Eq 47; with Δ_max = 0 (no uncertainty) it is Theorem 2 whatever c1 − c0 is.
        b4 = b2 if delta == 0 else b2 * gap / (gap + delta)
    return b1, b2, TIME_VARYING_LIMIT / h, b4


def lmi31_max_gain(h_max_s: float) -> tuple[float | None, str]:
    """The largest E = W/S for which LMI (31) is feasible, solved numerically with cvxpy.

    The LMI is bilinear in ε and (W, S); for a fixed ε it is linear and homogeneous, so S is
    fixed to 1, W maximised subject to the matrix ⪯ −10⁻⁹·I, and ε swept on a log grid.
    (By a Schur complement the exact supremum is 1/h_max, reached at ε = 1: eq 34.)
    """
    if importlib.util.find_spec("cvxpy") is None:
        return None, "cvxpy is not installed (optional): LMI (31) not solved numerically"
    cp: Any = importlib.import_module("cvxpy")  # optional: imported only when present

    best: float | None = None
    for eps in [10.0**k for k in (-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0)]:
        w = cp.Variable()
        m = cp.bmat(
            [
                [-2 * w / h_max_s, -eps * w, -w],
                [-eps * w, -eps * 1.0, 0.0],
                [-w, 0.0, -eps * 1.0],
            ]
        )
        prob = cp.Problem(cp.Maximize(w), [0.5 * (m + m.T) << -1e-9 * np.eye(3)])
        try:
            prob.solve()
        except cp.error.SolverError as exc:
            return None, f"cvxpy failed on LMI (31): {exc}"
        if prob.status in ("optimal", "optimal_inaccurate") and w.value is not None:
            best = float(w.value) if best is None else max(best, float(w.value))
    if best is None:
        return None, "LMI (31) infeasible for every ε tried"
    return best, "LMI (31) solved with cvxpy over ε ∈ [0.1, 10]"


def design_check(
    metadata: Mapping[str, str],
    *,
    closed_loop_lag_s: float | None = None,
    plant: PlantDelay | None = None,
    params: DesignParams = DesignParams(),
) -> DesignCheck:
    """The SMC's gains (metadata ``E``, ``a``, ``u_d_deg_s``, ``Km_deg_per_vs``, ``c0_v``,
    ``c1_v`` — each the ``controller_design_`` one when given —, ``h_min_s``,
    ``h_max_s``) against Theorems 1, 2 and 4, the 3/2 theorem and eqs 29–30, then
    Theorem 2 and the 3/2 theorem with the plant's slowest dead time: ``plant`` when given
    (an identified plant), else what the metadata declares
    (:func:`plant_delay_from_metadata`). ``closed_loop_lag_s`` (stage 3) is only carried
    along. ``max_delay_theorem2_s`` = π/(2E) is the longest constant delay the gain
    tolerates. Non-SMC logs: ``applies`` false.
    """
    controller = metadata.get("controller") or None
    e = _num(metadata, "E")
    a = _num(metadata, "a")
    h_min = _num(metadata, "h_min_s")
    h_max = _num(metadata, "h_max_s")
    u_d = _design_num(metadata, "u_d_deg_s")
    km = _design_num(metadata, "Km_deg_per_vs")
    c0 = _design_num(metadata, "c0_v")
    c1 = _design_num(metadata, "c1_v")
    sign_zero = metadata.get("sign_zero") or None
    applies = controller in (None, "smc") and e is not None
    reason: str | None = None
    if controller not in (None, "smc"):
        reason = f"controller is {controller!r}: the SMC design bounds do not apply"
    elif e is None:
        reason = "no numeric E in the metadata"
    elif h_max is None or h_max <= 0:
        reason = "no positive h_max_s in the metadata"
    elif e < 0:
        reason = f"E = {e:g} < 0: Theorem 2 assumes E ≥ 0"
    delta: float | None = params.delta_max_v
    t4_reason: str | None = None
    if c0 is None or c1 is None:
        t4_reason = "no c0_v / c1_v in the metadata"
        delta = None
    elif not 0 <= c0 <= c1:
        t4_reason = f"c0 = {c0:g} V, c1 = {c1:g} V violate 0 ≤ c0 ≤ c1 (eq 17): no Theorem 4"
        c0 = c1 = delta = None
    elif params.delta_max_v > c1 - c0 + 1e-12:
        t4_reason = (
            f"Δ_max = {params.delta_max_v:g} V exceeds c1 − c0 = {c1 - c0:g} V "
            "(outside eq 42): Theorem 4 does not apply"
        )
        delta = None
    b1, b2, bv, b4 = _bounds(h_max, c0, c1, delta) if applies else (None, None, None, None)
    lag = closed_loop_lag_s if closed_loop_lag_s is not None and closed_loop_lag_s > 0 else None
    found = plant if plant is not None else plant_delay_from_metadata(metadata)
    plant_delay = found if isinstance(found, PlantDelay) else None
    plant_reason = found if isinstance(found, str) else None
    pb2 = pbv = None
    if applies and plant_delay is not None:
        _, pb2, pbv, _ = _bounds(plant_delay.max_s, None, None, None)
    lmi_e: float | None = None
    lmi_why = "not requested"
    if applies and params.lmi and h_max is not None and h_max > 0:
        lmi_e, lmi_why = lmi31_max_gain(h_max)
    elif not applies:
        lmi_why = reason or "not applicable"
    return DesignCheck(
        controller=controller,
        applies=applies,
        E=e,
        a=a,
        h_min_s=h_min,
        h_max_s=h_max,
        u_d_deg_s=u_d,
        Km_deg_per_vs=km,
        c0_v=c0,
        c1_v=c1,
        delta_max_v=delta,
        sign_zero=sign_zero,
        m1_deg_s=u_d - km * c1 if applies and u_d is not None and km and c1 is not None else None,
        bound_theorem1=b1,
        bound_theorem2=b2,
        bound_time_varying_delay=bv,
        bound_theorem4=b4,
        theorem4_reason=t4_reason,
        max_delay_theorem2_s=math.pi / (2 * e) if applies and e else None,
        closed_loop_lag_s=lag,
        plant_delay=plant_delay,
        plant_delay_reason=plant_reason,
        bound_theorem2_plant=pb2,
        bound_time_varying_plant=pbv,
        lmi31_max_E=lmi_e,
        lmi31_reason=lmi_why,
        reason=reason,
        params=params,
    )
