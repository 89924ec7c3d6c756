"""The stages' Welch estimate (one FFT of each signal's segments for Pxx, Pyy and Pxy) gives
scipy's ``welch`` and ``csd`` numbers, to rounding, for even and odd segment lengths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from pipeline.stages._spectral import welch


@pytest.mark.parametrize(("n", "nperseg"), [(4000, 1024), (1024, 1024), (2999, 999), (1500, 256)])
def test_welch_and_csd_are_scipys(n: int, nperseg: int) -> None:
    rng = np.random.default_rng(n)
    t_s = np.arange(n) / 1000.0
    x = 3.0 + np.sin(2 * np.pi * 23.0 * t_s) + rng.normal(size=n)
    y = 0.5 * x + rng.normal(size=n)
    f, pxx, pyy, pxy = welch(x, rate_hz=1000.0, nperseg=nperseg, y=y)
    kw = {"fs": 1000.0, "nperseg": nperseg}
    f_ref, pxx_ref = signal.welch(x, **kw)
    np.testing.assert_array_equal(f, f_ref)
    np.testing.assert_allclose(pxx, pxx_ref, rtol=1e-12, atol=0)
    np.testing.assert_allclose(pyy, signal.welch(y, **kw)[1], rtol=1e-12, atol=0)
    pxy_ref = signal.csd(x, y, **kw)[1]
    np.testing.assert_allclose(pxy, pxy_ref, rtol=1e-10, atol=1e-12 * float(np.abs(pxy_ref).max()))
    alone = welch(x, rate_hz=1000.0, nperseg=nperseg)
    assert alone[2] is None and alone[3] is None
    np.testing.assert_array_equal(alone[1], pxx)
