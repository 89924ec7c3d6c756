"""The ``trial`` command line. Each area registers its subcommands from its own module.

This package is the only place that imports both ``recorder`` and ``pipeline``.
"""

from __future__ import annotations

import importlib

import typer

__all__ = ["app", "main"]

app = typer.Typer(
    name="trial",
    help="Record, analyse, view and replay field trials of a sprayer's pressure control.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

#: Modules that each define ``register(app)``; order is the order in ``--help``.
_COMMAND_MODULES = (
    "trials._cli_record",  # record, plans, demo
    "trials._cli_analyse",  # analyse, compare, info
    "trials._cli_view",  # view, replay
    "trials._cli_can",  # emulate (and the CAN options of record/replay)
    "trials._cli_regress",  # regress
)

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main() -> None:
    """Console-script entry point. Ctrl-C before a command has taken over exits 130."""
    try:
        app()
    except KeyboardInterrupt:
        raise SystemExit(130) from None
