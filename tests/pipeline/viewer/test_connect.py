"""A viewer URL where nothing listens fails at once with one line, not at exit.

The error is raised by the constructor itself, before any data is sent, which is what
"at once" means here (at exit it would come from the final flush); no wall-clock bound.
"""

from __future__ import annotations

import pytest

from pipeline.viewer import LiveSink
from tests.support.processes import free_port
from trials.errors import TrialError


def test_connect_to_a_dead_viewer_fails_fast() -> None:
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    with pytest.raises(TrialError, match="no Rerun viewer answers"):
        LiveSink(metadata={}, connect=url)
