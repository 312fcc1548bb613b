"""``python -m jointvision``: the command line."""

from .cli import main

main()
