"""Plant identification: the reduced model's parameters from an open-loop pulse log.

The paper (section IV): "Km can be determined rather easily by regression … the dead
zone parameters are more difficult to determine and are more subject to variations in
time." The log is one of open-loop voltage pulses with rests (the bundled plan
``identify``); the model is the reduced one, eq 16 with the dead zone of eq 17 and a dead
time per direction, read through eq 20:

    ẋ1 = Km·f_d(u),   f_d(u) = u − c0·sign(u) if |u| ≥ c1, else 0,
    angle_meas(t) = x1(t − h_dir(u)).

Method, all by least squares (scipy.optimize):

1. *Pulses*: runs of one constant non-zero voltage. Each is fitted on
   ``angle_meas_deg`` (a centred ``smooth_s`` moving average, which removes the 23 Hz
   pump line without shifting a ramp), from ``pre_s`` before the pulse to the next one,
   by a clipped ramp y0 + r·clip(t − t_a, 0, t_b − t_a): ``dead_time_s`` = t_a − start
   (where the ramp meets the level before it, the rig's way of reading a dead time),
   ``stop_lag_s`` = t_b − end, ``rate_deg_s`` = r. A pulse that moves less than
   ``min_travel_deg`` is *still*. ``kind``: ``reversal`` (the last moving pulse went the
   other way: a play must be crossed), ``same`` (it went the same way) or ``first``.
2. *Km, c0*: |r| = Km·|u| − Km·c0 over the moving pulses whose ramp lasts at least
   ``min_ramp_s``, a linear regression; c0 = −intercept/slope, its σ by the delta method.
3. *c1* (stiction, eq 17: c0 ≤ c1): the data bound it from below by the largest |u| of a
   still pulse that follows a moving pulse in the same direction (nothing to cross) and
   by c0, from above by the smallest |u| that moved. ``c1_v`` is the lower bound, its σ
   that of a uniform spread over the interval (the paper: "c1 is very difficult to
   measure accurately").
4. *Dead time per direction and voltage* (up: u > 0, the angle and the pressure rise):
   h = d0 + d1/(|u| − c0) fitted per direction and kind (d1 = 0 for a transport delay; a
   play of width w crossed at a speed k·Km·f_d(u) gives d1 = w/(k·Km)). ``delay_up_s``,
   ``delay_down_s``: the slowest dead time seen in each direction.
5. *Eq 20* (α, β, γ), only where the data support it: the angle is seen only through
   the pressure, so from pressure alone eq 20 and Km are determined only together (an
   affine change of the angle is absorbed by α, β, γ and Km). With a logged valve angle
   (``/sprayer/plant.valve_angle_deg``: the simulator's truth, or an angle sensor), the
   means over the settled part of each rest give √p·x = α·x + β − γ·√p, linear in
   (α, β, γ).
6. *Fit quality*: the identified model (its ``delay_up_s`` / ``delay_down_s``) run over
   every pulse window from the measured angle at the window's start (a pulse-ahead
   prediction), mapped to pressure through the log's own (angle, pressure) pairs; fit in
   % = 100·(1 − ‖y − ŷ‖/‖y − mean y‖) (the NRMSE fit of MATLAB's ``compare``), for the
   pressure and for the angle.

Uncertainties are 1σ from the residual scatter (regressions) or the Jacobian (pulse
fits, which ignore the correlation the smoothing adds: read them as lower bounds).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy import optimize

from pipeline._identify_map import Eq20Fit, eq20_fit, prediction_fit, smooth
from pipeline.log import TrialLog
from pipeline.stages._check import Check, Status
from trials.errors import IdentificationError

__all__ = [
    "DeadTimeFit",
    "Eq20Fit",
    "IdentifiedPlant",
    "IdentifyParams",
    "Pulse",
    "identify",
]

PulseKind = Literal["first", "reversal", "same"]

#: Below this pressure fit (%) the identified model is said to describe the plant poorly.
MIN_FIT_PCT = 80.0


@dataclass(frozen=True)
class IdentifyParams:
    """Parameters of :func:`identify` (see the module docstring)."""

    #: centred moving average of the measured angle [s]: one period of the 23 Hz line
    smooth_s: float = 1.0 / 23.0
    #: samples before a pulse that fix its starting level [s]
    pre_s: float = 0.3
    #: a pulse that moves less is still [°] (the 0.005 bar sensor noise is 0.01° of angle)
    min_travel_deg: float = 0.05
    #: a ramp that starts later after the pulse's start is no response to it [s]
    max_dead_time_s: float = 2.0
    #: shortest ramp whose slope enters the Km, c0 regression [s]: the full plant's 45 ms of
    #: hydraulic lag rounds a shorter one (Km 13 % low with the 0.09 s ramps at 8 V)
    min_ramp_s: float = 0.2
    #: |u| below this is a rest [V]
    rest_v: float = 0.05
    #: part of a rest, from its end, averaged for eq 20 (the valve settled) [s]
    rest_average_s: float = 0.4
    #: a rest is used for eq 20 only if it lasts this long [s]
    min_rest_s: float = 0.6

    def __post_init__(self) -> None:
        for name in ("smooth_s", "pre_s", "min_travel_deg", "min_ramp_s", "rest_v"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                msg = f"IdentifyParams: {name} must be > 0, not {value!r}"
                raise ValueError(msg)


@dataclass(frozen=True)
class Pulse:
    """One open-loop pulse and its clipped-ramp fit (times in s from the log start)."""

    start_s: float
    duration_s: float
    voltage_v: float
    kind: PulseKind
    moved: bool
    travel_deg: float
    rate_deg_s: float | None
    rate_sd_deg_s: float | None
    dead_time_s: float | None
    dead_time_sd_s: float | None
    stop_lag_s: float | None
    ramp_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class DeadTimeFit:
    """h = d0 + d1/(|u| − c0) for one direction and kind of pulse."""

    direction: Literal["up", "down"]
    kind: PulseKind
    pulses: int
    voltages_v: tuple[float, ...]
    d0_s: float | None
    d0_sd_s: float | None
    d1_vs: float | None
    d1_sd_vs: float | None
    rms_s: float | None
    max_s: float | None

    def at(self, voltage_v: float, c0_v: float) -> float | None:
        """The fitted dead time at ``voltage_v`` [s]."""
        if self.d0_s is None or self.d1_vs is None or abs(voltage_v) <= c0_v:
            return None
        return self.d0_s + self.d1_vs / (abs(voltage_v) - c0_v)

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "voltages_v": list(self.voltages_v)}


@dataclass(frozen=True)
class IdentifiedPlant:
    """The reduced model identified from a log (``None`` fields come with a reason)."""

    source: str
    Km_deg_per_vs: float
    Km_sd: float
    c0_v: float
    c0_sd: float
    c1_v: float
    c1_sd: float
    c1_upper_v: float
    delay_up_s: float
    delay_down_s: float
    delay_up_sd_s: float
    delay_down_sd_s: float
    dead_times: tuple[DeadTimeFit, ...]
    eq20: Eq20Fit
    pressure_fit_pct: float
    angle_fit_pct: float
    pulses: tuple[Pulse, ...]
    notes: tuple[str, ...] = ()

    @property
    def h_max_s(self) -> float:
        """The slowest identified dead time (what Theorem 2 must cover)."""
        return max(self.delay_up_s, self.delay_down_s)

    def plant_table(self) -> dict[str, Any]:
        """The keys of a plan's ``[plant]`` table (a reduced plant with a pure delay)."""
        out: dict[str, Any] = {
            "model": "reduced",
            "delay_model": "pure",
            "Km_deg_per_vs": self.Km_deg_per_vs,
            "c0_v": self.c0_v,
            "c1_v": self.c1_v,
            "delay_up_s": self.delay_up_s,
            "delay_down_s": self.delay_down_s,
        }
        e = self.eq20
        if e.alpha_sqrt_pa is not None:
            out.update(
                alpha_sqrt_pa=e.alpha_sqrt_pa,
                beta_sqrt_pa_deg=e.beta_sqrt_pa_deg,
                gamma_deg=e.gamma_deg,
            )
        return out

    def uncertainty_table(self) -> dict[str, float]:
        """1σ of every identified ``[plant]`` key."""
        out = {
            "Km_deg_per_vs": self.Km_sd,
            "c0_v": self.c0_sd,
            "c1_v": self.c1_sd,
            "delay_up_s": self.delay_up_sd_s,
            "delay_down_s": self.delay_down_sd_s,
        }
        e = self.eq20
        if e.alpha_sd is not None and e.beta_sd is not None and e.gamma_sd is not None:
            out.update(alpha_sqrt_pa=e.alpha_sd, beta_sqrt_pa_deg=e.beta_sd, gamma_deg=e.gamma_sd)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "plant": self.plant_table(),
            "uncertainty": self.uncertainty_table(),
            "c1_upper_v": self.c1_upper_v,
            "h_max_s": self.h_max_s,
            "fit": {
                "pressure_fit_pct": self.pressure_fit_pct,
                "angle_fit_pct": self.angle_fit_pct,
            },
            "dead_times": [d.to_dict() for d in self.dead_times],
            "eq20": self.eq20.to_dict(),
            "pulses": [p.to_dict() for p in self.pulses],
            "notes": list(self.notes),
        }

    def checks(self) -> list[Check]:
        """The identification's verdicts: how well the model predicts, what it is."""
        fit = self.pressure_fit_pct
        out = [
            Check(
                "identified model predicts the pressure",
                Status.PASS if fit >= MIN_FIT_PCT else Status.WARN,
                f"fit {fit:.1f} % (pulse-ahead; below {MIN_FIT_PCT:g} % the reduced model "
                "with a pure delay describes this plant poorly)",
            ),
            Check(
                "Km, c0 by regression",
                Status.PASS,
                f"Km = {self.Km_deg_per_vs:.4g} ± {self.Km_sd:.2g} °/(V·s), "
                f"c0 = {self.c0_v:.4g} ± {self.c0_sd:.2g} V",
            ),
        ]
        e = self.eq20
        if e.reason is not None:
            out.append(Check("eq 20", Status.SKIP, e.reason))
        else:
            out.append(
                Check("eq 20", Status.PASS, f"from {e.rests} rests, rms {e.rms_bar:.4f} bar")
            )
        out += [Check("dead time", Status.WARN, note) for note in self.notes]
        return out

    def to_dataframe(self) -> Any:
        """One row a pulse."""
        import pandas as pd

        return pd.DataFrame([p.to_dict() for p in self.pulses])


def identify(log: TrialLog, *, params: IdentifyParams = IdentifyParams()) -> IdentifiedPlant:
    """Identify the reduced model from an open-loop pulse log (module docstring).

    Raises :class:`IdentificationError` when the log is not one (no voltage or measured
    angle, a closed loop, fewer than two voltage levels that moved the valve).
    """
    state = log.state
    where = log.path or "log"
    for name in ("voltage_v", "angle_meas_deg", "pressure_bar"):
        if name not in state:
            raise IdentificationError(f"{where}: no {name} in /sprayer/state: cannot identify")
    if (kind := log.metadata.get("controller")) not in (None, "", "open_loop"):
        raise IdentificationError(
            f"{where}: a closed-loop log (controller {kind}): identify needs open-loop pulses "
            "(record the plan 'identify')"
        )
    t = log.seconds(state.time_ns)
    u = np.asarray(state["voltage_v"], dtype=np.float64)
    angle = np.asarray(state["angle_meas_deg"], dtype=np.float64)
    pressure = np.asarray(state["pressure_bar"], dtype=np.float64)
    if t.size < 10:
        raise IdentificationError(f"{where}: too short to identify ({t.size} samples)")
    fs = (t.size - 1) / (t[-1] - t[0]) if t[-1] > t[0] else 1.0
    n_smooth = max(1, round(params.smooth_s * fs))
    smoothed = smooth(angle, n_smooth)
    runs = _pulse_runs(u, params.rest_v)
    if not runs:
        raise IdentificationError(f"{where}: no voltage pulses (|u| > {params.rest_v:g} V)")
    pulses = _fit_pulses(t, u, smoothed, runs, params, n_smooth)
    km, km_sd, c0, c0_sd = _km_c0(pulses, params, where)
    c1, c1_sd, c1_upper = _c1(pulses, c0)
    dead = tuple(
        _dead_time_fit(pulses, direction, kind, c0)
        for direction in ("up", "down")
        for kind in ("reversal", "same")
    )
    up, up_sd = _slowest(pulses, +1)
    down, down_sd = _slowest(pulses, -1)
    notes: list[str] = []
    if up is None or down is None:
        missing = "up" if up is None else "down"
        raise IdentificationError(f"{where}: no pulse moved the valve {missing}: no dead time")
    eq20 = eq20_fit(log, u, params)
    fit_p, fit_a = prediction_fit(
        t, u, angle, smoothed, pressure, runs, km=km, c0=c0, c1=c1, up=up, down=down
    )
    if any(p.kind == "reversal" for p in pulses if p.moved):
        rev = [d for d in dead if d.kind == "reversal" and d.max_s is not None]
        same = [d for d in dead if d.kind == "same" and d.max_s is not None]
        if rev and same and max(d.max_s or 0 for d in rev) > 1.5 * max(d.max_s or 0 for d in same):
            notes.append(
                "the dead time after a reversal is much longer than without one: a play or a "
                "compliance, not a transport delay (delay_up_s / delay_down_s are the slowest)"
            )
    return IdentifiedPlant(
        source=where,
        Km_deg_per_vs=km,
        Km_sd=km_sd,
        c0_v=c0,
        c0_sd=c0_sd,
        c1_v=c1,
        c1_sd=c1_sd,
        c1_upper_v=c1_upper,
        delay_up_s=up,
        delay_down_s=down,
        delay_up_sd_s=up_sd,
        delay_down_sd_s=down_sd,
        dead_times=dead,
        eq20=eq20,
        pressure_fit_pct=fit_p,
        angle_fit_pct=fit_a,
        pulses=tuple(pulses),
        notes=tuple(notes),
    )


def _pulse_runs(u: np.ndarray, rest_v: float) -> list[tuple[int, int]]:
    """[start, end) index ranges of one constant voltage with |u| > rest_v."""
    change = np.flatnonzero(np.diff(u) != 0.0) + 1
    edges = np.concatenate(([0], change, [u.size]))
    return [
        (int(a), int(b))
        for a, b in itertools.pairwise(edges)
        if abs(u[a]) > rest_v and np.isfinite(u[a])
    ]


def _fit_pulses(
    t: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    runs: list[tuple[int, int]],
    params: IdentifyParams,
    n_smooth: int,
) -> list[Pulse]:
    out: list[Pulse] = []
    last_sign = 0
    for i, (a, b) in enumerate(runs):
        t0, t1 = t[a], t[b] if b < t.size else t[-1]
        nxt = runs[i + 1][0] if i + 1 < len(runs) else t.size
        lo = int(np.searchsorted(t, t0 - params.pre_s))
        if i > 0:
            lo = max(lo, runs[i - 1][1])
        tt, yy = t[lo:nxt], y[lo:nxt]
        good = np.isfinite(yy)
        tt, yy = tt[good], yy[good]
        sign = 1 if u[a] > 0 else -1
        kind: PulseKind = (
            "first" if last_sign == 0 else ("same" if sign == last_sign else "reversal")
        )
        base = float(np.median(yy[tt <= t0])) if np.any(tt <= t0) else float(yy[0])
        end = yy[tt >= tt[-1] - params.pre_s] if yy.size else yy
        travel = float(np.median(end) - base) if end.size else 0.0
        moved = yy.size > 8 and abs(travel) >= params.min_travel_deg
        fit = _ramp_fit(tt, yy, t0, t1, base, travel, n_smooth) if moved else None
        if fit is not None:
            _, r, ta, tb = fit[0]
            if abs(r * (tb - ta)) < params.min_travel_deg or ta - t0 > params.max_dead_time_s:
                fit = None
        if fit is None:
            out.append(
                Pulse(
                    t0,
                    t1 - t0,
                    float(u[a]),
                    kind,
                    False,
                    travel,
                    None,
                    None,
                    None,
                    None,
                    None,
                    None,
                )
            )
            continue
        last_sign = sign
        (_y0, r, ta, tb), sd = fit
        out.append(
            Pulse(
                start_s=float(t0),
                duration_s=float(t1 - t0),
                voltage_v=float(u[a]),
                kind=kind,
                moved=True,
                travel_deg=travel,
                rate_deg_s=r,
                rate_sd_deg_s=sd[1],
                dead_time_s=ta - t0,
                dead_time_sd_s=sd[2],
                stop_lag_s=tb - t1,
                ramp_s=tb - ta,
            )
        )
    return out


def _ramp_fit(
    tt: np.ndarray,
    yy: np.ndarray,
    t0: float,
    t1: float,
    base: float,
    travel: float,
    n_smooth: int,
) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]] | None:
    """Least-squares clipped ramp (y0, r, t_a, t_b) and the σ of each, or None. The ramp
    goes through the same moving average as the data: a short ramp's rounded corners
    would otherwise bias its slope (−3 % at 0.13 s with the 43 ms average)."""

    def model(p: np.ndarray) -> np.ndarray:
        y0, r, ta, tb = p
        ramp = y0 + r * np.clip(tt - ta, 0.0, max(tb - ta, 0.0))
        return smooth(np.asarray(ramp, dtype=np.float64), n_smooth)

    span = tt[-1] - t0
    # start from a ramp over the pulse shifted by a tenth of the rest: a play or delay
    ta0, tb0 = t0 + 0.05 * span, t1 + 0.05 * span
    r0 = travel / max(tb0 - ta0, 1e-3)
    try:
        res = optimize.least_squares(
            lambda p: model(p) - yy,
            np.array([base, r0, ta0, tb0]),
            bounds=([-np.inf, -np.inf, t0, t0], [np.inf, np.inf, tt[-1], tt[-1]]),
            x_scale=np.array([0.1, abs(r0) + 1e-3, 0.05, 0.05]),
        )
    except (ValueError, np.linalg.LinAlgError):
        return None
    y0, r, ta, tb = (float(v) for v in res.x)
    if tb <= ta or not res.success:
        return None
    dof = max(yy.size - 4, 1)
    s2 = float(np.sum(res.fun**2)) / dof
    try:
        cov = np.linalg.pinv(res.jac.T @ res.jac) * s2
        sd = tuple(float(math.sqrt(max(cov[k, k], 0.0))) for k in range(4))
    except np.linalg.LinAlgError:
        sd = (math.nan,) * 4
    return (y0, r, ta, tb), (sd[0], sd[1], sd[2], sd[3])


def _km_c0(
    pulses: list[Pulse], params: IdentifyParams, where: str
) -> tuple[float, float, float, float]:
    rows = [
        (abs(p.voltage_v), abs(p.rate_deg_s))
        for p in pulses
        if p.moved and p.rate_deg_s is not None and (p.ramp_s or 0.0) >= params.min_ramp_s
    ]
    levels = {round(v, 3) for v, _ in rows}
    if len(levels) < 2:
        raise IdentificationError(
            f"{where}: {len(levels)} voltage level(s) with a ramp of at least "
            f"{params.min_ramp_s:g} s: Km and c0 need two or more"
        )
    v = np.array([r[0] for r in rows])
    rate = np.array([r[1] for r in rows])
    a = np.column_stack([v, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(a, rate, rcond=None)
    slope, icpt = float(coef[0]), float(coef[1])
    resid = rate - a @ coef
    dof = max(v.size - 2, 1)
    cov = np.linalg.inv(a.T @ a) * float(resid @ resid) / dof
    c0 = -icpt / slope
    # delta method for c0 = −b/m: ∂c0/∂m = b/m², ∂c0/∂b = −1/m
    g = np.array([icpt / slope**2, -1.0 / slope])
    c0_sd = float(math.sqrt(max(g @ cov @ g, 0.0)))
    return slope, float(math.sqrt(max(cov[0, 0], 0.0))), c0, c0_sd


def _c1(pulses: list[Pulse], c0: float) -> tuple[float, float, float]:
    moving = [abs(p.voltage_v) for p in pulses if p.moved]
    upper = min(moving) if moving else math.inf
    lower = max(c0, 0.0)
    last_moved_sign = 0
    for p in pulses:
        sign = 1 if p.voltage_v > 0 else -1
        # still although nothing was in the way (the last motion went the same way)
        if not p.moved and sign == last_moved_sign and c0 < abs(p.voltage_v) < upper:
            lower = max(lower, abs(p.voltage_v))
        if p.moved:
            last_moved_sign = sign
    sd = (upper - lower) / math.sqrt(12.0) if math.isfinite(upper) else math.nan
    return lower, sd, upper


def _dead_time_fit(
    pulses: list[Pulse], direction: Literal["up", "down"], kind: PulseKind, c0: float
) -> DeadTimeFit:
    sign = 1 if direction == "up" else -1
    rows = [
        (abs(p.voltage_v), p.dead_time_s)
        for p in pulses
        if p.moved
        and p.dead_time_s is not None
        and (p.kind == kind or (kind == "reversal" and p.kind == "first"))
        and (p.voltage_v > 0) == (sign > 0)
        and abs(p.voltage_v) > c0
    ]
    volts = tuple(sorted({round(v, 3) for v, _ in rows}))
    if not rows:
        return DeadTimeFit(direction, kind, 0, (), None, None, None, None, None, None)
    h = np.array([r[1] for r in rows])
    hmax = float(h.max())
    if len(volts) < 2:
        return DeadTimeFit(
            direction, kind, len(rows), volts, float(h.mean()), None, None, None, None, hmax
        )
    x = 1.0 / (np.array([r[0] for r in rows]) - c0)
    a = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    resid = h - a @ coef
    dof = max(h.size - 2, 1)
    cov = np.linalg.inv(a.T @ a) * float(resid @ resid) / dof
    return DeadTimeFit(
        direction,
        kind,
        len(rows),
        volts,
        float(coef[0]),
        float(math.sqrt(max(cov[0, 0], 0.0))),
        float(coef[1]),
        float(math.sqrt(max(cov[1, 1], 0.0))),
        float(math.sqrt(float(resid @ resid) / h.size)),
        hmax,
    )


def _slowest(pulses: list[Pulse], sign: int) -> tuple[float | None, float]:
    found = [
        (p.dead_time_s, p.dead_time_sd_s or 0.0)
        for p in pulses
        if p.moved and p.dead_time_s is not None and (p.voltage_v > 0) == (sign > 0)
    ]
    if not found:
        return None, math.nan
    h, sd = max(found)
    return float(h), float(sd)
