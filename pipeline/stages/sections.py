"""Stage 8: the pressure's response to each change of the open boom sections.

Closing a section of a site-specific sprayer cuts the flow through the boom, and the
pressure jumps before the loop brings it back; reopening one makes it dip. This is the
disturbance a site-specific trial is run for (the paper's introduction: the pressure
must stay at its set point while sections switch). For each change of
``/sprayer/nozzles.open_mask`` (not the initial state), with onset ``t = 0``, on the
pressure with the pump lines removed by the same zero-phase comb as settling
(:mod:`pipeline.stages._filters`):

- ``setpoint_bar``: the set point at the change; the band is ±``band_frac``·set point
  (2 % by default, the settling band of a disturbance rejection, stepinfo's
  ``SettlingTimeThreshold`` applied to the set point since Δ of a disturbance is 0).
- ``before_bar``: mean pressure over the ``pre_window_s`` before the change (a half
  filter width before the onset left out); ``in_band_before`` whether it was in the band.
- ``excursion_bar``: the largest deviation y − set point after the change, signed (a
  closing section gives a positive one), and ``excursion_pct`` in % of the set point;
  ``excursion_time_s`` when it happened.
- ``recovery_time_s``: the last time |y − set point| exceeds the band; 0 when it never
  left it. ``recovered`` is true when the pressure then stays in the band for
  ``min_hold_s`` up to the end of the window; false (with the reason) when it is still
  outside the band at the next section change or set-point step (however short the
  window); None (cannot tell) when it is still outside at a gap or the log's end, or
  came back less than ``min_hold_s`` before the window's end.

The window ends at the next section change, set-point change, gap or the end of the
log. A window shorter than ``min_window_s`` (and not a failure), or less than
``min_pre_s`` of pressure before the change, gives null with a reason, never 0.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final, Self

import numpy as np

from pipeline.log import TrialLog

from ._check import Check, Status
from ._filters import apply_removal, fill_short_invalid, plan_removal
from ._result import build

__all__ = ["SectionChange", "SectionChanges", "SectionParams", "section_changes"]


@dataclass(frozen=True)
class SectionParams:
    """Parameters of :func:`section_changes` (see the module docstring)."""

    #: recovery band about the set point, as a fraction of the set point
    band_frac: float = 0.02
    #: the pressure must stay in the band this long to have recovered, s
    min_hold_s: float = 0.3
    pre_window_s: float = 0.5
    min_pre_s: float = 0.1
    min_window_s: float = 0.5
    #: runs of non-finite pressure up to this long are interpolated, s
    max_fill_s: float = 0.005
    #: the low-pass used when no pump line is given and none is found (None: no filter)
    lowpass_hz: float | None = 20.0

    def __post_init__(self) -> None:
        if not (0.0 < self.band_frac < 1.0 and self.min_hold_s >= 0.0):
            msg = "SectionParams: need 0 < band_frac < 1 and min_hold_s >= 0"
            raise ValueError(msg)


@dataclass(frozen=True)
class SectionChange:
    """One change of the open sections (times in s from the change; ``time_s`` from the
    log start). Unavailable metrics are None, with the reason in ``reason``."""

    number: int
    time_s: float
    from_mask: int
    to_mask: int
    open_before: int
    open_after: int
    setpoint_bar: float | None
    band_bar: float | None = None
    before_bar: float | None = None
    in_band_before: bool | None = None
    excursion_bar: float | None = None
    excursion_pct: float | None = None
    excursion_time_s: float | None = None
    recovery_time_s: float | None = None
    recovered: bool | None = None
    analysed_s: float = 0.0
    reason: str | None = None

    @property
    def label(self) -> str:
        return f"{self.open_before}→{self.open_after} open"

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in SECTION_COLUMNS}

    def checks(self) -> list[Check]:
        name = f"section change {self.number} at {self.time_s:.2f} s ({self.label})"
        if self.recovered is None:
            return [Check(name, Status.SKIP, self.reason or "not evaluated")]
        size = (
            f"excursion {self.excursion_bar:+.3f} bar ({self.excursion_pct:+.1f} % of the"
            f" set point)"
        )
        if not self.recovered:
            return [Check(name, Status.FAIL, f"did not recover: {self.reason}; {size}")]
        return [Check(name, Status.PASS, f"recovered in {self.recovery_time_s:.3f} s, {size}")]


#: The keys of ``SectionChange.to_dict`` and the columns of the data frame, in order.
SECTION_COLUMNS: Final = (
    "number", "time_s", "from_mask", "to_mask", "open_before", "open_after",
    "setpoint_bar", "band_bar", "before_bar", "in_band_before", "excursion_bar",
    "excursion_pct", "excursion_time_s", "recovery_time_s", "recovered", "analysed_s",
    "reason",
)  # fmt: skip


class SectionChanges(tuple[SectionChange, ...]):
    """Every section change, in time order (a tuple, with the stage conventions)."""

    ripple_removal: str = ""
    params: SectionParams = SectionParams()

    def __new__(
        cls,
        items: Iterable[SectionChange],
        *,
        ripple_removal: str = "",
        params: SectionParams = SectionParams(),
    ) -> SectionChanges:
        obj = super().__new__(cls, tuple(items))
        obj.ripple_removal = ripple_removal
        obj.params = params
        return obj

    def to_dicts(self) -> list[dict[str, Any]]:
        return [c.to_dict() for c in self]

    def to_dict(self) -> dict[str, Any]:
        return {
            "changes": self.to_dicts(),
            "band_frac": self.params.band_frac,
            "min_hold_s": self.params.min_hold_s,
            "ripple_removal": self.ripple_removal,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The changes of :meth:`to_dict` (of the parameters, the two it holds)."""
        params = replace(SectionParams(), band_frac=d["band_frac"], min_hold_s=d["min_hold_s"])
        changes = (build(SectionChange, c) for c in d["changes"])
        return cls(changes, ripple_removal=d["ripple_removal"], params=params)

    def to_dataframe(self) -> Any:
        import pandas as pd

        return pd.DataFrame(self.to_dicts(), columns=list(SECTION_COLUMNS))

    def checks(self) -> list[Check]:
        return [c for change in self for c in change.checks()]


def section_changes(
    log: TrialLog,
    *,
    ripple_hz: Sequence[float] = (),
    params: SectionParams = SectionParams(),
) -> SectionChanges:
    """The response to each change of the open sections (definitions: module docstring).

    ``ripple_hz``: the pump lines to remove (e.g. the harmonics stage's line family);
    empty: estimated from the pressure, as in :func:`pipeline.stages.settling.settle_all`.
    No nozzle record or no change: an empty result.
    """
    nz = log.nozzles
    state = log.state
    if nz is None or len(nz) < 2 or "open_mask" not in nz or len(state) < 2:
        return SectionChanges((), params=params)
    masks = np.asarray(nz["open_mask"], dtype=np.int64)
    nz_ns = np.asarray(nz.time_ns, dtype=np.int64)
    changed = np.flatnonzero(masks[1:] != masks[:-1]) + 1
    if changed.size == 0 or "pressure_bar" not in state:
        return SectionChanges((), params=params)
    time_ns = np.asarray(state.time_ns, dtype=np.int64)
    fs = log.timebase.rate_hz or 1.0
    pressure, _ = fill_short_invalid(
        np.asarray(state["pressure_bar"], dtype=np.float64),
        max_samples=int(params.max_fill_s * fs),
    )
    runs = log.timebase.where(np.isfinite(pressure))
    removal = plan_removal(pressure, runs, fs, lines_hz=ripple_hz, lowpass_hz=params.lowpass_hz)
    ctx = _Context(
        time_ns=time_ns,
        start_ns=log.start_ns,
        filtered=apply_removal(pressure, runs, fs, removal),
        setpoint=np.asarray(state["setpoint_bar"], dtype=np.float64)
        if "setpoint_bar" in state
        else np.full(time_ns.shape[0], np.nan),
        runs=runs,
        run_starts=[r.start for r in runs],
        half_width=int(np.ceil(removal.half_width_s * fs)),
        fs_hz=fs,
        params=params,
    )
    sp_changes = _setpoint_changes_ns(ctx)
    ends = sorted({*nz_ns[changed].tolist(), *sp_changes})
    out = []
    for number, j in enumerate(changed.tolist(), start=1):
        t0 = int(nz_ns[j])
        nxt = bisect.bisect_right(ends, t0)
        end_ns = ends[nxt] if nxt < len(ends) else None
        out.append(_one(ctx, number, t0, int(masks[j - 1]), int(masks[j]), end_ns))
    return SectionChanges(out, ripple_removal=removal.describe(), params=params)


@dataclass(frozen=True)
class _Context:
    time_ns: np.ndarray
    start_ns: int
    filtered: np.ndarray
    setpoint: np.ndarray
    runs: tuple[slice, ...]
    run_starts: list[int]
    half_width: int
    fs_hz: float
    params: SectionParams = field(default_factory=SectionParams)


def _setpoint_changes_ns(ctx: _Context) -> list[int]:
    sp = ctx.setpoint
    ok = np.isfinite(sp)
    idx = np.flatnonzero(ok[1:] & ok[:-1] & (sp[1:] != sp[:-1])) + 1
    return [int(t) for t in ctx.time_ns[idx]]


def _one(
    ctx: _Context, number: int, t0: int, before: int, after: int, end_ns: int | None
) -> SectionChange:
    p = ctx.params
    base = SectionChange(
        number=number,
        time_s=(t0 - ctx.start_ns) * 1e-9,
        from_mask=before,
        to_mask=after,
        open_before=before.bit_count(),
        open_after=after.bit_count(),
        setpoint_bar=None,
    )

    def null(why: str) -> SectionChange:
        return replace(base, reason=why)

    t = ctx.time_ns
    k0 = int(np.searchsorted(t, t0))
    r = bisect.bisect_right(ctx.run_starts, k0) - 1
    if k0 >= t.shape[0] or r < 0 or not (ctx.runs[r].start <= k0 < ctx.runs[r].stop):
        return null("no valid pressure at the change")
    run = ctx.runs[r]
    sp = float(ctx.setpoint[k0])
    if not np.isfinite(sp) or sp <= 0.0:
        return null("no positive set point at the change: the band is undefined")
    band = p.band_frac * sp
    lo = max(run.start, int(np.searchsorted(t, t0 - int(p.pre_window_s * 1e9))))
    pre = ctx.filtered[lo : max(lo, k0 - ctx.half_width)]
    pre = pre[np.isfinite(pre)]
    if pre.shape[0] / ctx.fs_hz < p.min_pre_s:
        return null(f"less than {p.min_pre_s} s of usable pressure before the change")
    next_k = None if end_ns is None else int(np.searchsorted(t, end_ns))
    by_next = next_k is not None and next_k <= run.stop  # not a gap or the log's end
    hi = run.stop if next_k is None else min(run.stop, next_k)
    y = ctx.filtered[k0:hi]
    ok = np.flatnonzero(np.isfinite(y))
    if ok.size == 0:
        return null("no usable pressure after the change")
    y = y[: int(ok[-1]) + 1]
    ts = (t[k0 : k0 + y.shape[0]] - t0) * 1e-9
    analysed_s = float(ts[-1])
    short = (
        f"only {analysed_s:.3f} s of usable pressure before the next change, set-point"
        f" step or gap (< {p.min_window_s} s)"
    )
    if y.shape[0] < 2 or np.isnan(y).any():
        return null(short)
    dev = y - sp
    i_pk = int(np.argmax(np.abs(dev)))
    before_bar = float(np.mean(pre))
    measured = replace(
        base,
        setpoint_bar=sp,
        band_bar=band,
        before_bar=before_bar,
        in_band_before=abs(before_bar - sp) <= band,
        excursion_bar=float(dev[i_pk]),
        excursion_pct=100.0 * float(dev[i_pk]) / sp,
        excursion_time_s=float(ts[i_pk]),
        analysed_s=analysed_s,
    )
    outside = np.flatnonzero(np.abs(dev) > band)
    if outside.size and int(outside[-1]) == dev.shape[0] - 1:
        still = f"still outside the ±{band:.4f} bar band {analysed_s:.3f} s after the change"
        if by_next:
            return replace(measured, recovered=False, reason=f"{still}, at the next change")
        # the log (or its valid data) ends: what came after is unknown
        return replace(measured, reason=f"{still}, where the data end: cannot tell")
    if analysed_s < p.min_window_s:  # in the band at its end, but too short to tell
        return replace(measured, reason=short)
    if outside.size == 0:
        return replace(measured, recovery_time_s=0.0, recovered=True)
    j = int(outside[-1])
    a, b = abs(dev[j]), abs(dev[j + 1])
    t_exit = float(ts[j] + (a - band) * (ts[j + 1] - ts[j]) / (a - b)) if a != b else float(ts[j])
    hold = analysed_s - t_exit
    if hold < p.min_hold_s:
        # back in the band when the window ends: too short to say it stays there
        why = (
            f"back inside the ±{band:.4f} bar band {t_exit:.3f} s after the change, but the"
            f" window ends {hold:.3f} s later (< {p.min_hold_s} s): cannot tell"
        )
        return replace(measured, reason=why)
    return replace(measured, recovery_time_s=t_exit, recovered=True)
