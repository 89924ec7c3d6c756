"""``python -m trials`` runs the ``trial`` CLI."""

from trials.cli import main

main()
