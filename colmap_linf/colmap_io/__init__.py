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

__all__ = [
    "apply_solution",
    "check_output_path",
    "detect_format",
    "pixel_errors",
    "read_reconstruction",
    "scene_from_reconstruction",
    "write_reconstruction",
]
