"""A viewer URL where nothing listens fails at once with one line, not at exit."""

from __future__ import annotations

import socket
import time

import pytest

from pipeline.viewer import LiveSink
from trials.errors import TrialError


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_connect_to_a_dead_viewer_fails_fast() -> None:
    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    start = time.monotonic()
    with pytest.raises(TrialError, match="no Rerun viewer answers"):
        LiveSink(metadata={}, connect=url)
    assert time.monotonic() - start < 10.0
