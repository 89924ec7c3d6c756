"""The software's version: one place, read by the build (``[tool.hatch.version]``) and
by ``trials.__version__``. A literal, not ``importlib.metadata``: looking the installed
distribution up costs every process 0.1 s (a CLI start, each batch worker)."""

__version__ = "0.1.0"
