"""Trial plans: what to run, read from TOML (bundled plans are package data).

A plan is a TOML document::

    name = "paper-fig2"
    description = "..."
    duration_s = 45.0
    seed = 1
    sample_rate_hz = 1000.0

    [plant]             # model = "full" | "reduced"; other keys override simulator
    model = "full"      # parameters by name (validated by the simulator)

    [controller]        # kind = "smc" | "pid" | "open_loop", then that kind's gains
    kind = "smc"
    E = 7.0

    [setpoint]          # piecewise constant, [time_s, pressure_bar], first at 0
    schedule = [[0.0, 2.0], [15.0, 3.0], [30.0, 2.0]]

    [nozzles]           # piecewise constant, [time_s, open_mask]
    sections = 7
    schedule = [[0.0, 127]]
    shut = 0            # optional: the last N sections shut for the whole trial

    [pump]              # linear interpolation, [time_s, shaft_rpm]
    schedule = [[0.0, 690.0]]
    rpm = 690.0         # optional: a constant shaft speed, replacing the schedule

    [noise]
    pressure_sd_bar = 0.005

``--set key=value`` overrides any key by its dotted path (``controller.E=30``); the value
is read as a TOML value (``setpoint.schedule=[[0,2],[5,3]]``), else as a string.

``pump.rpm`` and ``nozzles.shut`` exist so that a sweep can move the pump speed and the
sections shut as scalars (a schedule is not a sweepable number). ``nozzles.shut`` is
rounded to the nearest whole section, so that ``--random nozzles.shut=0.5:3.5`` draws
one, two and three sections equally often; it closes the highest-numbered sections in
every row of the schedule and must leave at least one open.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

from trials.controllers import (
    CONTROLLER_KEYS,
    CONTROLLERS,
    REQUIRED,
    ControllerGains,
    gains_table,
)
from trials.errors import PlanError

__all__ = [
    "CONTROLLER_KEYS",
    "RELIEF_PRESSURE_BAR",
    "Plan",
    "apply_overrides",
    "bundled_plan_names",
    "load_plan",
    "parse_plan",
    "plan_from_text",
    "set_keys",
]

#: The relief (check) valve of the paper's rig opens at 7 bar: no set point may exceed it.
RELIEF_PRESSURE_BAR: Final = 7.0

_TOP_KEYS: Final = {
    "name",
    "description",
    "duration_s",
    "seed",
    "sample_rate_hz",
    "plant",
    "controller",
    "setpoint",
    "nozzles",
    "pump",
    "noise",
}
_TABLE_KEYS: Final = {
    "setpoint": {"schedule"},
    "nozzles": {"sections", "schedule", "shut"},
    "pump": {"schedule", "rpm"},
    "noise": {"pressure_sd_bar", "seed_offset"},
}
_PLANT_MODELS: Final = ("full", "reduced")


@dataclass(frozen=True)
class Plan:
    """A validated trial plan. ``raw`` is the document it came from, after overrides."""

    name: str
    description: str
    duration_s: float
    seed: int
    sample_rate_hz: float
    plant_model: str
    plant_params: Mapping[str, Any]
    #: The ``[controller]`` table, typed (its class is the kind).
    gains: ControllerGains
    setpoint_schedule: tuple[tuple[float, float], ...]
    nozzle_sections: int
    nozzle_schedule: tuple[tuple[float, int], ...]
    pump_schedule: tuple[tuple[float, float], ...]
    pressure_noise_sd_bar: float
    raw: Mapping[str, Any]

    @property
    def controller_kind(self) -> str:
        """``controller.kind``: ``"smc"``, ``"pid"`` or ``"open_loop"``."""
        return self.gains.KIND

    @property
    def controller(self) -> Mapping[str, Any]:
        """The ``[controller]`` table with every default filled in, without ``kind``."""
        return gains_table(self.gains)

    @property
    def ticks(self) -> int:
        """Controller samples in the trial."""
        return round(self.duration_s * self.sample_rate_hz)

    def to_toml(self) -> str:
        """The plan as TOML text (the effective plan, attached to every log)."""
        return _dump_toml(self.raw)


def bundled_plan_names() -> list[str]:
    """Names of the plans shipped with the package, sorted."""
    root = resources.files("trials") / "plans"
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def _read_plan_text(name_or_path: str) -> tuple[str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise PlanError(f"{path}: cannot read plan ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise PlanError(f"{path}: not a plan: not UTF-8 text (a TOML file)") from None
    if name_or_path in bundled_plan_names():
        text = (resources.files("trials") / "plans" / f"{name_or_path}.toml").read_text("utf-8")
        return text, name_or_path
    names = ", ".join(bundled_plan_names())
    raise PlanError(f"unknown plan {name_or_path!r}: not a file, nor a bundled plan ({names})")


def load_plan(name_or_path: str, overrides: Sequence[str] = ()) -> Plan:
    """Read a bundled plan by name or a TOML file by path, then apply ``--set`` overrides.

    Raises :class:`PlanError` naming the file (and line, for malformed TOML) or the key.
    """
    text, origin = _read_plan_text(name_or_path)
    return plan_from_text(text, origin=origin, overrides=overrides)


def plan_from_text(text: str, *, origin: str, overrides: Sequence[str] = ()) -> Plan:
    """A plan from its TOML text (a file's, or the one a log carries), with overrides.

    Raises :class:`PlanError` naming ``origin`` (and the line, for malformed TOML).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{origin}: malformed TOML: {exc}") from None
    return parse_plan(apply_overrides(doc, overrides), origin=origin)


def set_keys(plan: Plan) -> list[tuple[str, str, bool]]:
    """Every key ``--set`` takes for ``plan``, as (dotted key, value as TOML, is a
    default): the plan's own keys in document order, then the controller's defaults it
    does not set."""
    out: list[tuple[str, str, bool]] = []
    for key, value in plan.raw.items():
        if isinstance(value, dict):
            out.extend((f"{key}.{k}", _toml_value(v), False) for k, v in value.items())
        else:
            out.append((key, _toml_value(value), False))
    given = plan.raw.get("controller", {})
    for key, value in plan.controller.items():
        if key not in given:
            out.append((f"controller.{key}", _toml_value(value), True))
    return out


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(doc: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``doc`` with each ``key=value`` (dotted key) applied."""
    out: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v) for k, v in doc.items()}
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise PlanError(f"--set {item!r}: expected key=value, e.g. controller.E=30")
        parts = key.split(".")
        if len(parts) > 2:
            raise PlanError(f"--set {key}: keys have at most one dot (table.key)")
        if parts[0] not in _TOP_KEYS:
            raise PlanError(f"--set {key}: unknown key; valid: {', '.join(sorted(_TOP_KEYS))}")
        if len(parts) == 1:
            out[key] = _parse_value(value)
        else:
            table = out.setdefault(parts[0], {})
            if not isinstance(table, dict):
                raise PlanError(f"--set {key}: {parts[0]} is not a table")
            table[parts[1]] = _parse_value(value)
    return out


#: Limits that catch typos before hours of work: the controller runs at 1 kHz in the
#: paper (10 kHz leaves room), and a field trial lasts hours, not days (an hour of log
#: is ~400 MB).
MAX_SAMPLE_RATE_HZ: Final = 10_000.0
MAX_DURATION_S: Final = 86_400.0
#: A plan's name names its output file (``runs/<name>-<stamp>.mcap``): a plain file name.
_NAME_RE: Final = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def _plan_name(origin: str, doc: Mapping[str, Any]) -> str:
    """The plan's ``name``, or the file's stem made into a plain name; an explicit name
    that is not one (``../x``, ``/tmp/x``, ``-x``, empty) is refused."""
    if "name" not in doc:
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(origin).stem).lstrip("._-")
        return stem or "plan"
    name = doc["name"]
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise PlanError(
            f"{origin}: name {name!r}: letters, digits, '.', '_' and '-', starting with a letter "
            "or digit (it names the output file)"
        )
    return name


def _number(where: str, value: Any, *, minimum: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise PlanError(f"{where}: must be finite, got {value!r}")
    if minimum is not None and (x < minimum or (strict and x == minimum)):
        op = ">" if strict else ">="
        raise PlanError(f"{where}: must be {op} {minimum:g}, got {value!r}")
    return x


def _schedule(where: str, value: Any, *, first_at_zero: bool = True) -> list[tuple[float, float]]:
    if not isinstance(value, list) or not value:
        raise PlanError(f"{where}: expected a non-empty list of [time_s, value] pairs")
    rows: list[tuple[float, float]] = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != 2:
            raise PlanError(f"{where}[{i}]: expected [time_s, value], got {row!r}")
        t = _number(f"{where}[{i}] time_s", row[0], minimum=0.0)
        rows.append((t, _number(f"{where}[{i}] value", row[1])))
    times = [t for t, _ in rows]
    if any(b <= a for a, b in itertools.pairwise(times)):
        raise PlanError(f"{where}: times must increase strictly")
    if first_at_zero and times[0] != 0.0:
        raise PlanError(f"{where}: the first entry must be at time 0")
    return rows


def _table(doc: Mapping[str, Any], name: str, origin: str) -> dict[str, Any]:
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise PlanError(f"{origin}: [{name}] must be a table")
    allowed = _TABLE_KEYS.get(name)
    if allowed is not None:
        unknown = set(table) - allowed
        if unknown:
            raise PlanError(
                f"{origin}: unknown key {name}.{sorted(unknown)[0]}; "
                f"valid: {', '.join(f'{name}.{k}' for k in sorted(allowed))}"
            )
    return dict(table)


def _controller(doc: Mapping[str, Any], origin: str) -> ControllerGains:
    table = _table(doc, "controller", origin)
    kind = table.pop("kind", "smc")
    if kind not in CONTROLLERS:
        raise PlanError(f"{origin}: controller.kind {kind!r}; valid: {', '.join(CONTROLLERS)}")
    spec = CONTROLLER_KEYS[kind]
    unknown = set(table) - set(spec)
    if unknown:
        valid = ", ".join(f"controller.{k}" for k in ["kind", *spec])
        raise PlanError(
            f"{origin}: controller.{sorted(unknown)[0]} is not a key of a {kind} controller; "
            f"valid: {valid}"
        )
    # the types here; the ranges are the gains class's own (its __post_init__)
    values: dict[str, Any] = {}
    for key, default in spec.items():
        where = f"{origin}: controller.{key}"
        if key not in table:
            if default is REQUIRED:
                raise PlanError(f"{origin}: controller.{key} is required for a {kind} controller")
        elif isinstance(default, str):
            if not isinstance(table[key], str):
                raise PlanError(f"{where}: expected a string, got {table[key]!r}")
            values[key] = table[key]
        elif key == "voltage_schedule":
            values[key] = tuple(_schedule(where, table[key]))
        else:
            values[key] = _number(where, table[key])
    try:
        return CONTROLLERS[kind](**values)
    except PlanError as exc:
        raise PlanError(f"{origin}: {exc}") from None


def parse_plan(doc: Mapping[str, Any], *, origin: str = "plan") -> Plan:
    """Validate a plan document. Raises :class:`PlanError` with ``origin`` and the key."""
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise PlanError(
            f"{origin}: unknown key {sorted(unknown)[0]!r}; valid: {', '.join(sorted(_TOP_KEYS))}"
        )
    name = _plan_name(origin, doc)
    duration_s = _number(f"{origin}: duration_s", doc.get("duration_s"), minimum=0.0, strict=True)
    seed_value = doc.get("seed", 0)
    if isinstance(seed_value, bool) or not isinstance(seed_value, int) or seed_value < 0:
        raise PlanError(f"{origin}: seed: expected a non-negative integer, got {seed_value!r}")
    rate = _number(
        f"{origin}: sample_rate_hz", doc.get("sample_rate_hz", 1000.0), minimum=0.0, strict=True
    )
    if rate > MAX_SAMPLE_RATE_HZ:
        raise PlanError(f"{origin}: sample_rate_hz {rate:g}: at most {MAX_SAMPLE_RATE_HZ:g} Hz")
    if duration_s > MAX_DURATION_S:
        raise PlanError(
            f"{origin}: duration_s {duration_s:g}: at most {MAX_DURATION_S:g} s (a day) a recording"
        )
    if round(duration_s * rate) < 1:
        raise PlanError(
            f"{origin}: duration_s {duration_s:g}: shorter than one sample at {rate:g} Hz"
        )

    plant = _table(doc, "plant", origin)
    model = plant.pop("model", "full")
    if model not in _PLANT_MODELS:
        raise PlanError(f"{origin}: plant.model {model!r}; valid: {', '.join(_PLANT_MODELS)}")

    gains = _controller(doc, origin)

    sp = _table(doc, "setpoint", origin)
    setpoints = _schedule(f"{origin}: setpoint.schedule", sp.get("schedule", [[0.0, 2.0]]))
    for t, p in setpoints:
        if not 0.0 <= p < RELIEF_PRESSURE_BAR:
            raise PlanError(
                f"{origin}: setpoint.schedule: {p:g} bar at {t:g} s is outside "
                f"[0, {RELIEF_PRESSURE_BAR:g}) bar (the relief valve opens at "
                f"{RELIEF_PRESSURE_BAR:g} bar)"
            )

    nz = _table(doc, "nozzles", origin)
    sections_f = _number(f"{origin}: nozzles.sections", nz.get("sections", 7), minimum=1.0)
    if sections_f != int(sections_f) or sections_f > 32:
        raise PlanError(f"{origin}: nozzles.sections: expected an integer 1..32")
    sections = int(sections_f)
    full_mask = (1 << sections) - 1
    nozzle_rows = _schedule(f"{origin}: nozzles.schedule", nz.get("schedule", [[0.0, full_mask]]))
    nozzle_schedule: list[tuple[float, int]] = []
    for t, m in nozzle_rows:
        if m != int(m) or not 0 <= int(m) <= full_mask:
            raise PlanError(
                f"{origin}: nozzles.schedule: mask {m:g} at {t:g} s is not an integer "
                f"0..{full_mask} for {sections} sections"
            )
        nozzle_schedule.append((t, int(m)))
    if "shut" in nz:
        nozzle_schedule = _shut(origin, nz["shut"], sections, nozzle_schedule)

    pump = _table(doc, "pump", origin)
    pump_rows = _schedule(f"{origin}: pump.schedule", pump.get("schedule", [[0.0, 690.0]]))
    if "rpm" in pump:
        pump_rows = [(0.0, _number(f"{origin}: pump.rpm", pump["rpm"], minimum=0.0, strict=True))]
    for t, rpm in pump_rows:
        if rpm <= 0.0:
            raise PlanError(f"{origin}: pump.schedule: {rpm:g} rpm at {t:g} s must be > 0")

    noise = _table(doc, "noise", origin)
    sd = _number(f"{origin}: noise.pressure_sd_bar", noise.get("pressure_sd_bar", 0.0), minimum=0.0)

    return Plan(
        name=name,
        description=str(doc.get("description", "")),
        duration_s=duration_s,
        seed=seed_value,
        sample_rate_hz=rate,
        plant_model=model,
        plant_params=plant,
        gains=gains,
        setpoint_schedule=tuple(setpoints),
        nozzle_sections=sections,
        nozzle_schedule=tuple(nozzle_schedule),
        pump_schedule=tuple(pump_rows),
        pressure_noise_sd_bar=sd,
        raw=dict(doc),
    )


def _shut(
    origin: str, value: Any, sections: int, schedule: list[tuple[float, int]]
) -> list[tuple[float, int]]:
    """``schedule`` with the last ``nozzles.shut`` sections closed in every row."""
    shut_f = _number(f"{origin}: nozzles.shut", value, minimum=0.0)
    # half up, not to even: 0.5:3.5 must split into three equal thirds
    shut = math.floor(shut_f + 0.5)
    if shut >= sections:
        raise PlanError(
            f"{origin}: nozzles.shut {shut_f:g}: {shut} of {sections} sections shut leaves "
            f"none open; at most {sections - 1}"
        )
    keep = (1 << (sections - shut)) - 1
    return [(t, m & keep) for t, m in schedule]


_BARE_KEY: Final = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_string(value: str) -> str:
    # TOML basic strings may not hold control characters other than tab: escape them all.
    out = value.replace("\\", "\\\\").replace('"', '\\"')
    out = "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c for c in out)
    return f'"{out}"'


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise PlanError(f"cannot write {value!r} as TOML")


def _dump_toml(doc: Mapping[str, Any]) -> str:
    lines = [
        f"{_toml_key(k)} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)
    ]
    for key, table in doc.items():
        if isinstance(table, dict):
            lines.append(f"\n[{_toml_key(key)}]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"
