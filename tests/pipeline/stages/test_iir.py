"""The numpy filters of the analysis path against scipy.signal, their reference: the same
designs, the same filtered numbers to rounding (seeded random inputs, the stages' own
filters, poles close to the unit circle, lengths around the solver's block sizes), and a
fresh interpreter that imports the analysis without scipy.signal or scipy.optimize."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from pipeline.stages import _iir
from pipeline.stages._spectral import notch_sos
from tests.support.paths import ROOT

FS_HZ = 1000.0

#: (order, cutoff, btype) as the stages design them, and harder ones of the same kinds
DESIGNS = [
    (4, 4.0, "highpass"),  # harmonics: 0.5 · the band's lower edge
    (4, 20.0, "highpass"),  # chattering
    (4, 10.0, "lowpass"),  # limit cycle
    (4, 0.5, "lowpass"),  # poles 0.997 from the origin
    (4, 0.1, "highpass"),
    (4, 400.0, "lowpass"),
    (2, 100.0, "highpass"),
    (6, 30.0, "lowpass"),
    (1, (22.5, 23.5), "bandstop"),  # a pump line's notch
    (1, (1.0, 400.0), "bandstop"),  # wide: two real poles
    (2, (45.0, 47.0), "bandstop"),
    (3, (100.0, 200.0), "bandstop"),
]


def _ref_sos(order: int, cutoff: float | tuple[float, float], btype: str) -> np.ndarray:
    sos: np.ndarray = signal.butter(order, cutoff, btype, fs=FS_HZ, output="sos")
    return sos


def _relerr(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


@pytest.mark.parametrize(("order", "cutoff", "btype"), DESIGNS)
def test_butter_is_scipys_design(
    order: int, cutoff: float | tuple[float, float], btype: str
) -> None:
    ref = _ref_sos(order, cutoff, btype)
    got = _iir.butter(order, cutoff, btype, FS_HZ)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize(
    ("order", "cutoff", "btype"),
    [(3, 10.0, "lowpass"), (4, 0.0, "lowpass"), (4, 500.0, "highpass"), (2, 5.0, "bandpass")],
)
def test_butter_refuses_what_it_does_not_design(
    order: int, cutoff: float | tuple[float, float], btype: str
) -> None:
    with pytest.raises(ValueError, match="butter"):
        _iir.butter(order, cutoff, btype, FS_HZ)


@pytest.mark.parametrize(("order", "cutoff", "btype"), DESIGNS)
def test_frequency_response_and_initial_state_are_scipys(
    order: int, cutoff: float | tuple[float, float], btype: str
) -> None:
    sos = _ref_sos(order, cutoff, btype)
    freqs = [0.05, 1.0, 4.0, 23.0, 46.0, 99.9, 250.0, 499.0]
    np.testing.assert_allclose(
        _iir.sosfreqz(sos, freqs, FS_HZ),
        signal.sosfreqz(sos, worN=freqs, fs=FS_HZ)[1],
        rtol=1e-10,
        atol=1e-14,
    )
    # scipy solves a linear system where _iir has a closed form: agreement to its rounding
    ref = signal.sosfilt_zi(sos)
    assert _relerr(_iir.sosfilt_zi(sos), ref) < 1e-9


@pytest.mark.parametrize("n", [2, 3, 15, 16, 17, 511, 512, 513, 1024, 20_001, 65_538, 150_001])
def test_sosfilt_with_a_state_is_scipys_on_random_input(n: int) -> None:
    rng = np.random.default_rng(n)
    sos = np.vstack([_ref_sos(4, 20.0, "highpass"), _ref_sos(1, (45.0, 47.0), "bandstop")])
    x = rng.standard_normal(n)
    zi = rng.standard_normal((sos.shape[0], 2))
    ref, zf_ref = signal.sosfilt(sos, x, zi=zi)
    got, zf = _iir.sosfilt(sos, x, zi)
    assert _relerr(got, ref) < 1e-12
    np.testing.assert_allclose(zf, zf_ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(("order", "cutoff", "btype"), DESIGNS)
@pytest.mark.parametrize("n", [100, 3000, 30_000])
def test_sosfiltfilt_is_scipys(
    order: int, cutoff: float | tuple[float, float], btype: str, n: int
) -> None:
    """A pressure-like input: an offset, a random walk and a pump line."""
    sos = _ref_sos(order, cutoff, btype)
    rng = np.random.default_rng(n)
    t_s = np.arange(n) / FS_HZ
    x = 3.0 + np.cumsum(rng.standard_normal(n)) * 0.01 + 0.05 * np.sin(2 * np.pi * 23 * t_s)
    if n <= 3 * (2 * sos.shape[0] + 1):
        with pytest.raises(ValueError, match="padding"):
            _iir.sosfiltfilt(sos, x)
        return
    # scipy itself is 1e-10 off a long-double reference on the lowest cutoffs
    assert _relerr(_iir.sosfiltfilt(sos, x), signal.sosfiltfilt(sos, x)) < 1e-9


def test_sosfiltfilt_of_a_notch_cascade_on_a_long_input_is_scipys() -> None:
    """The chattering stage's cascade: a high-pass and a notch at each pump line."""
    sos = np.vstack(
        [_ref_sos(4, 20.0, "highpass"), notch_sos(FS_HZ, [23.0 * k for k in range(1, 22)], 0.5)]
    )
    rng = np.random.default_rng(7)
    x = 3.0 + rng.standard_normal(400_000)
    assert _relerr(_iir.sosfiltfilt(sos, x), signal.sosfiltfilt(sos, x)) < 1e-10


def test_sosfiltfilt_of_a_near_unit_circle_lowpass_on_a_long_input_is_scipys() -> None:
    sos = _ref_sos(4, 0.5, "lowpass")
    rng = np.random.default_rng(8)
    x = 3.0 + np.cumsum(rng.standard_normal(400_000)) * 0.01
    assert _relerr(_iir.sosfiltfilt(sos, x), signal.sosfiltfilt(sos, x)) < 1e-9


def test_sosfiltfilt_keeps_a_constant_and_removes_it() -> None:
    """The steady-state start: a constant passes a low-pass and vanishes in a high-pass,
    with no start-up transient at either end."""
    x = np.full(5000, 2.5)
    np.testing.assert_allclose(_iir.sosfiltfilt(_ref_sos(4, 0.5, "lowpass"), x), x, rtol=1e-9)
    assert np.max(np.abs(_iir.sosfiltfilt(_ref_sos(4, 4.0, "highpass"), x))) < 1e-9


def _long_double_sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """sosfiltfilt as scipy defines it, one sample at a time in long double."""
    ld = np.longdouble

    def run(v: np.ndarray, level: np.longdouble) -> np.ndarray:
        scale = ld(1)
        for b0, b1, b2, _a0, a1, a2 in (tuple(ld(c) for c in row) for row in sos):
            dc = (b0 + b1 + b2) / (1 + a1 + a2)
            z0 = scale * level * (b1 + b2 - (a1 + a2) * dc)
            z1 = scale * level * (b2 - a2 * dc)
            scale *= dc
            out = np.empty_like(v)
            for i, xi in enumerate(v):
                yi = b0 * xi + z0
                z0, z1 = b1 * xi - a1 * yi + z1, b2 * xi - a2 * yi
                out[i] = yi
            v = out
        return v

    edge = 3 * (2 * sos.shape[0] + 1)
    xl = x.astype(ld)
    ext = np.concatenate((2 * xl[0] - xl[edge:0:-1], xl, 2 * xl[-1] - xl[-2 : -(edge + 2) : -1]))
    y = run(ext, ext[0])
    y = run(y[::-1].copy(), y[-1])
    return y[::-1][edge:-edge]


@pytest.mark.skipif(
    bool(np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps), reason="no long double"
)
@pytest.mark.parametrize(("cutoff_hz", "btype"), [(0.1, "highpass"), (0.5, "lowpass")])
def test_sosfiltfilt_near_z_1_is_as_close_to_long_double_as_scipy(
    cutoff_hz: float, btype: str
) -> None:
    """Poles 0.9997 from the origin near z = 1: a carried state of (y[n], y[n-1]) lost
    digits to cancellation (1e-8 off, where scipy is 1e-10 off); (y, y - y_prev) keeps
    them."""
    sos = _ref_sos(4, cutoff_hz, btype)
    rng = np.random.default_rng(1)
    n = 20_000
    x = 3.0 + np.cumsum(rng.standard_normal(n)) * 0.01
    x += 0.05 * np.sin(2 * np.pi * 23 * np.arange(n) / FS_HZ)
    truth = _long_double_sosfiltfilt(sos, x).astype(np.float64)
    scipy_off = _relerr(signal.sosfiltfilt(sos, x), truth)
    assert _relerr(_iir.sosfiltfilt(sos, x), truth) < max(scipy_off, 1e-11)


_IMPORTS = """
import sys
import pipeline.analyse, pipeline.loader
print(sorted(m for m in ("scipy.signal", "scipy.optimize") if m in sys.modules))
"""


def test_the_analysis_imports_neither_scipy_signal_nor_scipy_optimize() -> None:
    """Run in a fresh interpreter, the only place an import can be seen not to happen:
    importing scipy.signal costs a worker ~1.3 s of CPU before its first log."""
    done = subprocess.run(
        [sys.executable, "-c", _IMPORTS],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["[]"]
