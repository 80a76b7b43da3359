"""Reproductions and parameter studies, each ``python -m studies.<name>`` (see the README)."""

import sys

if sys.argv[:1] == ["-m"]:  # being located by ``python -m studies.<name>``: Ctrl-C while loading ends quietly
    from planner.app.entry import install_early_handler

    install_early_handler()
