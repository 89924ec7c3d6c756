"""How numbers are said in messages, checks and tables, the same way everywhere.

* a count with its noun in the right number: ``count(1, "step")`` is ``"1 step"``,
  ``count(2, "step")`` ``"2 steps"`` (never "1 steps");
* an amount that would print as zero at the digits shown is said as a bound:
  ``amount(1.5e-9, "mdeg", 2)`` is ``"below 0.01 mdeg"`` (never "0.00 mdeg" for a value
  that is not zero, which reads as an exact zero).
"""

from __future__ import annotations

__all__ = ["amount", "count"]


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` and ``noun``, plural unless ``n`` is 1 (``plural`` defaults to noun + "s")."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"


def amount(value: float, unit: str, digits: int) -> str:
    """``value`` with ``digits`` decimals and its ``unit``; a non-zero value that rounds to
    zero there is ``below 10^-digits`` (``-`` in front for a negative one, ``above −…``)."""
    sep = " " if unit else ""
    smallest = 10.0**-digits
    if value != 0 and abs(value) < smallest / 2:
        bound = f"{smallest:.{digits}f}{sep}{unit}"
        return f"below {bound}" if value > 0 else f"above −{bound}"
    return f"{value:.{digits}f}{sep}{unit}"
