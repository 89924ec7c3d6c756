"""The windows, periodogram, correlation and bounded minimiser the stages use in place of
scipy's, against scipy: the same numbers to rounding, and the same minimiser iterates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, signal

from pipeline.stages._fminbound import minimize_bounded
from pipeline.stages._spectral import _DIRECT_MACS, correlate_valid, hann, periodogram_hann


@pytest.mark.parametrize("n", [0, 1, 2, 3, 16, 17, 1000, 1001])
def test_hann_windows_are_scipys(n: int) -> None:
    np.testing.assert_array_equal(hann(n), signal.windows.hann(n))
    if n:  # scipy's get_window refuses 0 samples
        np.testing.assert_array_equal(hann(n, sym=False), signal.get_window("hann", n))


@pytest.mark.parametrize("n", [64, 127, 512])
def test_periodogram_is_scipys(n: int) -> None:
    rng = np.random.default_rng(n)
    frames = 3.0 + np.linspace(0, 1, n)[None, :] + rng.standard_normal((5, n))
    f_ref, p_ref = signal.periodogram(frames, fs=250.0, window="hann", detrend="linear", axis=-1)
    f, pxx = periodogram_hann(frames, rate_hz=250.0)
    np.testing.assert_allclose(f, f_ref, rtol=1e-14)
    np.testing.assert_allclose(pxx, p_ref, rtol=1e-9, atol=1e-12 * float(np.max(p_ref)))


@pytest.mark.parametrize(("n_r", "n_lags"), [(1, 1), (50, 651), (1100, 651), (20_000, 651)])
def test_valid_correlation_is_scipys(n_r: int, n_lags: int) -> None:
    """The direct sums and, above ``_DIRECT_MACS``, the FFT (the last case)."""
    rng = np.random.default_rng(n_r)
    m = rng.standard_normal(n_r + n_lags - 1)
    r = rng.standard_normal(n_r)
    ref = signal.correlate(m, r, mode="valid")
    got = correlate_valid(m, r)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-11 * float(np.max(np.abs(ref))))
    assert (n_r * n_lags > _DIRECT_MACS) == (n_r == 20_000)


def _scipy(f: object, bounds: tuple[float, float], **options: float) -> optimize.OptimizeResult:
    return optimize.minimize_scalar(f, bounds=bounds, method="bounded", options=options)


CASES = [
    (lambda x: (x - 0.3) ** 2, (-1.0, 2.0), {}),
    (lambda x: math.cos(3 * x) + 0.1 * x, (0.0, 4.0), {"xatol": 1e-9}),
    (lambda x: -math.exp(-((x - 23.01) ** 2) / 1e-4), (22.99, 23.03), {"xatol": 1e-5}),
    (lambda x: abs(x - 1.0), (1.0, 1.0), {}),  # an empty interval
    (lambda x: x, (0.0, 1.0), {}),  # the minimum on the bound
    (lambda x: math.sin(x), (0.0, 10.0), {"xatol": 1e-12, "maxiter": 5}),  # runs out
]


@pytest.mark.parametrize(("func", "bounds", "options"), CASES)
def test_bounded_minimiser_has_scipys_iterates(
    func: object, bounds: tuple[float, float], options: dict[str, float]
) -> None:
    seen: list[float] = []
    seen_ref: list[float] = []

    def ours(x: float) -> float:
        seen.append(x)
        return func(x)  # type: ignore[operator, no-any-return]

    def theirs(x: float) -> float:
        seen_ref.append(float(x))
        return func(x)  # type: ignore[operator, no-any-return]

    ref = _scipy(theirs, bounds, **options)
    got = minimize_bounded(ours, bounds, **options)  # type: ignore[arg-type]
    assert seen == seen_ref
    assert (got.x, got.fun, got.nfev, got.success) == (ref.x, ref.fun, ref.nfev, ref.success)


def test_bounded_minimiser_fails_on_nan_and_refuses_bad_bounds() -> None:
    ref = _scipy(lambda x: math.nan, (0.0, 1.0))
    got = minimize_bounded(lambda x: math.nan, (0.0, 1.0))
    assert got.success is False and ref.success is False
    assert got.nfev == ref.nfev
    with pytest.raises(ValueError, match="lower bound"):
        minimize_bounded(lambda x: x, (1.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        minimize_bounded(lambda x: x, (0.0, math.inf))
