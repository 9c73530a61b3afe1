"""``python -m rlihf_cli`` runs the command line."""

from rlihf_cli.cli import main

main()
