"""The logs a batch is given: every ``.mcap`` under some folders, and files named. Its
own module, light to import: the CLI finds the logs (and a bad path) before it imports
the store."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from trials.errors import TrialError

__all__ = ["find_logs"]


def find_logs(paths: Sequence[Path], *, skip: Path | None = None) -> list[Path]:
    """Every ``.mcap`` under the folders of ``paths`` (recursively) and every file named,
    each once, in path order. Raises :class:`TrialError` for a path that does not exist
    or when nothing is found."""
    found: dict[Path, None] = {}
    for path in paths:
        if path.is_dir():
            for p in sorted(path.rglob("*.mcap")):
                inside = skip is not None and p.resolve().is_relative_to(skip.resolve())
                if p.is_file() and not inside:
                    found[p.resolve()] = None
        elif path.exists():
            found[path.resolve()] = None
        else:
            raise TrialError(f"{path}: no such file or folder")
    if not found:
        raise TrialError(f"no .mcap logs under {', '.join(str(p) for p in paths)}")
    return sorted(found)
