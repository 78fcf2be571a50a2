"""``python -m app`` runs the command line (same as ``vitaceval``)."""

from app.cli import main

main()
