"""Stage 3: the closed-loop lag, per direction of valve motion.

What this measures is the effective lag of the closed loop (the play or compliance
crossing plus the hydraulics, at whatever voltages the loop used), not the plant's delay
h of Theorem 2: 0.133 s on paper-fig2, where an open-loop test of the same plant gives
0.227 s down (a play's dead time varies about 3× between 8 V and 4 V). It is
informative and gets no Theorem 2 verdict; the design check takes the plant's delay from
the metadata or an identified plant (``pipeline.identify``). On a plant with a pure
transport delay the two agree (compared with ``/sprayer/plant.delay_s`` as truth).

The controller logs the observer state x̂1 (``angle_est_deg``) and the valve angle it
reads back through the pressure, x1(t − h) (``angle_meas_deg``, eq 20 inverted). The
delay is the lag at which the *rate* of the measured angle best matches the rate of a
reference angle that moves when the valve moves:

- ``reference="observer"``: x̂1 with the observer's correction term taken out,
  x̂1(t) − E·∫(x1(t−h) − x̂1(t−ĥ)) dt, i.e. the integral of the controller's own model
  Km·f_d(u) (eq 21), using ``E`` and ``h_hat_s`` from the log's metadata.
- ``reference="voltage"``: the same model built from the logged voltage,
  ∫Km·f_d(u) dt with the dead zone of eq 17 (``Km_deg_per_vs``, ``c0_v``, ``c1_v`` from
  the metadata); works for controllers without an observer (the PID).
- ``reference="estimate"``: x̂1 itself. With ĥ = 0 (the paper's design) x̂1 jumps to
  the target while the valve is still moving, so x̂1 alone mixes the delay with the loop's
  own dynamics (on simulated loops with h = 0.2 s it reads 0.21–0.29 s where the model
  references read 0.200 s); it is the last resort.
- ``reference="auto"`` (default): the first of observer, voltage, estimate that the log
  supports. The result names the one used.

Method: both angles go through the same zero-phase removal of the pump lines (the ripple
reaches ``angle_meas_deg`` through the pressure) and a ``smooth_s`` moving average, so
the filtering itself shifts neither; they are differentiated, and the reference's motion
is cut into segments of one direction (|rate| above ``min_rate_frac`` of its 99.99th
percentile and ``noise_k_sigma`` robust σ of its stillest seconds, at least
``min_segment_s`` long). For each direction the cross-correlation of
the reference rate over its segments with the measured rate shifted by each lag in
[−``min_lag_s``, ``max_lag_s``] is pooled over the segments and normalised (a Pearson
coefficient without mean removal); its peak, refined by a parabola through the three
samples around it, is the delay, and its height (0–1) is the quality. A peak at the edge
of the search range or a quality below ``min_quality`` gives None with the reason,
never 0 (finddelay's 0 for "no correlation" is the anti-pattern).

Directions: ``closing`` is the reference angle increasing (the return restriction
closes, the pressure rises: eq 20 maps a larger angle to a higher pressure), ``opening``
it decreasing.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Self

import numpy as np

from pipeline.log import TrialLog
from trials.wording import count

from ._check import Check, Status
from ._filters import (
    RemovalKind,
    RippleRemoval,
    apply_removal,
    fill_short_invalid,
    plan_removal,
)
from ._result import build
from ._spectral import correlate_valid

__all__ = ["DelayParams", "DelayResult", "DirectionDelay", "estimate_delay"]


@dataclass(frozen=True)
class DelayParams:
    """Parameters of :func:`estimate_delay` (see the module docstring)."""

    max_lag_s: float = 0.6
    min_lag_s: float = 0.05
    reference: Literal["auto", "observer", "voltage", "estimate"] = "auto"
    #: pump lines to remove (empty: estimated from ``angle_meas_deg``, else a low-pass)
    ripple_hz: tuple[float, ...] = ()
    lowpass_hz: float | None = 20.0
    smooth_s: float = 0.02
    min_rate_frac: float = 0.1
    #: motion must also exceed this many robust σ of the reference rate
    noise_k_sigma: float = 5.0
    min_rate_deg_s: float = 0.01
    min_segment_s: float = 0.05
    min_quality: float = 0.5
    #: A correlation peak within this of a search limit is not trusted [s].
    edge_margin_s: float = 0.02
    #: Less valve motion than this in a direction cannot pin a lag of up to max_lag_s [s].
    min_motion_s: float = 0.2
    #: runs of non-finite samples up to this long are interpolated, longer ones are gaps
    max_fill_s: float = 0.005
    #: how far from /sprayer/plant.delay_s still passes the truth check
    truth_tolerance_s: float = 0.02
    truth_tolerance_frac: float = 0.15

    def __post_init__(self) -> None:
        if not (self.max_lag_s > 0 and self.min_lag_s >= 0 and self.smooth_s >= 0):
            msg = "DelayParams: need max_lag_s > 0, min_lag_s >= 0 and smooth_s >= 0"
            raise ValueError(msg)
        if self.reference not in ("auto", "observer", "voltage", "estimate"):
            msg = f"DelayParams: unknown reference {self.reference!r}"
            raise ValueError(msg)


@dataclass(frozen=True)
class DirectionDelay:
    """The delay seen in one direction of valve motion (or both pooled)."""

    delay_s: float | None
    quality: float | None
    segments: int
    motion_s: float
    truth_s: float | None = None
    reason: str | None = None
    #: the correlation peaked at max_lag_s: the delay is longer than the search range
    beyond_range: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "beyond_range": self.beyond_range,
            "delay_s": self.delay_s,
            "quality": self.quality,
            "segments": self.segments,
            "motion_s": self.motion_s,
            "truth_s": self.truth_s,
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        return build(cls, d)


@dataclass(frozen=True)
class DelayResult:
    """The loop delay: both directions pooled, and opening / closing on their own."""

    pooled: DirectionDelay
    opening: DirectionDelay
    closing: DirectionDelay
    reference: str
    ripple_removal: str
    truth_s: float | None
    notes: Mapping[str, str] = field(default_factory=dict)
    #: the truth check's tolerance: max(s, frac·truth) (from :class:`DelayParams`)
    truth_tolerance: tuple[float, float] = (0.02, 0.15)

    @property
    def loop_delay_s(self) -> float | None:
        return self.pooled.delay_s

    @property
    def reason(self) -> str | None:
        return self.pooled.reason

    @property
    def opening_s(self) -> float | None:
        return self.opening.delay_s

    @property
    def closing_s(self) -> float | None:
        return self.closing.delay_s

    @property
    def quality(self) -> float | None:
        """The pooled estimate's quality (its correlation peak, 0..1)."""
        return self.pooled.quality

    @property
    def max_s(self) -> float | None:
        """The slower direction (what a delay bound such as Theorem 2 must cover); None
        when a direction's delay lies beyond the search range (it is the longest, and
        unknown)."""
        if any(d.beyond_range for d in (self.opening, self.closing)):
            return None
        values = [d.delay_s for d in (self.opening, self.closing) if d.delay_s is not None]
        return max(values) if values else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "loop_delay_s": self.loop_delay_s,
            "opening_s": self.opening_s,
            "closing_s": self.closing_s,
            "max_s": self.max_s,
            "quality": self.quality,
            "opening_quality": self.opening.quality,
            "closing_quality": self.closing.quality,
            "truth_s": self.truth_s,
            "opening_truth_s": self.opening.truth_s,
            "closing_truth_s": self.closing.truth_s,
            "reason": self.reason,
            "reference": self.reference,
            "ripple_removal": self.ripple_removal,
            "directions": {
                "pooled": self.pooled.to_dict(),
                "opening": self.opening.to_dict(),
                "closing": self.closing.to_dict(),
            },
            "notes": dict(self.notes),
        }

    @classmethod
    def from_dict(
        cls, d: Mapping[str, Any], *, truth_tolerance: tuple[float, float] | None = None
    ) -> Self:
        """The result of :meth:`to_dict`; ``truth_tolerance`` (not in the JSON: the
        report's parameters hold it) defaults to the class default."""
        directions = d["directions"]
        extra = {} if truth_tolerance is None else {"truth_tolerance": truth_tolerance}
        return cls(
            pooled=DirectionDelay.from_dict(directions["pooled"]),
            opening=DirectionDelay.from_dict(directions["opening"]),
            closing=DirectionDelay.from_dict(directions["closing"]),
            reference=d["reference"],
            ripple_removal=d["ripple_removal"],
            truth_s=d["truth_s"],
            notes=dict(d["notes"]),
            **extra,
        )

    def to_dataframe(self) -> Any:
        import pandas as pd

        rows = [
            {"direction": name, **d.to_dict()}
            for name, d in (
                ("pooled", self.pooled),
                ("opening", self.opening),
                ("closing", self.closing),
            )
        ]
        return pd.DataFrame(rows)

    def checks(self) -> list[Check]:
        out: list[Check] = []
        for name, d in (
            ("loop", self.pooled),
            ("opening", self.opening),
            ("closing", self.closing),
        ):
            label = "closed-loop lag" if name == "loop" else f"closed-loop lag {name}"
            if d.delay_s is None:
                out.append(Check(label, Status.SKIP, d.reason or "not estimated"))
                continue
            detail = f"{d.delay_s * 1e3:.1f} ms (quality {d.quality:.2f})"
            if d.truth_s is None:
                out.append(Check(label, Status.PASS, detail))
                continue
            tol = max(self.truth_tolerance[0], self.truth_tolerance[1] * d.truth_s)
            off = d.delay_s - d.truth_s
            status = Status.PASS if abs(off) <= tol else Status.WARN
            out.append(
                Check(
                    label,
                    status,
                    f"{detail}; plant truth {d.truth_s * 1e3:.1f} ms ({_offset_ms(off)})",
                )
            )
        return out


def _offset_ms(off_s: float) -> str:
    """The estimate minus the truth as the check says it: "+1.2 ms", "off by below 0.1 ms"."""
    if abs(off_s) * 1e3 < 0.05:
        return "off by below 0.1 ms"
    return f"{off_s * 1e3:+.1f} ms"


def _none(reason: str, *, segments: int = 0, motion_s: float = 0.0) -> DirectionDelay:
    return DirectionDelay(None, None, segments, motion_s, reason=reason)


def estimate_delay(log: TrialLog, *, params: DelayParams = DelayParams()) -> DelayResult:
    """The loop delay of ``log`` (see the module docstring). Never raises on odd data:
    what cannot be estimated is None with a reason."""
    state = log.state
    truth_all = _truth(log, None)
    if len(state) < 3 or "angle_meas_deg" not in state:
        why = "the log has no angle_meas_deg" if len(state) >= 3 else "the log is too short"
        return _empty(why, truth_all)
    time_ns = np.asarray(state.time_ns, dtype=np.int64)
    fs = log.timebase.rate_hz or 1.0
    max_fill = int(params.max_fill_s * fs)
    meas, _ = fill_short_invalid(state["angle_meas_deg"], max_samples=max_fill)
    choice = _choose_reference(log, params)
    if isinstance(choice, str):
        return _empty(choice, truth_all)
    kind, inputs = choice
    inputs = [fill_short_invalid(x, max_samples=max_fill)[0] for x in inputs]
    valid = np.isfinite(meas)
    for x in inputs:
        valid &= np.isfinite(x)
    if np.count_nonzero(valid) < 3:
        return _empty(
            f"no samples where angle_meas_deg and the {kind} reference are finite", truth_all
        )
    runs = log.timebase.where(valid)
    reference, ref = _reference(log, kind, inputs, meas, runs, fs)
    removal = plan_removal(meas, runs, fs, lines_hz=params.ripple_hz, lowpass_hz=params.lowpass_hz)
    extra = (1.0 / params.smooth_s,) if params.smooth_s * fs > 1.0 else ()
    if removal.kind is RemovalKind.TRACKED:
        stages = [removal, RippleRemoval(RemovalKind.GIVEN, fundamentals_hz=extra)]
    else:
        # one cascade of moving averages per run: the comb (or low-pass) and the smoothing
        lines = removal.fundamentals_hz if removal.kind is not RemovalKind.LOWPASS else ()
        if removal.kind is RemovalKind.LOWPASS and removal.lowpass_hz:
            lines = (removal.lowpass_hz,)
        stages = [RippleRemoval(RemovalKind.GIVEN, fundamentals_hz=tuple(lines) + extra)]
    rates = []
    for x in (ref, meas):
        y = x
        for i, stage in enumerate(stages):
            where = runs if i == 0 else log.timebase.where(np.isfinite(y))
            y = apply_removal(y, where, fs, stage)
        rates.append(_rate(y, runs, fs))
    ref_rate, meas_rate = rates
    motion = _motion_segments(ref_rate, runs, fs, params)
    # eq 20 maps pressure to angle for one nozzle configuration: around a section change
    # angle_meas_deg jumps with no valve motion, so motion near a change is not used
    changes = log.nozzle_changes_ns()
    if changes.size:
        margin_ns = round(params.max_lag_s * 1e9)
        kept = [
            (a, b, sgn)
            for a, b, sgn in motion
            if not np.any(
                (changes >= time_ns[a] - margin_ns) & (changes <= time_ns[b - 1] + margin_ns)
            )
        ]
        dropped = len(motion) - len(kept)
        motion = kept
    else:
        dropped = 0
    # where the measured rate is usable (not across a gap or a filter edge)
    usable = log.timebase.where(np.isfinite(meas_rate))
    lag_lo = -round(params.min_lag_s * fs)
    lag_hi = round(params.max_lag_s * fs)
    by_dir = {}
    for name, sign in (("pooled", 0), ("opening", -1), ("closing", 1)):
        chosen = [(a, b) for a, b, s in motion if sign in (0, s)]
        result = _correlate(ref_rate, meas_rate, usable, chosen, lag_lo, lag_hi, fs, params)
        if result.delay_s is not None and result.motion_s < params.min_motion_s:
            result = DirectionDelay(
                None,
                None,
                result.segments,
                result.motion_s,
                reason=(
                    f"only {result.motion_s:.3f} s of valve motion "
                    f"(min_motion_s = {params.min_motion_s:g} s)"
                ),
            )
        if result.delay_s is not None or result.segments:
            truth = _truth(log, (time_ns, chosen)) if chosen else None
            result = DirectionDelay(
                result.delay_s,
                result.quality,
                result.segments,
                result.motion_s,
                truth_s=truth,
                reason=result.reason,
                beyond_range=result.beyond_range,
            )
        by_dir[name] = result
    notes = {}
    if dropped:
        notes["nozzles"] = (
            f"{count(dropped, 'motion segment')} within max_lag_s of a nozzle-section change "
            "left out "
            "(eq 20's angle-pressure map changes with the open sections)"
        )
    if _no_transport_delay(log):
        model = log.metadata.get("delay_model", "this plant")
        notes["truth"] = (
            f"/sprayer/plant.delay_s is 0 throughout ({model}: no transport delay); the lag "
            "measured here is the play or compliance plus the hydraulics, so it is not "
            "compared with plant truth"
        )
    if removal.kind is RemovalKind.LOWPASS:
        notes["ripple"] = "no pump line found in angle_meas_deg: " + removal.describe()
    return DelayResult(
        pooled=by_dir["pooled"],
        opening=by_dir["opening"],
        closing=by_dir["closing"],
        reference=reference,
        ripple_removal=removal.describe(),
        # the delay in force during the motion the estimate used, else over the whole log
        truth_s=by_dir["pooled"].truth_s if by_dir["pooled"].truth_s is not None else truth_all,
        notes=notes,
        truth_tolerance=(params.truth_tolerance_s, params.truth_tolerance_frac),
    )


def _empty(reason: str, truth: float | None) -> DelayResult:
    d = _none(reason)
    return DelayResult(d, d, d, reference="none", ripple_removal="", truth_s=truth)


def _choose_reference(log: TrialLog, params: DelayParams) -> tuple[str, list[np.ndarray]] | str:
    """The reference to use and its input columns, or why there is none."""
    state = log.state
    est = _column(state, "angle_est_deg")
    volt = _column(state, "voltage_v")
    gain, h_hat = log.meta_float("E"), log.meta_float("h_hat_s")
    km, c0, c1 = (log.meta_float(k) for k in ("Km_deg_per_vs", "c0_v", "c1_v"))
    has_est = est is not None and bool(np.isfinite(est).any())
    has_volt = volt is not None and bool(np.isfinite(volt).any())
    observer_ok = has_est and _finite(gain, h_hat) and (gain or 0.0) > 0 and (h_hat or 0.0) >= 0
    voltage_ok = has_volt and _finite(km, c0, c1) and km != 0
    wanted = params.reference
    if wanted == "auto":
        wanted = "observer" if observer_ok else "voltage" if voltage_ok else "estimate"
    if wanted == "observer":
        if not observer_ok:
            return "no observer model: needs angle_est_deg and finite E, h_hat_s in the metadata"
        assert est is not None
        return "observer", [est]
    if wanted == "voltage":
        if not voltage_ok:
            return "no motor model: needs voltage_v and Km_deg_per_vs, c0_v, c1_v in the metadata"
        assert volt is not None
        return "voltage", [volt]
    if not has_est:
        return "angle_est_deg holds no finite values (and no model reference is possible)"
    assert est is not None
    return "estimate", [est]


def _column(series: Any, name: str) -> np.ndarray | None:
    return np.asarray(series[name], dtype=np.float64) if name in series else None


def _finite(*values: float | None) -> bool:
    return all(v is not None and np.isfinite(v) for v in values)


def _reference(
    log: TrialLog,
    kind: str,
    inputs: list[np.ndarray],
    meas: np.ndarray,
    runs: tuple[slice, ...],
    fs: float,
) -> tuple[str, np.ndarray]:
    """The reference angle (its offset per run is arbitrary: only its rate is used)."""
    x_in = inputs[0]
    if kind == "estimate":
        return "angle_est_deg", x_in
    ref = np.full(x_in.shape[0], np.nan)
    if kind == "voltage":
        km, c0, c1 = (log.meta_float(k) or 0.0 for k in ("Km_deg_per_vs", "c0_v", "c1_v"))
        for run in runs:
            u = x_in[run]
            # eq 16/17: ẋ1 = Km·f_d(u), f_d(u) = u − c0·sign(u) for |u| ≥ c1, else 0
            rate = np.where(np.abs(u) >= c1, u - c0 * np.sign(u), 0.0) * km
            ref[run] = np.concatenate(([0.0], np.cumsum(rate[:-1]))) / fs
        return f"motor model ∫Km·f_d(u) dt (Km={km:g} °/(V·s), c0={c0:g} V, c1={c1:g} V)", ref
    gain, h_hat = log.meta_float("E") or 0.0, log.meta_float("h_hat_s") or 0.0
    d = round(h_hat * fs)
    for run in runs:
        x = x_in[run]
        lagged = np.concatenate((np.full(min(d, x.shape[0]), x[0]), x[: max(x.shape[0] - d, 0)]))
        innovation = meas[run] - lagged
        # x̂1[k+1] = x̂1[k] + T·(Km·f_d(u[k]) + E·innovation[k]): remove the E term
        correction = np.concatenate(([0.0], np.cumsum(innovation[:-1]))) * (gain / fs)
        ref[run] = x - correction
    return (
        f"observer model (angle_est_deg without its E correction; E={gain:g}, ĥ={h_hat:g} s)",
        ref,
    )


def _rate(y: np.ndarray, runs: tuple[slice, ...], fs: float) -> np.ndarray:
    out = np.full(y.shape[0], np.nan)
    for run in runs:
        part = y[run]
        if part.shape[0] >= 3:
            out[run] = np.gradient(part) * fs
    return out


def _motion_segments(
    rate: np.ndarray, runs: tuple[slice, ...], fs: float, params: DelayParams
) -> list[tuple[int, int, int]]:
    """(start, stop, sign) of runs of one direction of reference motion."""
    finite = np.isfinite(rate)
    if not finite.any():
        return []
    values = rate[finite]
    # the fastest motion (a high percentile, robust to a few spikes) sets the scale; the
    # noise of the stillest seconds keeps a long, mostly still log from counting noise as
    # motion (capped, so that a valve that never stops still has motion)
    scale = float(np.percentile(np.abs(values), 99.99))
    threshold = max(
        params.min_rate_deg_s,
        params.min_rate_frac * scale,
        min(params.noise_k_sigma * _quiet_sigma(values, int(fs)), 0.3 * scale),
    )
    sign = np.zeros(rate.shape[0], dtype=np.int8)
    sign[finite & (rate > threshold)] = 1
    sign[finite & (rate < -threshold)] = -1
    min_len = max(3, int(params.min_segment_s * fs))
    out = []
    for run in runs:
        s = sign[run]
        edges = np.flatnonzero(np.diff(s)) + 1
        bounds = np.concatenate(([0], edges, [s.shape[0]]))
        for a, b in itertools.pairwise(bounds):
            if s[a] != 0 and b - a >= min_len:
                out.append((run.start + int(a), run.start + int(b), int(s[a])))
    return out


def _quiet_sigma(values: np.ndarray, block: int) -> float:
    """Robust σ (MAD) of the stillest tenth of one-second blocks."""
    n_blocks = values.shape[0] // max(block, 1)
    if n_blocks < 1:
        return 0.0
    blocks = values[: n_blocks * block].reshape(n_blocks, -1)
    med = np.median(blocks, axis=1, keepdims=True)
    sigma = 1.4826 * np.median(np.abs(blocks - med), axis=1)
    return float(np.percentile(sigma, 10))


def _correlate(
    ref_rate: np.ndarray,
    meas_rate: np.ndarray,
    usable: tuple[slice, ...],
    chosen: list[tuple[int, int]],
    lag_lo: int,
    lag_hi: int,
    fs: float,
    params: DelayParams,
) -> DirectionDelay:
    n_lags = lag_hi - lag_lo + 1
    cross = np.zeros(n_lags)
    energy_m = np.zeros(n_lags)
    energy_r = 0.0
    used = 0
    motion = 0
    starts = [u.start for u in usable]
    min_len = max(3, int(params.min_segment_s * fs))
    for a0, b0 in chosen:
        i = bisect.bisect_right(starts, a0) - 1
        if i < 0:
            continue
        # trim the segment so that every lag stays inside the usable stretch
        a = max(a0, usable[i].start - lag_lo)
        b = min(b0, usable[i].stop - lag_hi)
        if b - a < min_len:
            continue
        m = meas_rate[a + lag_lo : b + lag_hi]
        r = ref_rate[a:b]
        if not (np.isfinite(m).all() and np.isfinite(r).all()):
            continue
        cross += correlate_valid(m, r)
        sq = np.concatenate(([0.0], np.cumsum(m * m)))
        energy_m += sq[b - a :] - sq[:n_lags]
        energy_r += float(np.dot(r, r))
        used += 1
        motion += b - a
    motion_s = motion / fs
    if not chosen:
        return _none("no valve motion in this direction")
    if used == 0:
        return _none(
            f"{count(len(chosen), 'motion segment')}, none with {params.min_segment_s} s of "
            "motion that"
            " has the whole lag range inside the data",
            segments=0,
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = cross / np.sqrt(energy_r * energy_m)
    rho = np.nan_to_num(rho, nan=-1.0)
    j = int(np.argmax(rho))
    quality = float(max(0.0, rho[j]))
    # a peak this close to a limit may be the shoulder of one outside the range
    margin = max(1, round(params.edge_margin_s * fs))
    if j < margin or j > n_lags - 1 - margin:
        edge = "max_lag_s" if j > n_lags // 2 else "-min_lag_s"
        why = f"the correlation peaks at the search limit ({edge}): no delay inside the range"
        beyond = edge == "max_lag_s"
        return DirectionDelay(None, quality, used, motion_s, reason=why, beyond_range=beyond)
    if quality < params.min_quality:
        why = f"correlation {quality:.2f} below min_quality {params.min_quality}"
        return DirectionDelay(None, quality, used, motion_s, reason=why)
    y0, y1, y2 = rho[j - 1], rho[j], rho[j + 1]
    curve = y0 - 2.0 * y1 + y2
    frac = 0.5 * (y0 - y2) / curve if curve < 0 else 0.0
    lag = (j + lag_lo + float(np.clip(frac, -0.5, 0.5))) / fs
    return DirectionDelay(lag, quality, used, motion_s)


def _no_transport_delay(log: TrialLog) -> bool:
    """The plant logged a transport delay of exactly 0 throughout (nothing to compare)."""
    plant = log.plant
    if plant is None or "delay_s" not in plant or len(plant) == 0:
        return False
    values = np.asarray(plant["delay_s"], dtype=np.float64)
    finite = values[np.isfinite(values)]
    return bool(finite.size) and bool(np.all(finite == 0.0))


def _truth(log: TrialLog, where: tuple[np.ndarray, list[tuple[int, int]]] | None) -> float | None:
    """Median /sprayer/plant.delay_s, overall or over the given state index ranges."""
    plant = log.plant
    if plant is None or "delay_s" not in plant or len(plant) == 0:
        return None
    values = np.asarray(plant["delay_s"], dtype=np.float64)
    if _no_transport_delay(log):
        return None  # a play or compliance model: delay_s is 0, the lag is elsewhere
    if where is not None:
        time_ns, ranges = where
        p_time = np.asarray(plant.time_ns, dtype=np.int64)
        mask = np.zeros(values.shape[0], dtype=bool)
        for a, b in ranges:
            i = np.searchsorted(p_time, time_ns[a])
            k = np.searchsorted(p_time, time_ns[b - 1], side="right")
            mask[i:k] = True
        values = values[mask]
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None
