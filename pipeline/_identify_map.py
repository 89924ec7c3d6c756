"""Helpers of :mod:`pipeline.identify`: smoothing, eq 20 from settled rests, and the
fit of the identified model's prediction (definitions in that module's docstring)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from pipeline.log import TrialLog

__all__ = ["Eq20Fit", "eq20_fit", "prediction_fit", "smooth"]


class _RestParams(Protocol):
    @property
    def rest_v(self) -> float: ...
    @property
    def rest_average_s(self) -> float: ...
    @property
    def min_rest_s(self) -> float: ...


@dataclass(frozen=True)
class Eq20Fit:
    """α, β, γ of eq 20 with their σ, or None with the reason."""

    alpha_sqrt_pa: float | None
    beta_sqrt_pa_deg: float | None
    gamma_deg: float | None
    alpha_sd: float | None
    beta_sd: float | None
    gamma_sd: float | None
    rests: int
    rms_bar: float | None
    reason: str | None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of n samples (edges: the mean of what is there)."""
    if n <= 1:
        return y.copy()
    good = np.isfinite(y)
    kernel = np.ones(n)
    num = np.convolve(np.where(good, y, 0.0), kernel, mode="same")
    den = np.convolve(good.astype(np.float64), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def eq20_fit(log: TrialLog, u: np.ndarray, params: _RestParams) -> Eq20Fit:
    plant = log.plant
    if plant is None or "valve_angle_deg" not in plant or len(plant) != len(log.state):
        return Eq20Fit(
            None, None, None, None, None, None, 0, None,
            "no valve angle in the log: eq 20 is not identifiable from the pressure alone "
            "(it and Km are determined only together)",
        )  # fmt: skip
    t = log.seconds(log.state.time_ns)
    x = np.asarray(plant["valve_angle_deg"], dtype=np.float64)
    p = np.asarray(log.state["pressure_bar"], dtype=np.float64)
    rest = np.abs(u) <= params.rest_v
    change = np.flatnonzero(np.diff(rest.astype(np.int8)) != 0) + 1
    edges = np.concatenate(([0], change, [u.size]))
    rows = []
    for a, b in itertools.pairwise(edges):
        if not rest[a] or t[b - 1] - t[a] < params.min_rest_s:
            continue
        sel = slice(int(np.searchsorted(t, t[b - 1] - params.rest_average_s)), int(b))
        xm, pm = float(np.nanmean(x[sel])), float(np.nanmean(p[sel]))
        if pm > 0.05:  # at 0 bar the valve is open past eq 20's zero: it says nothing
            rows.append((xm, math.sqrt(pm * 1e5)))
    if len({round(r[0], 2) for r in rows}) < 4:
        return Eq20Fit(
            None, None, None, None, None, None, len(rows), None,
            f"{len(rows)} settled rests at distinct angles: eq 20 needs four or more",
        )  # fmt: skip
    xs = np.array([r[0] for r in rows])
    sq = np.array([r[1] for r in rows])
    a = np.column_stack([xs, np.ones_like(xs), -sq])
    coef, *_ = np.linalg.lstsq(a, sq * xs, rcond=None)
    alpha, beta, gamma = (float(c) for c in coef)
    pred = ((alpha * xs + beta) / (xs + gamma)) ** 2 / 1e5
    resid = sq * xs - a @ coef
    cov = np.linalg.pinv(a.T @ a) * float(resid @ resid) / max(xs.size - 3, 1)
    sd = [float(math.sqrt(max(cov[k, k], 0.0))) for k in range(3)]
    rms = float(np.sqrt(np.mean((pred - sq**2 / 1e5) ** 2)))
    return Eq20Fit(alpha, beta, gamma, sd[0], sd[1], sd[2], len(rows), rms, None)


def prediction_fit(
    t: np.ndarray,
    u: np.ndarray,
    angle: np.ndarray,
    smooth: np.ndarray,
    pressure: np.ndarray,
    runs: list[tuple[int, int]],
    *,
    km: float,
    c0: float,
    c1: float,
    up: float,
    down: float,
) -> tuple[float, float]:
    """Fit % of the pulse-ahead prediction: pressure, then angle."""
    good = np.isfinite(angle) & np.isfinite(pressure)
    order = np.argsort(angle[good])
    map_x, map_p = angle[good][order], pressure[good][order]
    pred_x, meas_x, meas_p = [], [], []
    for i, (a, b) in enumerate(runs):
        nxt = runs[i + 1][0] if i + 1 < len(runs) else t.size
        v = u[a]
        fd = 0.0 if abs(v) < c1 else v - math.copysign(c0, v)
        h = up if v > 0 else down
        tt = t[a:nxt] - t[a]
        x0 = smooth[a] if np.isfinite(smooth[a]) else angle[a]
        pred_x.append(x0 + km * fd * np.clip(tt - h, 0.0, t[b - 1] - t[a] + (t[1] - t[0])))
        meas_x.append(angle[a:nxt])
        meas_p.append(pressure[a:nxt])
    px, mx, mp = (np.concatenate(v) for v in (pred_x, meas_x, meas_p))
    pp = np.interp(px, map_x, map_p)
    return _fit_pct(mp, pp), _fit_pct(mx, px)


def _fit_pct(y: np.ndarray, yhat: np.ndarray) -> float:
    ok = np.isfinite(y) & np.isfinite(yhat)
    y, yhat = y[ok], yhat[ok]
    den = float(np.linalg.norm(y - y.mean()))
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / den) if den > 0 else math.nan
