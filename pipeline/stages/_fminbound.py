"""Brent's bounded scalar minimiser (fminbound): ``scipy.optimize.minimize_scalar(f,
bounds=(a, b), method="bounded", options={"xatol": xatol})``, without importing
scipy.optimize (which pulls in most of scipy: ~0.4 s of CPU a process).

Ported from scipy's ``scipy/optimize/_optimize.py`` (``_minimize_scalar_bounded``, scipy
1.17), itself after Forsythe, Malcolm & Moler, "Computer Methods for Mathematical
Computations" (1977), and Brent (1973). scipy is Copyright (c) 2001-2002 Enthought,
Inc. and 2003-2024 the SciPy Developers, under the BSD 3-clause licence
(https://github.com/scipy/scipy/blob/main/LICENSE.txt): redistribution with the
copyright notice, the conditions and the disclaimer, which that file holds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

__all__ = ["BoundedMinimum", "minimize_bounded"]


class BoundedMinimum(NamedTuple):
    """The fields of scipy's ``OptimizeResult`` that the stages read."""

    x: float
    fun: float
    nfev: int
    #: False when ``maxiter`` evaluations were reached (status 1) or a value was NaN (2)
    success: bool


def minimize_bounded(
    func: Callable[[float], float],
    bounds: tuple[float, float],
    *,
    xatol: float = 1e-5,
    maxiter: int = 500,
) -> BoundedMinimum:
    """The minimum of ``func`` on ``[a, b]``: the same iterates, the same ``xatol``
    (absolute tolerance on x; the stopping test adds sqrt(2.2e-16)·|x|) and the same
    ``maxiter`` (function evaluations, the first one included) as scipy's bounded
    method, and its ``success``. Raises ValueError for bounds that are not finite or
    not ordered."""
    x1, x2 = bounds
    if not (math.isfinite(x1) and math.isfinite(x2)):
        raise ValueError("Optimization bounds must be finite scalars.")
    if x1 > x2:
        raise ValueError("The lower bound exceeds the upper bound.")
    flag = 0
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = x1, x2
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    x = xf
    fx = float(func(x))
    num = 1
    fu = math.inf
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # try a parabola through the three best points
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and q * (a - xf) < p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (_sign(xm - xf) + ((xm - xf) == 0))
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (b - xf)
            rat = golden_mean * e
        x = xf + (_sign(rat) + (rat == 0)) * max(abs(rat), tol1)
        fu = float(func(x))
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:  # noqa: SIM109 (`in` is True for NaN)
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            flag = 1
            break
    if math.isnan(xf) or math.isnan(fx) or math.isnan(fu):
        flag = 2
    return BoundedMinimum(x=xf, fun=fx, nfev=num, success=flag == 0)


def _sign(v: float) -> float:
    """``np.sign`` of a float (0 for 0; NaN stays NaN)."""
    if math.isnan(v) or v == 0:
        return v
    return math.copysign(1.0, v)
