"""``python -m colmap_linf.cli``: the ``colmap-linf`` command."""

from . import main

main()
