"""The pycolmap module, imported on first use: the one ``import pycolmap`` of the package.

Importing pycolmap loads COLMAP's native library, which takes a while and
makes glog install its own SIGTERM handler; so nothing imports it at start-up
(``colmap-linf --help`` stays light, see ``tests/test_startup.py``) and every
module that needs it calls :func:`get_pycolmap`. :func:`load_native` is the
same import made on purpose, before the command line installs its signal
handlers (:func:`colmap_linf.interrupt.run_interruptible`), so that ours come
after glog's.
"""

from __future__ import annotations


def get_pycolmap():
    """The ``pycolmap`` module (imported the first time this is called)."""
    import pycolmap

    return pycolmap


def load_native() -> None:
    """Import pycolmap now: glog installs its own SIGTERM handler on import, ours must come after it."""
    get_pycolmap()
