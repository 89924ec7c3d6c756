"""trial: what a trial is (log contract, plans, errors), the bottom layer that
``recorder`` and ``pipeline`` stand on. Above both sit ``trials.campaign`` and
``trials.demo``, and on top the ``trial`` CLI, ``trials.cli`` (tests/test_layers.py)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("trial")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
