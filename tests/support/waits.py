"""Waiting for a recording's progress on disk, for tests that signal or unplug it: a
condition with a generous overall timeout, never a fixed sleep."""

from __future__ import annotations

import time
from pathlib import Path

from pipeline.loader import load
from trials.errors import TrialError


def wait_for_ticks(path: Path, ticks: int, *, timeout_s: float = 60.0) -> int:
    """Until the (unfinished) log at ``path`` holds at least ``ticks`` state rows in its
    closed chunks; how many it holds. Raises ``TimeoutError`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            held = len(load(path).state)
        except (TrialError, OSError):  # not created yet, or no closed chunk yet
            held = 0
        if held >= ticks:
            return held
        time.sleep(0.1)
    raise TimeoutError(f"{path} did not reach {ticks} ticks within {timeout_s:g} s")
