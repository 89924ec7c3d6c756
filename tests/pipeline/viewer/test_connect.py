"""A viewer URL where nothing listens fails at once with one line, not at exit."""

from __future__ import annotations

import time

import pytest

from pipeline.viewer import LiveSink
from tests.support.processes import free_port
from trials.errors import TrialError


def test_connect_to_a_dead_viewer_fails_fast() -> None:
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    start = time.monotonic()
    with pytest.raises(TrialError, match="no Rerun viewer answers"):
        LiveSink(metadata={}, connect=url)
    assert time.monotonic() - start < 10.0
