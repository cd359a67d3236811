"""``python -m llha_cli``: the same as the ``llha`` command."""

from .cli import main

main()
