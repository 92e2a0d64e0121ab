"""``python -m arenaloc`` runs the command line."""

from .cli import main

main()
