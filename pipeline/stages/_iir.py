"""Butterworth filters as second-order sections, zero-phase filtering and frequency
response, in numpy: the numbers of ``scipy.signal.butter``, ``sosfilt``, ``sosfilt_zi``,
``sosfiltfilt`` and ``sosfreqz`` to rounding.

Why not scipy.signal: importing it costs ~1.3 s of CPU (scipy 1.17 parses hundreds of
docstrings and pulls in scipy.stats), paid once by every process that analyses a log
and twice by a two-worker batch; the stages need five small functions of it.

A section is ``[b0, b1, b2, 1, a1, a2]``; its difference equation ``y[n] = b0 x[n] +
b1 x[n-1] + b2 x[n-2] - a1 y[n-1] - a2 y[n-2]``. Filtering has no per-sample Python loop:
each section is an FIR part (``np.convolve``) followed by its all-pole part, which is
solved exactly (to rounding) block by block (:func:`_all_pole`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

__all__ = ["butter", "sosfilt", "sosfilt_zi", "sosfiltfilt", "sosfreqz"]

#: Samples per block of the all-pole solve, and blocks per super-block (see _all_pole):
#: the fastest on 30 s logs at 1 kHz of the sizes tried (8-32, 16-64).
_BLOCK = 16
_SUPER = 32
#: Samples that go through every section before the next ones do (see sosfilt).
_CHUNK = 65_536


def butter(
    order: int, cutoff_hz: float | tuple[float, float], btype: str, rate_hz: float
) -> np.ndarray:
    """``scipy.signal.butter(order, cutoff_hz, btype, fs=rate_hz, output="sos")`` for
    ``btype`` "lowpass", "highpass" or "bandstop": shape (n_sections, 6).

    As scipy does it: the analog prototype's poles ``-exp(iπm/(2N))``, m = -N+1, -N+3, ...,
    N-1 (buttap); the band edges prewarped ``4 tan(π Wn/2)`` (Wn = 2 f/fs, and fs = 2 in
    the transform); lp2lp / lp2hp / lp2bs in zeros, poles and gain; the bilinear
    transform; then :func:`_zpk2sos`. Raises ValueError for an edge outside (0, fs/2)."""
    wn = np.atleast_1d(np.asarray(cutoff_hz, dtype=np.float64)) / (rate_hz / 2)
    if np.any(wn <= 0) or np.any(wn >= 1):
        msg = f"butter: critical frequencies must be 0 < f < fs/2 (fs={rate_hz})"
        raise ValueError(msg)
    if order < 1 or (order % 2 and btype != "bandstop"):
        # an odd order's real pole would need scipy's whole pairing rule; no stage uses one
        raise ValueError("butter: the order must be even (any order for a bandstop)")
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * order))
    z = np.empty(0, dtype=np.complex128)
    k = 1.0
    warped = 4.0 * np.tan(np.pi * wn / 2.0)
    if btype == "lowpass" and wn.size == 1:
        wo = float(warped[0])
        z, p, k = wo * z, wo * p, k * wo**order
    elif btype == "highpass" and wn.size == 1:
        wo = float(warped[0])
        k = k * float(np.real(np.prod(-z) / np.prod(-p)))
        z, p = np.concatenate((wo / z, np.zeros(order))), wo / p
    elif btype == "bandstop" and wn.size == 2 and wn[0] < wn[1]:
        bw, wo = float(warped[1] - warped[0]), float(np.sqrt(warped[0] * warped[1]))
        k = k * float(np.real(np.prod(-z) / np.prod(-p)))
        p_hp = (bw / 2 / p).astype(np.complex128)
        p = np.concatenate((p_hp + np.sqrt(p_hp**2 - wo**2), p_hp - np.sqrt(p_hp**2 - wo**2)))
        z = np.concatenate((np.full(order, 1j * wo), np.full(order, -1j * wo)))
    else:
        msg = f"butter: {btype!r} with {wn.size} edge(s) is not a supported band type"
        raise ValueError(msg)
    # bilinear transform, fs = 2
    degree = p.size - z.size
    k = k * float(np.real(np.prod(4.0 - z) / np.prod(4.0 - p)))
    z = np.concatenate(((4.0 + z) / (4.0 - z), -np.ones(degree)))
    p = (4.0 + p) / (4.0 - p)
    return _zpk2sos(z, p, k)


def _zpk2sos(z: np.ndarray, p: np.ndarray, k: float) -> np.ndarray:
    """``scipy.signal.zpk2sos(z, p, k)`` (pairing "nearest") for the designs of
    :func:`butter`, whose zeros are all alike (all at -1, all at +1, or all one conjugate
    pair on the unit circle) and whose poles number an even count: each conjugate pair of
    poles (real poles: the one closest to the unit circle with the next closest) makes a
    section with two of the zeros; the poles closest to the unit circle go last, as in
    scipy, and the gain into the first section's numerator."""
    tol = 100 * np.finfo(np.float64).eps
    real = np.abs(p.imag) <= tol * np.abs(p)
    groups = [(complex(q), complex(q.conjugate())) for q in p[~real & (p.imag > 0)]]
    reals = sorted(p[real].real.tolist(), key=lambda q: abs(1 - abs(q)))
    groups += [(complex(reals[i]), complex(reals[i + 1])) for i in range(0, len(reals), 2)]
    groups.sort(key=lambda pq: abs(1 - abs(pq[0])), reverse=True)  # worst last
    numerator = np.real(np.poly([z[0], np.conj(z[0])]))
    sos = np.zeros((len(groups), 6))
    for i, (p1, p2) in enumerate(groups):
        sos[i, :3] = numerator
        sos[i, 3:] = np.real(np.poly([p1, p2]))
    sos[0, :3] *= k
    return sos


def sosfreqz(sos: np.ndarray, freqs_hz: Sequence[float], rate_hz: float) -> np.ndarray:
    """``scipy.signal.sosfreqz(sos, worN=freqs_hz, fs=rate_hz)[1]``: the complex response
    ∏ (b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²) at z = exp(2πi f/fs)."""
    zm1 = np.exp(-1j * (2 * np.pi * np.asarray(freqs_hz, dtype=np.float64) / rate_hz))
    h = np.ones(zm1.shape, dtype=np.complex128)
    for b0, b1, b2, a0, a1, a2 in np.asarray(sos, dtype=np.float64):
        h *= (b0 + zm1 * (b1 + zm1 * b2)) / (a0 + zm1 * (a1 + zm1 * a2))
    return h


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi(sos)``: the state of each section (direct form II
    transposed, shape (n_sections, 2)) in the steady state of a unit step, i.e. after a
    constant history x = c, y = c·H(1) with c the DC gain of the sections before it.
    In closed form (scipy solves a linear system): z0 = b1 + b2 - (a1 + a2)·H(1),
    z1 = b2 - a2·H(1)."""
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s, (b0, b1, b2, a0, a1, a2) in enumerate(np.asarray(sos, dtype=np.float64)):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        dc = (b0 + b1 + b2) / (1.0 + a1 + a2)
        zi[s] = scale * (b1 + b2 - (a1 + a2) * dc), scale * (b2 - a2 * dc)
        scale *= dc
    return zi


def sosfilt(
    sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.sosfilt(sos, x, zi=zi)`` of a 1-D ``x`` (at least 2 samples):
    ``(y, zf)``, the initial and final states in scipy's form (direct form II
    transposed, shape (n_sections, 2); zero when ``zi`` is None).

    A state (z0, z1) adds the impulses z0 at n = 0 and z1 at n = 1 to the section's FIR
    output; the all-pole part then starts from rest. A long ``x`` goes through every
    section a chunk of ``_CHUNK`` samples at a time, each section's final state the next
    chunk's initial one (the same numbers): what one section writes stays in the cache
    for the next (a one-hour log at 1 kHz filtered 1.4× faster)."""
    sos = np.asarray(sos, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 2:
        raise ValueError("sosfilt: x must be 1-D with at least 2 samples")
    coefs = [tuple(float(v) / float(row[3]) for v in row) for row in sos]
    state = np.zeros((sos.shape[0], 2)) if zi is None else np.array(zi, dtype=np.float64)
    # no chunk shorter than 2 samples: a state needs the last two inputs and outputs
    cuts = list(range(0, x.size - 2, _CHUNK))[1:] if x.size > _CHUNK else []
    pieces = []
    for y in np.split(x, cuts):
        for s, (b0, b1, b2, _, a1, a2) in enumerate(coefs):
            w = np.convolve(y, np.array([b0, b1, b2]))[: y.size]
            w[0] += state[s, 0]
            w[1] += state[s, 1]
            out = _all_pole(w, a1, a2)
            state[s] = (
                b1 * y[-1] + b2 * y[-2] - a1 * out[-1] - a2 * out[-2],
                b2 * y[-1] - a2 * out[-1],
            )
            y = out
        pieces.append(y)
    return (pieces[0] if len(pieces) == 1 else np.concatenate(pieces)), state


def sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfiltfilt(sos, x)`` of a 1-D ``x``: forward, then backward, each
    pass started in the steady state of its first sample (:func:`sosfilt_zi`), on ``x``
    extended at both ends by odd reflection over ``3·(2·n_sections + 1)`` samples (fewer
    by 3 for each first-order section, as scipy counts them). Raises ValueError when
    ``x`` is not longer than that padding."""
    sos = np.asarray(sos, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    ntaps = 2 * sos.shape[0] + 1
    ntaps -= min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    edge = 3 * ntaps
    if x.ndim != 1 or x.size <= edge:
        msg = f"sosfiltfilt: x must be 1-D and longer than the padding ({edge} samples)"
        raise ValueError(msg)
    ext = np.concatenate((2 * x[0] - x[edge:0:-1], x, 2 * x[-1] - x[-2 : -(edge + 2) : -1]))
    zi = sosfilt_zi(sos)
    y, _ = sosfilt(sos, ext, zi * ext[0])
    y, _ = sosfilt(sos, y[::-1], zi * y[-1])
    out: np.ndarray = y[::-1][edge:-edge]
    return out


def _all_pole(w: np.ndarray, a1: float, a2: float) -> np.ndarray:
    """``y[n] = w[n] - a1 y[n-1] - a2 y[n-2]`` from rest, exactly (to rounding), with
    no loop over samples.

    Blocks of L = ``_BLOCK`` samples: a block's response to its own input is the
    convolution with the impulse response g[0..L-1] (one matrix product for all blocks,
    with the Toeplitz matrix of g); the two outputs before it add the homogeneous
    response to that history. Only a block's last two outputs carry over: the state
    s_j = D_j + M s_{j-1} (D_j: the block's end from rest), a 2×2 linear recurrence over
    the blocks, solved the same way over super-blocks of ``_SUPER`` blocks (powers of M
    in place of g), and only the super-blocks' last states in a Python loop: a one-hour
    log at 1 kHz is ~7000 iterations of a few float operations. Nothing is truncated.

    The state is (y, y - y_prev) rather than (y, y_prev): for poles near z = 1 the two
    last outputs are nearly equal, and powers of M in the second form cancel in all
    but their last digits (1e-8 off where scipy is 1e-10 off a long-double reference,
    on a 0.1 Hz high-pass at 1 kHz; 3e-12 in this form). M and the responses to the
    unit states come from running the recursion itself over one block.

    (Folding the FIR part into the same product, with the section's impulse response,
    was slower here and lost digits on a high-pass of a signal with an offset.)"""
    n_b, n_s = _BLOCK, _SUPER
    n = w.size
    supers = -(-n // (n_b * n_s))
    blocks = supers * n_s
    k = _kernel(a1, a2)
    # a row a block: its inputs, then the state of the block before it (filled below)
    rows = np.empty((blocks, n_b + 2))
    full = n // n_b
    rows[:full, :n_b] = w[: full * n_b].reshape(full, n_b)
    rows[full:, :n_b] = 0.0
    if n > full * n_b:
        rows[full, : n - full * n_b] = w[full * n_b :]
    rows[0, n_b:] = 0.0  # the first block starts from rest
    end2 = rows[:, :n_b] @ k.last_two  # (y[L-2], y[L-1]) of each block from rest
    ends = np.empty((blocks, 2))  # as the state (y, y - y_prev)
    ends[:, 0] = end2[:, 1]
    np.subtract(end2[:, 1], end2[:, 0], out=ends[:, 1])
    zero_state = _product(ends.reshape(supers, 2 * n_s), k.powers)  # block-end states
    (m00, m01), (m10, m11) = k.jump
    s0 = s1 = 0.0
    carry = [(s0, s1)]  # each super-block's start: the end of the one before it
    for e0, e1 in zero_state[:-1, -2:].tolist():
        s0, s1 = e0 + m00 * s0 + m01 * s1, e1 + m10 * s0 + m11 * s1
        carry.append((s0, s1))
    states = (zero_state + np.array(carry) @ k.from_carry).reshape(blocks, 2)
    rows[1:, n_b:] = states[:-1]
    y = _product(rows, k.block_response)
    out: np.ndarray = y.reshape(-1)[:n]
    return out


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` in row groups of fewer than 2**18 multiply-adds each: below that OpenBLAS
    computes a product on the calling thread. Above it, with its default of a thread a
    core, these small products waited on a busy core: 127 ms for the chattering stage's
    cascade on 30 s at 1 kHz, against 5.5 ms on one thread."""
    rows = max(1, (1 << 18) // (b.shape[0] * b.shape[1]) - 1)
    if a.shape[0] <= rows:
        small: np.ndarray = a @ b
        return small
    out = np.empty((a.shape[0], b.shape[1]))
    for i in range(0, a.shape[0], rows):
        np.matmul(a[i : i + rows], b, out=out[i : i + rows])
    return out


class _Kernel:
    """What :func:`_all_pole` needs of one (a1, a2), computed once."""

    def __init__(self, a1: float, a2: float) -> None:
        n_b, n_s = _BLOCK, _SUPER

        def run(y1: float, y2: float, x0: float) -> np.ndarray:
            # the recursion itself over one block, from (y[-1], y[-2]) and the input x0·δ
            out = []
            for i in range(n_b):
                y1, y2 = (x0 if i == 0 else 0.0) - a1 * y1 - a2 * y2, y1
                out.append(y1)
            return np.array(out)

        g = run(0.0, 0.0, 1.0)
        lag = np.arange(n_b)[None, :] - np.arange(n_b)[:, None]
        self.toeplitz = np.where(lag >= 0, g[np.clip(lag, 0, None)], 0.0)
        # responses to the unit states (y, y - y_prev) = (1, 0) and (0, 1)
        self.from_state = np.vstack((run(1.0, 1.0, 0.0), run(0.0, -1.0, 0.0)))
        r = self.from_state
        self.last_two = self.toeplitz[:, -2:].copy()
        self.block_response = np.vstack((self.toeplitz, self.from_state))
        m = np.array([[r[0, -1], r[1, -1]], [r[0, -1] - r[0, -2], r[1, -1] - r[1, -2]]])
        power = [np.eye(2)]
        for _ in range(n_s):
            power.append(m @ power[-1])
        self.powers = np.zeros((2 * n_s, 2 * n_s))
        for i in range(n_s):
            for j in range(i, n_s):
                self.powers[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = power[j - i].T
        self.from_carry = np.hstack([power[i + 1].T for i in range(n_s)])
        big = power[n_s]
        self.jump = (
            (float(big[0, 0]), float(big[0, 1])),
            (float(big[1, 0]), float(big[1, 1])),
        )


@functools.lru_cache(maxsize=512)
def _kernel(a1: float, a2: float) -> _Kernel:
    return _Kernel(a1, a2)
