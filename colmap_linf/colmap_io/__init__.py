"""The pycolmap adapter: the only place that talks to pycolmap."""

from .adapter import (
    apply_solution,
    check_output_path,
    detect_format,
    pixel_errors,
    read_reconstruction,
    scene_from_reconstruction,
    write_reconstruction,
)


def load_native() -> None:
    """Import pycolmap now: glog installs its own SIGTERM handler on import, ours must come after it."""
    from .adapter import _pycolmap

    _pycolmap()


__all__ = [
    "load_native",
    "apply_solution",
    "check_output_path",
    "detect_format",
    "pixel_errors",
    "read_reconstruction",
    "scene_from_reconstruction",
    "write_reconstruction",
]
