"""Stage 7: the controller's gains against the paper's stability bounds.

From the ``trial`` metadata (Table II of the paper and the gains E, a of the SMC):

- Theorem 1 (LMI (31), solved by hand in eq 34): E < 1/h_max.
- Theorem 2 (eq 35, proof eqs 48–53): E < π/(2·h_max).
- Theorem 4 (eq 47, dead-zone uncertainty Δ_max ≤ c1 − c0, eq 42):
  E < π(c1 − c0) / (2·h_max·(c1 − c0 + Δ_max)).
- Eqs 29–30: m1 = u_d − Km·c1 > 0 and a > 0.

Then the same bounds with the delay the log itself shows (stage 3), so that a user learns
when the real delay voids the design: the paper's own 0.23 s exceeds its h_max = 0.2 s,
and π/(2·0.23) = 6.83 < E = 7.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.stages._check import Check, Status

__all__ = ["DesignCheck", "DesignParams", "design_check", "lmi31_max_gain"]


@dataclass(frozen=True)
class DesignParams:
    """Parameters of :func:`design_check`."""

    #: Δ_max of Theorem 4, V; None takes the largest eq 42 allows, c1 − c0.
    delta_max_v: float | None = None
    #: Solve LMI (31) numerically (only when cvxpy is importable; it is not a dependency).
    lmi: bool = True
    #: How far past h_max a measured delay must lie to exceed it, s. Half the last digit
    #: the check prints (h = 0.200 s), so that the verdict and the printed figure agree: a
    #: delay estimated at 0.2000008 s against h_max = 0.2 s does not "exceed" it.
    h_max_tolerance_s: float = 0.0005

    def __post_init__(self) -> None:
        if not (math.isfinite(self.h_max_tolerance_s) and self.h_max_tolerance_s >= 0):
            msg = f"DesignParams: h_max_tolerance_s must be ≥ 0, not {self.h_max_tolerance_s!r}"
            raise ValueError(msg)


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
    bound_theorem4: float | None
    max_delay_theorem2_s: float | None
    measured_delay_s: float | None
    bound_theorem1_measured: float | None
    bound_theorem2_measured: float | None
    bound_theorem4_measured: float | None
    lmi31_max_E: float | None
    lmi31_reason: str
    reason: str | None
    params: DesignParams = field(default=DesignParams(), repr=False)

    def _passes(self, bound: float | None) -> bool | None:
        return None if bound is None or self.E is None else bound > self.E

    @property
    def exceeds_h_max(self) -> bool | None:
        """The measured delay lies beyond h_max by more than ``h_max_tolerance_s``."""
        if self.measured_delay_s is None or self.h_max_s is None:
            return None
        return self.measured_delay_s > self.h_max_s + self.params.h_max_tolerance_s

    def to_dict(self) -> dict[str, Any]:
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
            "bound_theorem4": self.bound_theorem4,
            "passes_theorem1": self._passes(self.bound_theorem1),
            "passes_theorem2": self._passes(self.bound_theorem2),
            "passes_theorem4": self._passes(self.bound_theorem4),
            "max_delay_theorem2_s": self.max_delay_theorem2_s,
            "measured_delay_s": self.measured_delay_s,
            "measured_exceeds_h_max": self.exceeds_h_max,
            "bound_theorem1_measured": self.bound_theorem1_measured,
            "bound_theorem2_measured": self.bound_theorem2_measured,
            "bound_theorem4_measured": self.bound_theorem4_measured,
            "passes_theorem1_measured": self._passes(self.bound_theorem1_measured),
            "passes_theorem2_measured": self._passes(self.bound_theorem2_measured),
            "passes_theorem4_measured": self._passes(self.bound_theorem4_measured),
            "lmi31_max_E": self.lmi31_max_E,
            "lmi31_reason": self.lmi31_reason,
            "reason": self.reason,
        }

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
            ("Theorem 4: dead-zone margin", self.bound_theorem4, Status.WARN),
        ):
            if bound is None:
                continue
            ok = e < bound
            detail = f"E = {e:g} {'<' if ok else '≥'} {bound:.3f}"
            if name.startswith("Theorem 1") and not ok:
                detail += " (the LMI bound is conservative; Theorem 2 decides)"
            if name.startswith("Theorem 4") and self.sign_zero == "zero":
                detail += " (sign(0) = 0: dead-zone errors do not matter, Comment 1)"
                fail = Status.PASS if ok else Status.WARN
            out.append(Check(name, Status.PASS if ok else fail, detail))
        h = self.measured_delay_s
        if h is not None and self.bound_theorem2_measured is not None:
            ok = e < self.bound_theorem2_measured
            detail = f"h = {h:.3f} s: E = {e:g} {'<' if ok else '≥'} "
            detail += f"{self.bound_theorem2_measured:.3f}"
            if self.exceeds_h_max:
                detail += f"; h exceeds the design's h_max = {self.h_max_s:g} s"
            if not ok:
                detail += ": the log's delay voids the design"
            out.append(
                Check(
                    "Theorem 2 with the measured delay",
                    Status.PASS if ok else Status.FAIL,
                    detail,
                )
            )
        return out


def _num(meta: Mapping[str, str], key: str) -> float | None:
    try:
        x = float(meta[key])
    except (KeyError, ValueError, TypeError):
        return None
    return x if math.isfinite(x) else None


def _bounds(
    h: float | None, c0: float | None, c1: float | None, delta: float | None
) -> tuple[float | None, float | None, float | None]:
    if h is None or h <= 0:
        return None, None, None
    b1 = 1.0 / h
    b2 = math.pi / (2.0 * h)
    b4 = None
    if c0 is not None and c1 is not None and delta is not None:
        gap = c1 - c0
        # Eq 47; with c1 = c0 and Δ_max = 0 (no uncertainty) its limit is Theorem 2.
        b4 = b2 if gap + delta == 0 else b2 * gap / (gap + delta)
    return b1, b2, b4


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
    measured_delay_s: float | None,
    params: DesignParams = DesignParams(),
) -> DesignCheck:
    """The SMC's gains (metadata ``E``, ``a``, ``u_d_deg_s``, ``Km_deg_per_vs``, ``c0_v``,
    ``c1_v``, ``h_max_s``) against Theorems 1, 2 and 4 and eqs 29–30, then against the
    same bounds with ``measured_delay_s`` in place of h_max (pass the longer of the two
    directions' delays: the bound must hold for the worst one). ``max_delay_theorem2_s``
    = π/(2E) is the longest delay the gain tolerates. Non-SMC logs: ``applies`` false.
    """
    controller = metadata.get("controller") or None
    e = _num(metadata, "E")
    a = _num(metadata, "a")
    h_min = _num(metadata, "h_min_s")
    h_max = _num(metadata, "h_max_s")
    u_d = _num(metadata, "u_d_deg_s")
    km = _num(metadata, "Km_deg_per_vs")
    c0 = _num(metadata, "c0_v")
    c1 = _num(metadata, "c1_v")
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
    delta = params.delta_max_v
    if c0 is not None and c1 is not None and not 0 <= c0 <= c1:
        note = f"c0 = {c0:g} V, c1 = {c1:g} V violate 0 ≤ c0 ≤ c1 (eq 17): no Theorem 4"
        reason = note if reason is None else f"{reason}; {note}"
        c0 = c1 = delta = None
    if delta is None and c0 is not None and c1 is not None:
        delta = c1 - c0
    if delta is not None and c0 is not None and c1 is not None and delta > c1 - c0:
        note = f"Δ_max = {delta:g} V exceeds c1 − c0 = {c1 - c0:g} V (outside eq 42)"
        reason = note if reason is None else f"{reason}; {note}"
    b1, b2, b4 = _bounds(h_max, c0, c1, delta) if applies else (None, None, None)
    h_meas = measured_delay_s if measured_delay_s is not None and measured_delay_s > 0 else None
    m1, m2, m4 = _bounds(h_meas, c0, c1, delta) if applies else (None, None, None)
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
        bound_theorem4=b4,
        max_delay_theorem2_s=math.pi / (2 * e) if applies and e else None,
        measured_delay_s=h_meas,
        bound_theorem1_measured=m1,
        bound_theorem2_measured=m2,
        bound_theorem4_measured=m4,
        lmi31_max_E=lmi_e,
        lmi31_reason=lmi_why,
        reason=reason,
        params=params,
    )
