"""Structural check of COLMAP binary files before pycolmap reads them.

pycolmap trusts the length fields of ``images.bin`` and ``points3D.bin``: a
truncated or garbled file can make it allocate gigabytes or loop for minutes
before failing. This walk reads only the record headers and checks that every
declared length fits the file and that the file ends where the last record
does. It is a loop per image and per 3D point (not per observation), and never
allocates more than the file.
"""

from __future__ import annotations

import struct
from pathlib import Path

from ..errors import InputError


def _fail(path: Path, what: str) -> InputError:
    return InputError(f"cannot read {str(path)!r}: {what} (truncated or garbled file)")


def check_images_bin(path: Path) -> int:
    data = Path(path).read_bytes()
    n = len(data)
    if n < 8:
        raise _fail(path, "shorter than its header")
    (count,) = struct.unpack_from("<Q", data, 0)
    if count * 73 > n:  # each image needs at least 4+32+24+4+1+8 bytes
        raise _fail(path, f"declares {count} images")
    off = 8
    for _ in range(count):
        off += 64
        end = data.find(b"\x00", off)
        if end < 0 or end + 9 > n:
            raise _fail(path, "an image record runs past the end")
        off = end + 1
        (num_points2D,) = struct.unpack_from("<Q", data, off)
        off += 8 + 24 * num_points2D
        if off > n:
            raise _fail(path, "an image's 2D points run past the end")
    if off != n:
        raise _fail(path, f"{n - off} bytes after the last image")
    return count


def check_points3D_bin(path: Path) -> int:
    data = Path(path).read_bytes()
    n = len(data)
    if n < 8:
        raise _fail(path, "shorter than its header")
    (count,) = struct.unpack_from("<Q", data, 0)
    if count * 51 > n:  # each point needs at least 8+24+3+8+8 bytes
        raise _fail(path, f"declares {count} points")
    off = 8
    unpack = struct.Struct("<Q").unpack_from
    for _ in range(count):
        if off + 51 > n:
            raise _fail(path, "a point record runs past the end")
        (length,) = unpack(data, off + 43)
        off += 51 + 8 * length
        if off > n:
            raise _fail(path, "a track runs past the end")
    if off != n:
        raise _fail(path, f"{n - off} bytes after the last point")
    return count


def check_binary_model(folder: Path) -> None:
    """Raise InputError if images.bin or points3D.bin is structurally broken."""
    folder = Path(folder)
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        if (folder / name).stat().st_size < 8:
            raise _fail(folder / name, "empty" if (folder / name).stat().st_size == 0 else "too short")
    check_images_bin(folder / "images.bin")
    check_points3D_bin(folder / "points3D.bin")
