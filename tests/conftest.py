"""Fixtures that several test modules share. Helpers that make data are in tests/support/
(tests/README.md says which makes what); a fixture here only hands their product around.
Repository paths are constants in tests/support/paths.py, not fixtures: parametrize needs
them at collection."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support.simulated import record_short

if TYPE_CHECKING:
    from tests.support.chromium import Browser


@pytest.fixture(scope="session")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s simulated paper-fig2 recording (2 → 3 bar at 2 s), made once a session.
    Shared: read it, or copy it before changing it."""
    return record_short(tmp_path_factory.mktemp("short") / "paper-fig2-4s.mcap")


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    """A headless Chromium (a fresh profile) for the tests of one module; closed after."""
    from tests.support.chromium import Browser

    b = Browser(tmp_path_factory.mktemp("chromium-profile"))
    try:
        yield b
    finally:
        b.close()
