"""PLY export of points with colours (binary little-endian, plain numpy)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

VERTEX = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: str | os.PathLike, points: np.ndarray, colors: np.ndarray | None = None,
              comment: str | None = None) -> Path:
    """Write (P, 3) points and (P, 3) uint8 colours (default grey) as a binary little-endian PLY."""
    points = np.asarray(points, float).reshape(-1, 3)
    if colors is None:
        colors = np.full((len(points), 3), 128, np.uint8)
    colors = np.asarray(colors).reshape(-1, 3)
    if len(colors) != len(points):
        raise ValueError(f"{len(points)} points but {len(colors)} colours")
    data = np.empty(len(points), VERTEX)
    data["x"], data["y"], data["z"] = points.T
    data["red"], data["green"], data["blue"] = np.clip(colors, 0, 255).astype(np.uint8).T
    header = ["ply", "format binary_little_endian 1.0"]
    if comment:
        header.append(f"comment {comment}")
    header += [f"element vertex {len(points)}", "property double x", "property double y", "property double z",
               "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(data.tobytes())
    os.replace(tmp, path)
    return path


def export_clean_ply(out_dir, before, after) -> dict:
    """kept.ply (the cleaned model's points) and removed.ply (deleted points, input positions).

    ``before``/``after`` are :class:`~colmap_linf.colmap_io.model_view.ModelView` records of
    the input and the cleaned model. Returns {name: (path, count)}.
    """
    out_dir = Path(out_dir)
    gone = ~np.isin(before.point_ids, after.point_ids)
    kept = write_ply(out_dir / "kept.ply", after.points, after.colors, "colmap-linf: points kept by clean")
    removed = write_ply(out_dir / "removed.ply", before.points[gone], before.colors[gone],
                        "colmap-linf: points removed by clean (input positions)")
    return {"kept": (str(kept), int(len(after.points))), "removed": (str(removed), int(gone.sum()))}
