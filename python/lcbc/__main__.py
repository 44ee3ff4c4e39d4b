"""``python -m lcbc``: the ``lcbc`` console script (:func:`lcbc.cli.main`)."""

from .cli import main

main()
