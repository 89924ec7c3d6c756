"""Stage 2: how fast and how cleanly each set-point step settles.

Semantics of MATLAB's ``stepinfo`` (data syntax, with ``yinit``), relative to the level
*before* the step and not to 0, computed on the pressure with the pump lines removed by
a zero-phase one-period comb (:mod:`pipeline.stages._filters`), each contiguous segment
filtered on its own. For a step with onset ``t = 0``:

- ``initial_bar`` y0: mean of the filtered pressure over the ``pre_window_s`` before the
  onset (the last half filter width before the onset left out, so that the acausal filter
  cannot carry the response into it).
- ``final_bar`` y∞: mean over the last ``final_window_s`` of the window (at most a quarter
  of it). Δ = y∞ − y0 is the response size.
- ``reaction_time_s``: first time the pressure leaves the pre-step noise band
  y0 ± max(``reaction_k_sigma``·σ_pre, ``reaction_min_frac``·|set-point change|). It is
  taken on the *causally* filtered pressure (the same comb, its window behind each
  sample), which cannot move before the true onset; it is late by at most one ripple
  period (about 43 ms at 23 Hz); 8–10 ms on the tests' first-order responses.
- ``rise_time_s``: from the first crossing of y0 + 10 % Δ to the first of y0 + 90 % Δ
  (``rise_limits``), linearly interpolated between samples. ``rise_start_s`` and
  ``rise_end_s`` are those two crossings (s from the onset; None exactly when
  ``rise_time_s`` is), so ``rise_end_s − rise_start_s`` is the rise time.
- ``settling_time_s``: the last time |y − y∞| exceeds ``settling_frac``·|Δ| (stepinfo
  R2021b and later; ``band_about="setpoint"`` uses the set point and the set-point
  change instead). ``settled`` is true only if the pressure then stays in the band to the
  end of the window for at least ``min_hold_s``. ``band_bar`` is the band's half-width
  and ``band_centre_bar`` its centre (y∞, or the set point).
- ``transient_time_s``: the pre-R2021b stepinfo "SettlingTime": the last time
  |y − y∞| exceeds ``settling_frac`` times its own peak max|y − y∞|.
- ``overshoot_pct`` / ``undershoot_pct``: the largest excursion beyond y∞ in the
  direction of the step / against it below y0, in % of |Δ| (0 when there is none).
- ``peak_bar`` / ``peak_time_s``: the filtered pressure at its extreme in the direction
  of the step, and when.
- ``steady_state_error_bar``: set point − y∞.
- ``on_setpoint``: whether a settled step settled *on its set point*: true when
  |set point − y∞| ≤ ``setpoint_frac``·|set-point change| (2 % by default), None when the
  step did not settle. stepinfo's band is about y∞, so a valve stuck in the dead zone
  0.13 bar short of a 1 bar step "settles"; this is what tells it. A step that settled off
  its set point does not pass its check, and the check says by how much.
  ``setpoint_error_bar``: set point − y∞ of a settled step (None when not settled).
- ``iae_bar_s``: ∫ |set point − y| dt over the analysed window (filtered pressure).

A metric that cannot be trusted is None with a reason in ``reasons``, never 0.

What a renderer marks is read from these same numbers: :attr:`SettlingMetrics.reaction_at_s`,
``rise_start_at_s``, ``rise_end_at_s`` and ``settled_at_s`` are the absolute times (s from
the log start) of the reaction, the two rise crossings and the settling.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final, Literal, Self

import numpy as np

from pipeline.log import TrialLog

from ._check import Check, Status
from ._filters import (
    RippleRemoval,
    apply_removal,
    fill_short_invalid,
    plan_removal,
)
from ._result import build
from .steps import StepWindow

__all__ = ["SettlingMetrics", "SettlingParams", "SettlingResults", "settle_all"]

_METRICS = (
    "reaction_time_s",
    "rise_time_s",
    "settling_time_s",
    "transient_time_s",
    "overshoot_pct",
    "undershoot_pct",
    "peak_bar",
    "peak_time_s",
    "steady_state_error_bar",
    "iae_bar_s",
)
#: the metrics relative to the response size Δ (undefined when the pressure did not move)
_RELATIVE = (
    "rise_time_s",
    "settling_time_s",
    "transient_time_s",
    "overshoot_pct",
    "undershoot_pct",
)


@dataclass(frozen=True)
class SettlingParams:
    """Parameters of :func:`settle_all` (defaults in brackets in the module docstring)."""

    settling_frac: float = 0.02
    rise_limits: tuple[float, float] = (0.1, 0.9)
    band_about: Literal["final", "setpoint"] = "final"
    pre_window_s: float = 0.5
    min_pre_s: float = 0.1
    final_window_s: float = 0.5
    min_hold_s: float = 0.3
    min_window_s: float = 0.5
    reaction_k_sigma: float = 4.0
    reaction_min_frac: float = 0.01
    #: a pre-step σ above this fraction of the set-point change is flagged (``pre_step``)
    max_pre_sigma_frac: float = 0.05
    #: the pressure must move at least this fraction of the set-point change (same sign)
    min_response_frac: float = 0.1
    #: runs of non-finite pressure up to this long are interpolated, longer ones are gaps
    max_fill_s: float = 0.005
    #: the low-pass used when no pump line is given and none is found (None: no filter)
    lowpass_hz: float | None = 20.0
    #: y∞ is on the set point within this fraction of |set-point change| (``on_setpoint``)
    setpoint_frac: float = 0.02

    def __post_init__(self) -> None:
        lo, hi = self.rise_limits
        if not (
            0.0 < self.settling_frac < 1.0
            and 0.0 <= lo < hi <= 1.0
            and 0.0 < self.setpoint_frac < 1.0
        ):
            msg = (
                "SettlingParams: need 0 < settling_frac < 1, 0 < setpoint_frac < 1 and"
                " 0 <= rise low < high <= 1"
            )
            raise ValueError(msg)
        if self.band_about not in ("final", "setpoint"):
            msg = (
                f"SettlingParams: band_about must be 'final' or 'setpoint', not {self.band_about!r}"
            )
            raise ValueError(msg)


@dataclass(frozen=True)
class SettlingMetrics:
    """The settling metrics of one step (times in s from the onset; ``time_s`` from the
    log start). Unavailable metrics are None, with the reason in ``reasons``."""

    number: int
    time_s: float
    from_bar: float
    to_bar: float
    settled: bool | None
    initial_bar: float | None = None
    final_bar: float | None = None
    reaction_time_s: float | None = None
    rise_time_s: float | None = None
    settling_time_s: float | None = None
    transient_time_s: float | None = None
    overshoot_pct: float | None = None
    undershoot_pct: float | None = None
    peak_bar: float | None = None
    peak_time_s: float | None = None
    steady_state_error_bar: float | None = None
    iae_bar_s: float | None = None
    band_bar: float | None = None
    band_centre_bar: float | None = None
    rise_start_s: float | None = None
    rise_end_s: float | None = None
    on_setpoint: bool | None = None
    setpoint_error_bar: float | None = None
    #: the half-width of the band about the set point ``on_setpoint`` is judged by, bar
    setpoint_band_bar: float | None = None
    analysed_s: float = 0.0
    ripple_removal: str = ""
    reasons: Mapping[str, str] = field(default_factory=dict)

    @property
    def reason(self) -> str | None:
        """The first reason (the one that matters most), or None when all is there."""
        return next(iter(self.reasons.values()), None)

    def _at(self, duration_s: float | None) -> float | None:
        return None if duration_s is None else self.time_s + duration_s

    @property
    def reaction_at_s(self) -> float | None:
        """When the pressure reacted, s from the log start."""
        return self._at(self.reaction_time_s)

    @property
    def rise_start_at_s(self) -> float | None:
        """The rise's low crossing (10 %), s from the log start."""
        return self._at(self.rise_start_s)

    @property
    def rise_end_at_s(self) -> float | None:
        """The rise's high crossing (90 %), s from the log start."""
        return self._at(self.rise_end_s)

    @property
    def settled_at_s(self) -> float | None:
        """When the step settled (None unless ``settled``), s from the log start."""
        return self._at(self.settling_time_s) if self.settled else None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "number": self.number,
            "time_s": self.time_s,
            "from_bar": self.from_bar,
            "to_bar": self.to_bar,
            "initial_bar": self.initial_bar,
            "final_bar": self.final_bar,
            "settled": self.settled,
        }
        out.update({name: getattr(self, name) for name in _METRICS})
        out.update(
            band_bar=self.band_bar,
            band_centre_bar=self.band_centre_bar,
            rise_start_s=self.rise_start_s,
            rise_end_s=self.rise_end_s,
            on_setpoint=self.on_setpoint,
            setpoint_error_bar=self.setpoint_error_bar,
            setpoint_band_bar=self.setpoint_band_bar,
            analysed_s=self.analysed_s,
            ripple_removal=self.ripple_removal,
            reason=self.reason,
            reasons=dict(self.reasons),
        )
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The metrics of :meth:`to_dict` (a step row of the report: extra keys ignored)."""
        # ``reason`` is the first of ``reasons``, and a JSON written with sorted keys (the
        # goldens) lost that order: the one ``reason`` names goes first again
        reasons = dict(d["reasons"])
        first = [k for k, v in reasons.items() if v == d["reason"]][:1]
        reasons = {k: reasons[k] for k in [*first, *reasons] if k in reasons}
        return build(cls, d, reasons=reasons)

    def checks(self) -> list[Check]:
        name = f"step {self.number} settling ({self.from_bar:g} → {self.to_bar:g} bar)"
        if self.settled is None:
            return [Check(name, Status.SKIP, self.reason or "not evaluated")]
        if not self.settled:
            return [Check(name, Status.FAIL, f"did not settle: {self.reason}")]
        settled = f"settled in {self.settling_time_s:.3f} s"
        if self.on_setpoint is False and self.setpoint_error_bar is not None:
            # the error's sign relative to the step's direction: short of it or past it
            short = (self.setpoint_error_bar > 0) == (self.to_bar > self.from_bar)
            where = "short of" if short else "beyond"
            band = self.setpoint_band_bar or 0.0
            detail = (
                f"{settled}, but {abs(self.setpoint_error_bar):.3f} bar {where} the set point"
                f" (band ±{band:.3f} bar): settled off its set point"
            )
            return [Check(name, Status.FAIL, detail)]
        return [Check(name, Status.PASS, settled)]


#: The columns of the data frame: the keys of ``SettlingMetrics.to_dict`` but ``reasons``.
SETTLING_COLUMNS: Final = (
    "number", "time_s", "from_bar", "to_bar", "initial_bar", "final_bar", "settled",
    *_METRICS, "band_bar", "band_centre_bar", "rise_start_s", "rise_end_s", "on_setpoint",
    "setpoint_error_bar", "setpoint_band_bar",
    "analysed_s", "ripple_removal", "reason",
)  # fmt: skip


class SettlingResults(tuple[SettlingMetrics, ...]):
    """The metrics of every step, in step order (a tuple, with a few conveniences)."""

    removal: RippleRemoval | None = None
    #: non-finite pressure samples bridged by interpolation (``max_fill_s``)
    filled_samples: int = 0

    def __new__(
        cls,
        items: Iterable[SettlingMetrics],
        *,
        removal: RippleRemoval | None = None,
        filled_samples: int = 0,
    ) -> SettlingResults:
        obj = super().__new__(cls, tuple(items))
        obj.removal = removal
        obj.filled_samples = filled_samples
        return obj

    def to_dicts(self) -> list[dict[str, Any]]:
        return [m.to_dict() for m in self]

    def to_dict(self) -> dict[str, Any]:
        """One dict a step (the report merges these rows with the steps' own)."""
        return {"steps": self.to_dicts()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The metrics of :meth:`to_dict`, or of the report's step rows: a row without
        ``settled`` is a step the stage gave no metrics for. The ripple removal and the
        filled-sample count are not in the JSON: None and 0."""
        return cls(SettlingMetrics.from_dict(r) for r in d["steps"] if "settled" in r)

    def to_dataframe(self) -> Any:
        import pandas as pd

        rows = [{k: v for k, v in m.to_dict().items() if k != "reasons"} for m in self]
        return pd.DataFrame(rows, columns=list(SETTLING_COLUMNS))

    def checks(self) -> list[Check]:
        return [c for m in self for c in m.checks()]


def settle_all(
    log: TrialLog,
    steps: Sequence[StepWindow],
    *,
    ripple_hz: Sequence[float] = (),
    params: SettlingParams = SettlingParams(),
) -> SettlingResults:
    """Settling metrics for each of ``steps`` (see the module docstring for definitions).

    ``ripple_hz``: the pump lines to remove (fundamental and harmonics, e.g. from the
    harmonics stage). Empty: the fundamental is estimated from the pressure itself, and
    if no line stands out a ``lowpass_hz`` moving average is used; the result's
    ``ripple_removal`` says which.
    """
    state = log.state
    if not steps or len(state) < 2 or "pressure_bar" not in state:
        return SettlingResults(())
    time_ns = np.asarray(state.time_ns, dtype=np.int64)
    fs = log.timebase.rate_hz or 1.0
    pressure, filled = fill_short_invalid(
        np.asarray(state["pressure_bar"], dtype=np.float64),
        max_samples=int(params.max_fill_s * fs),
    )
    runs = log.timebase.where(np.isfinite(pressure))
    removal = plan_removal(pressure, runs, fs, lines_hz=ripple_hz, lowpass_hz=params.lowpass_hz)
    ctx = _Context(
        log=log,
        time_ns=time_ns,
        centred=apply_removal(pressure, runs, fs, removal),
        causal=apply_removal(pressure, runs, fs, removal, causal=True),
        run_starts=[r.start for r in runs],
        runs=runs,
        half_width=int(np.ceil(removal.half_width_s * fs)),
        removal=removal.describe(),
        params=params,
        fs_hz=fs,
    )
    out = []
    for i, step in enumerate(steps):
        previous = steps[i - 1].start_index if i > 0 else 0
        out.append(_settle_one(ctx, step, not_before=previous))
    return SettlingResults(out, removal=removal, filled_samples=filled)


@dataclass(frozen=True)
class _Context:
    log: TrialLog
    time_ns: np.ndarray
    centred: np.ndarray
    causal: np.ndarray
    run_starts: list[int]
    runs: tuple[slice, ...]
    half_width: int
    removal: str
    params: SettlingParams
    fs_hz: float


def _settle_one(ctx: _Context, step: StepWindow, *, not_before: int) -> SettlingMetrics:
    p = ctx.params
    k0 = step.start_index
    base = SettlingMetrics(
        number=step.number,
        time_s=(step.start_ns - ctx.log.start_ns) * 1e-9,
        from_bar=step.from_bar,
        to_bar=step.to_bar,
        settled=None,
        ripple_removal=ctx.removal,
    )

    def fail(why: str) -> SettlingMetrics:
        return replace(base, reasons={m: why for m in _METRICS})

    if step.onset_in_gap:
        return fail("the set point changed inside a gap: the onset time is unknown")
    r = bisect.bisect_right(ctx.run_starts, k0) - 1
    if r < 0 or not (ctx.runs[r].start <= k0 < ctx.runs[r].stop):
        return fail("no valid pressure at the onset")
    run = ctx.runs[r]
    t = ctx.time_ns
    t0 = int(t[k0])
    # pre-step level: the last pre_window_s, not reaching into the previous step
    lo = max(run.start, not_before, int(np.searchsorted(t, t0 - int(p.pre_window_s * 1e9))))
    pre = ctx.centred[lo : max(lo, k0 - ctx.half_width)]
    pre = pre[np.isfinite(pre)]
    pre_s = pre.shape[0] / max(ctx.fs_hz, 1e-9)
    if pre_s < p.min_pre_s:
        return fail(f"only {pre_s:.3f} s of usable pressure before the step (< {p.min_pre_s} s)")
    hi = min(step.end_index, run.stop)
    # the centred filter must not look past the next onset into the next response
    y = ctx.centred[k0 : hi if step.ends_at_log_end else max(k0, hi - ctx.half_width)]
    ok = np.flatnonzero(np.isfinite(y))
    if ok.size == 0:
        return fail("no usable pressure after the onset")
    last = int(ok[-1]) + 1
    y = y[:last]
    ts = (t[k0 : k0 + last] - t0) * 1e-9
    if np.isnan(y).any():
        return fail("the filtered pressure has holes inside the window")
    analysed_s = float(ts[-1])
    notes: dict[str, str] = {}
    if hi < step.end_index:
        notes["window"] = (
            f"the window is cut by a gap or invalid data {(t[hi - 1] - t0) * 1e-9:.3f} s after"
            " the onset; metrics use the data before it"
        )
    if analysed_s < p.min_window_s:
        why = f"only {analysed_s:.3f} s of usable window after the onset (< {p.min_window_s} s)"
        return fail(why)
    y0 = float(np.mean(pre))
    sigma_pre = float(np.std(pre))
    if sigma_pre > p.max_pre_sigma_frac * abs(step.to_bar - step.from_bar):
        notes["pre_step"] = (
            f"the pressure was not steady before the step (σ = {sigma_pre:.4f} bar, more than"
            f" {p.max_pre_sigma_frac:.0%} of the set-point change): metrics relative to it are"
            " doubtful"
        )
    n_final = max(2, int(min(p.final_window_s, 0.25 * analysed_s) * ctx.fs_hz))
    y_inf = float(np.mean(y[-n_final:]))
    delta = y_inf - y0
    d_sp = step.to_bar - step.from_bar
    sgn = 1.0 if d_sp > 0 else -1.0
    i_pk = int(np.argmax(sgn * y))
    measured = replace(
        base,
        initial_bar=y0,
        final_bar=y_inf,
        peak_bar=float(y[i_pk]),
        peak_time_s=float(ts[i_pk]),
        steady_state_error_bar=step.to_bar - y_inf,
        iae_bar_s=float(np.trapezoid(np.abs(step.to_bar - y), ts)),
        analysed_s=analysed_s,
    )
    reaction, why_reaction = _reaction(ctx, k0, k0 + last, lo, abs(d_sp))
    if why_reaction:
        notes["reaction_time_s"] = why_reaction
    if sgn * delta < p.min_response_frac * abs(d_sp):
        why = (
            f"the pressure moved {delta:+.3f} bar for a {d_sp:+.3f} bar set-point change"
            " (it did not follow the set point)"
        )
        reasons = {m: why for m in _RELATIVE}
        return replace(
            measured,
            settled=False,
            reaction_time_s=reaction,
            reasons=_ordered({**reasons, **notes}),
        )
    rel = (y - y0) / delta
    lo_frac, hi_frac = p.rise_limits
    t_lo = _first_crossing(ts, rel, lo_frac)
    t_hi = _first_crossing(ts, rel, hi_frac)
    rise = None if t_lo is None or t_hi is None else t_hi - t_lo
    if rel[0] >= lo_frac:
        rise = None
        notes["rise_time_s"] = (
            f"the pressure was already {rel[0]:.0%} of the way to its final value at the onset"
        )
    elif rise is None:
        notes["rise_time_s"] = f"the pressure never reached {hi_frac:.0%} of its final change"
    if p.band_about == "final":
        centre, band = y_inf, p.settling_frac * abs(delta)
    else:
        centre, band = step.to_bar, p.settling_frac * abs(d_sp)
    settle, why_settle = _last_exit(ts, np.abs(y - centre), band, p.min_hold_s, "band")
    err = np.abs(y - y_inf)
    transient, why_transient = _last_exit(
        ts, err, p.settling_frac * float(err.max()), p.min_hold_s, "transient band"
    )
    if why_settle:
        notes["settling_time_s"] = why_settle
        # without a settled final value, excursions "beyond it" are not an overshoot
        for name in ("overshoot_pct", "undershoot_pct"):
            notes[name] = "the step did not settle: no final value to measure it against"
    if why_transient:
        notes["transient_time_s"] = why_transient
    sp_band = p.setpoint_frac * abs(d_sp)
    sp_error = step.to_bar - y_inf
    return replace(
        measured,
        settled=settle is not None,
        on_setpoint=None if settle is None else abs(sp_error) <= sp_band,
        setpoint_error_bar=None if settle is None else sp_error,
        setpoint_band_bar=sp_band,
        reaction_time_s=reaction,
        rise_time_s=rise,
        rise_start_s=None if rise is None else t_lo,
        rise_end_s=None if rise is None else t_hi,
        settling_time_s=settle,
        transient_time_s=transient,
        overshoot_pct=None if settle is None else max(0.0, float(rel.max()) - 1.0) * 100.0,
        undershoot_pct=None if settle is None else max(0.0, -float(rel.min())) * 100.0,
        band_bar=band,
        band_centre_bar=centre,
        reasons=_ordered(notes),
    )


def _ordered(notes: dict[str, str]) -> dict[str, str]:
    """Settling first: ``reason`` (the first entry) is then the one a reader needs."""
    order = (
        "settling_time_s",
        "pre_step",
        "rise_time_s",
        "transient_time_s",
        "reaction_time_s",
        "window",
    )
    return {k: notes[k] for k in sorted(notes, key=lambda k: order.index(k) if k in order else 9)}


def _reaction(
    ctx: _Context, k0: int, stop: int, pre_lo: int, step_bar: float
) -> tuple[float | None, str | None]:
    """Reaction time on the causally filtered pressure (never before the true onset)."""
    p = ctx.params
    pre = ctx.causal[pre_lo:k0]
    pre = pre[np.isfinite(pre)]
    if pre.shape[0] < 2:
        return None, "too little causally filtered pressure before the step"
    level = float(np.mean(pre))
    band = max(p.reaction_k_sigma * float(np.std(pre)), p.reaction_min_frac * step_bar)
    y = ctx.causal[k0:stop]
    ts = (ctx.time_ns[k0:stop] - ctx.time_ns[k0]) * 1e-9
    dev = np.abs(y - level)
    out = np.flatnonzero(dev > band)
    if out.size == 0:
        return None, f"the pressure never left the pre-step band (±{band:.4f} bar)"
    j = int(out[0])
    if j == 0:
        return None, "the pressure was already outside the pre-step band at the onset"
    return _interp(ts[j - 1], ts[j], dev[j - 1], dev[j], band), None


def _interp(t_a: float, t_b: float, v_a: float, v_b: float, level: float) -> float:
    if v_b == v_a:
        return float(t_b)
    return float(t_a + (level - v_a) * (t_b - t_a) / (v_b - v_a))


def _first_crossing(ts: np.ndarray, rel: np.ndarray, level: float) -> float | None:
    above = np.flatnonzero(rel >= level)
    if above.size == 0:
        return None
    j = int(above[0])
    if j == 0:
        return float(ts[0])
    return _interp(ts[j - 1], ts[j], rel[j - 1], rel[j], level)


def _last_exit(
    ts: np.ndarray, err: np.ndarray, band: float, min_hold_s: float, what: str
) -> tuple[float | None, str | None]:
    """The last time ``err`` is above ``band``, if it then stays below for ``min_hold_s``."""
    outside = np.flatnonzero(err > band)
    if outside.size == 0:
        return float(ts[0]), None
    j = int(outside[-1])
    if j == err.shape[0] - 1:
        return None, (
            f"still outside the ±{band:.4f} bar {what} at the end of the window"
            f" ({ts[-1]:.3f} s after the onset)"
        )
    t_exit = _interp(ts[j], ts[j + 1], err[j], err[j + 1], band)
    hold = float(ts[-1]) - t_exit
    if hold < min_hold_s:
        return None, (
            f"inside the ±{band:.4f} bar {what} only for the last {hold:.3f} s (< {min_hold_s} s)"
        )
    return t_exit, None
