"""The points of a sweep: ``--grid``, ``--random`` and ``--seeds`` turned into overrides.

``--grid KEY[,KEY...]=SPEC``: SPEC is a list (``1,2,5``; any TOML value, a bare word is
a string: ``backlash,pure``), a range with a count (``1:30:59``: 59 values from 1 to 30,
ends included) or a log range (``0.05:0.4:8:log``: 8 values in geometric progression).
Keys joined by a comma take the same value (``plant.delay_up_s,plant.delay_down_s=0.1,0.2``
sweeps a constant delay). The grid is the Cartesian product of every ``--grid``.

``--random KEY[,KEY...]=LOW:HIGH`` with ``--samples N``: N Latin-hypercube samples
(``scipy.stats.qmc.LatinHypercube``, seeded with the plan's seed, so the same command
draws the same values), one dimension per ``--random``; every grid point is crossed with
every sample. ``--seeds N`` crosses everything with the seeds ``seed, seed+1, ...`` (the
plan's seed after ``--set``).

A value reaches the plan as ``--set KEY=VALUE`` text: a number as ``repr(float)``,
which TOML reads back to the same float, so a point's plan is the same bit for bit on
every worker.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

from trials.errors import TrialError

__all__ = [
    "MAX_POINTS",
    "Axis",
    "GridError",
    "PointKey",
    "Sweep",
    "check_size",
    "parse_grid",
    "parse_random",
]

#: A sweep larger than this needs ``--yes`` (a typo in a count costs days otherwise).
MAX_POINTS: Final = 1_000_000


class GridError(TrialError, ValueError):
    """A ``--grid`` / ``--random`` / ``--samples`` / ``--seeds`` that is not one."""


@dataclass(frozen=True)
class Axis:
    """One ``--grid`` or ``--random``: its keys (moving together) and its values."""

    keys: tuple[str, ...]
    values: tuple[Any, ...]  # for --random: empty (drawn later)
    low: float = math.nan
    high: float = math.nan


def _split_keys(option: str, item: str) -> tuple[tuple[str, ...], str]:
    keys_text, sep, spec = item.partition("=")
    keys = tuple(k.strip() for k in keys_text.split(","))
    if not sep or not all(keys):
        raise GridError(f"{option} {item!r}: expected KEY=SPEC, e.g. controller.E=1:30:59")
    for key in keys:
        if key == "seed":
            raise GridError(f"{option} {item!r}: sweep the seed with --seeds N")
        if len(key.split(".")) > 2:
            raise GridError(f"{option} {key}: keys have at most one dot (table.key)")
    if len(set(keys)) != len(keys):
        raise GridError(f"{option} {item!r}: a key twice")
    return keys, spec.strip()


def _number(option: str, item: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise GridError(f"{option} {item!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise GridError(f"{option} {item!r}: {text!r} is not finite")
    return value


def _list_value(text: str) -> Any:
    import tomllib

    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string, as --set takes it
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


def _range(item: str, spec: str) -> tuple[float, ...]:
    parts = spec.split(":")
    log = parts[-1] == "log"
    if log:
        parts = parts[:-1]
    if len(parts) != 3:
        raise GridError(
            f"--grid {item!r}: a range is LOW:HIGH:COUNT or LOW:HIGH:COUNT:log (1:30:59)"
        )
    low, high = _number("--grid", item, parts[0]), _number("--grid", item, parts[1])
    try:
        count = int(parts[2])
    except ValueError:
        raise GridError(f"--grid {item!r}: the count {parts[2]!r} is not an integer") from None
    if count < 1:
        raise GridError(f"--grid {item!r}: an empty range (count {count})")
    if count == 1 and low != high:
        raise GridError(f"--grid {item!r}: one value from {low:g} to {high:g}: give COUNT >= 2")
    if log and (low <= 0 or high <= 0):
        raise GridError(f"--grid {item!r}: a log range needs LOW and HIGH above 0")
    import numpy as np

    values = np.geomspace(low, high, count) if log else np.linspace(low, high, count)
    return tuple(float(v) for v in values)


def parse_grid(item: str) -> Axis:
    """One ``--grid KEY[,KEY...]=SPEC`` (module docstring); :class:`GridError` if bad."""
    keys, spec = _split_keys("--grid", item)
    if not spec:
        raise GridError(f"--grid {item!r}: no values")
    if ":" in spec:
        return Axis(keys, _range(item, spec))
    texts = [t.strip() for t in spec.split(",")]
    if not all(texts):
        raise GridError(f"--grid {item!r}: an empty value in the list")
    return Axis(keys, tuple(_list_value(t) for t in texts))


def parse_random(item: str) -> Axis:
    """One ``--random KEY[,KEY...]=LOW:HIGH``; :class:`GridError` if bad."""
    keys, spec = _split_keys("--random", item)
    parts = spec.split(":")
    if len(parts) != 2:
        raise GridError(f"--random {item!r}: expected LOW:HIGH, e.g. plant.c0_v=0.8:1.2")
    low, high = (_number("--random", item, p) for p in parts)
    if not low < high:
        raise GridError(f"--random {item!r}: an empty range (LOW must be below HIGH)")
    return Axis(keys, (), low, high)


class PointKey(NamedTuple):
    """One point, as it goes to a worker (small and picklable): ``point`` is its key in
    the store (blake2b of the base plan, its overrides and its seed), ``plan_text`` the
    plan with the sweep's ``--set`` applied, ``overrides`` the point's own ``--set``
    texts, ``values`` its value per swept key (the store's columns)."""

    point: str
    plan_name: str
    plan_text: str
    overrides: tuple[str, ...]
    values: tuple[tuple[str, Any], ...]
    seed: int


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    return str(value).lower() if isinstance(value, bool) else str(value)


@dataclass(frozen=True)
class Sweep:
    """Every point of a sweep of the plan ``plan_text`` (``plan_name``, seed ``seed``)."""

    plan_name: str
    plan_text: str
    seed: int
    grid: tuple[Axis, ...]
    random: tuple[Axis, ...] = ()
    samples: int = 0
    seeds: int = 1

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise GridError(f"--seeds {self.seeds}: must be at least 1")
        if self.random and self.samples < 1:
            raise GridError("--random needs --samples N (N >= 1)")
        if self.samples and not self.random:
            raise GridError("--samples needs --random KEY=LOW:HIGH")
        seen: set[str] = set()
        for axis in (*self.grid, *self.random):
            for key in axis.keys:
                if key in seen:
                    raise GridError(f"{key}: swept twice")
                seen.add(key)

    @property
    def keys(self) -> tuple[str, ...]:
        """Every swept key, in the order given (the store's columns)."""
        return tuple(k for axis in (*self.grid, *self.random) for k in axis.keys)

    def size(self) -> int:
        """The number of points (without making them)."""
        n = math.prod(len(a.values) for a in self.grid)
        return n * (self.samples if self.random else 1) * self.seeds

    def _samples(self) -> list[tuple[float, ...]]:
        if not self.random:
            return [()]
        from scipy.stats import qmc

        unit = qmc.LatinHypercube(d=len(self.random), seed=self.seed).random(self.samples)
        lows = [a.low for a in self.random]
        highs = [a.high for a in self.random]
        scaled = qmc.scale(unit, lows, highs)
        return [tuple(float(v) for v in row) for row in scaled]

    def points(self) -> Iterator[PointKey]:
        """Every point: the grid's product (first axis slowest), crossed with the
        samples, crossed with the seeds."""
        samples = self._samples()
        base = hashlib.blake2b(self.plan_text.encode(), digest_size=16).hexdigest()
        for combo in itertools.product(*(a.values for a in self.grid)):
            for sample in samples:
                values: list[tuple[str, Any]] = []
                for axis, value in zip(self.grid, combo, strict=True):
                    values.extend((k, value) for k in axis.keys)
                for axis, value in zip(self.random, sample, strict=True):
                    values.extend((k, value) for k in axis.keys)
                overrides = tuple(f"{k}={_text(v)}" for k, v in values)
                for i in range(self.seeds):
                    seed = self.seed + i
                    ident = json.dumps([base, sorted(overrides), seed])
                    point = hashlib.blake2b(ident.encode(), digest_size=16).hexdigest()
                    yield PointKey(
                        point, self.plan_name, self.plan_text, overrides, tuple(values), seed
                    )

    def column_types(self) -> list[tuple[str, str]]:
        """Each swept key's column type: ``double`` when every value is a number, else
        ``string``."""
        out: list[tuple[str, str]] = []
        for axis in self.grid:
            numeric = all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in axis.values
            )
            out.extend((k, "double" if numeric else "string") for k in axis.keys)
        out.extend((k, "double") for axis in self.random for k in axis.keys)
        return out


def check_size(sweep: Sweep, *, yes: bool) -> int:
    """The sweep's size; :class:`GridError` when it is over :data:`MAX_POINTS` without
    ``yes``."""
    n = sweep.size()
    if n > MAX_POINTS and not yes:
        raise GridError(
            f"the sweep has {n:,} points, over {MAX_POINTS:,}: give --yes to run it anyway"
        )
    return n
