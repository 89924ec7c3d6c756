"""trial: what a trial is (log contract, plans, errors), the bottom layer that
``recorder`` and ``pipeline`` stand on. Above both sit ``trials.campaign`` and
``trials.demo``, and on top the ``trial`` CLI, ``trials.cli`` (tests/test_layers.py)."""

from __future__ import annotations

from trials._version import __version__

__all__ = ["__version__"]
