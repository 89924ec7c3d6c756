"""Short simulated trial logs for the export and campaign tests: the project's own
simulator recorded through ``recorder.record``, as ``trial record`` does."""

from __future__ import annotations

from pathlib import Path

from recorder.record import record
from recorder.sim import SimSource
from trials.plans import load_plan


def simulate(
    path: Path, *, plan: str = "paper-fig2", duration_s: float = 4.0, **sets: object
) -> Path:
    """Record ``plan`` cut to ``duration_s`` (one step at 2 s) with ``--set`` overrides
    given as keywords with ``__`` for dots (``controller__E=5``)."""
    overrides = [f"duration_s={duration_s}", "setpoint.schedule=[[0.0, 2.0], [2.0, 3.0]]"]
    overrides += [f"{k.replace('__', '.')}={v}" for k, v in sets.items()]
    p = load_plan(plan, overrides)
    path.parent.mkdir(parents=True, exist_ok=True)
    record(SimSource(p), path, plan_text=p.to_toml())
    return path


def campaign(folder: Path) -> dict[str, Path]:
    """A small campaign: three simulated runs (two gains, two pump speeds; one in a
    subfolder) and the bad files a real campaign folder holds (empty, foreign,
    truncated), plus a file that is not a log (ignored: not ``.mcap``)."""
    logs = {
        "e7": simulate(folder / "e7.mcap"),
        "e5": simulate(folder / "e5.mcap", controller__E=5),
        "slow": simulate(folder / "day2" / "slow.mcap", pump__schedule="[[0.0, 500.0]]"),
    }
    (folder / "empty.mcap").write_bytes(b"")
    (folder / "foreign.mcap").write_bytes(b"PK\x03\x04 this is a zip, not a log")
    data = logs["e7"].read_bytes()
    (folder / "day2" / "cut.mcap").write_bytes(data[:200])
    (folder / "notes.txt").write_text("not a log\n")
    return {
        **logs,
        "empty": folder / "empty.mcap",
        "foreign": folder / "foreign.mcap",
        "cut": folder / "day2" / "cut.mcap",
    }
