"""``python -m trials`` and the ``trial`` console script run the ``trial`` CLI.

The console script names :func:`main` here, not ``trials.cli.main``: a process that
``multiprocessing`` spawns (a batch's or a sweep's worker) runs the parent's main script
again, whose first line imports the module it names. Importing the CLI there (typer,
rich, every command's module) cost each worker half a second of CPU before its first
log; this module imports nothing until :func:`main` runs.
"""

from __future__ import annotations


def main() -> None:
    """Run the ``trial`` CLI (``trials.cli.main``)."""
    from trials.cli import main as run

    run()


if __name__ == "__main__":
    main()
