"""``python -m etswarm``: the command line, as the ``etswarm`` console script."""

from etswarm.app.entry import main

main()
