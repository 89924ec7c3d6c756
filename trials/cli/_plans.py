"""Plans as the CLI finds them: a bundled name, a TOML file, or the plan a log carries.

Every log recorded from a plan attaches the effective plan's TOML (docs/log-format.md),
so ``trial record --plan run.mcap`` runs that trial again and ``trial plans run.mcap``
shows what it was.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

from trials.contract import PLAN_ATTACHMENT_MEDIA_TYPE
from trials.controllers import CONTROLLER_KEYS
from trials.errors import PlanError
from trials.plans import Plan, bundled_plan_names, load_plan, plan_from_text, set_keys

__all__ = ["complete_plan", "describe_plan", "resolve_plan"]

#: The first bytes of every MCAP file (the spec's magic).
_MCAP_MAGIC: Final = b"\x89MCAP"


def _is_log(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC
    except OSError:  # not a readable file: the plan loader says why, if it is meant as one
        return False


def _attached_plan(path: Path) -> tuple[str, str]:
    """(attachment name, TOML text) of the plan ``path`` carries."""
    from pipeline.loader import attachments

    plans = [(n, d) for n, media, d in attachments(path) if media == PLAN_ATTACHMENT_MEDIA_TYPE]
    if not plans:
        raise PlanError(
            f"{path}: carries no plan (a recording of the rig, not of a plan); "
            "give --plan NAME or a TOML file"
        )
    name, data = plans[0]
    try:
        return name, data.decode("utf-8")
    except UnicodeDecodeError:
        raise PlanError(f"{path}: its plan {name} is not UTF-8 text") from None


def resolve_plan(name_or_path: str, overrides: list[str] | tuple[str, ...] = ()) -> Plan:
    """A bundled plan by name, a TOML file, or a log's attached plan, with ``--set``
    overrides applied. Raises :class:`PlanError` (or ``LogFormatError`` for a damaged
    log) with one clear line."""
    path = Path(name_or_path)
    if _is_log(path):
        name, text = _attached_plan(path)
        return plan_from_text(text, origin=f"{path} ({name})", overrides=overrides)
    return load_plan(name_or_path, overrides)


def describe_plan(plan: Plan) -> str:
    """What ``trial plans NAME`` prints: the plan's TOML, then the keys ``--set`` takes
    as TOML comments, so that the whole output is still a plan file."""
    kind = f"{plan.plant_model} plant, {plan.controller_kind} controller"
    lines = [f"# {plan.name}: {plan.duration_s:g} s, {kind}", plan.to_toml().rstrip("\n"), ""]
    lines.append(f"# --set KEY=VALUE takes these keys (trial record --plan {plan.name} --set ...):")
    for key, value, default in set_keys(plan):
        lines.append(f"#   {key}={value}" + ("  (default)" if default else ""))
    unset = [k for k in CONTROLLER_KEYS[plan.controller_kind] if k not in plan.controller]
    if unset:  # the SMC's design model: no value of its own, the plant's by default
        lines.append(
            "# and, the plant's own value unless set (the SMC's design model): "
            + ", ".join(f"controller.{k}" for k in unset)
        )
    return "\n".join(lines)


def complete_plan(incomplete: str) -> list[str]:
    """Shell completion of ``--plan``: the bundled names (the shell completes files)."""
    return [name for name in bundled_plan_names() if name.startswith(incomplete)]
