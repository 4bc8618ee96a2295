"""Test beds for the distributed paths: models with several components, real models with injected outliers.

Used by the Dask tests and ``scripts/bench_partition.py``. Every function
returns a new reconstruction; the input is never modified.
"""

from __future__ import annotations

import numpy as np

from ..colmap_io import get_pycolmap
from .synthetic import choose_observations, perturb_observations


def split_into_components(rec, num_groups: int = 2):
    """A copy of ``rec`` whose frames fall into ``num_groups`` disconnected components.

    Frames (by id) are cut into contiguous groups; each 3D point keeps only
    its observations in one of the groups that see it most (ties: round
    robin by point id), so no point links two groups. Points left with one observation are
    deleted by pycolmap.
    """
    pycolmap = get_pycolmap()
    out = pycolmap.Reconstruction(rec)
    frame_ids = np.array(sorted(out.reg_frame_ids()), dtype=np.int64)
    group_of_frame = dict(zip(frame_ids.tolist(), (np.arange(len(frame_ids)) * num_groups // len(frame_ids)).tolist()))
    group_of_image = {int(i): group_of_frame[out.images[int(i)].frame_id] for i in out.reg_image_ids()}
    doomed = []
    for pid in sorted(out.point3D_ids()):  # one per point (a test-bed builder, not a cleaning path)
        elems = [(e.image_id, e.point2D_idx) for e in out.points3D[pid].track.elements]
        groups = np.array([group_of_image[i] for i, _ in elems])
        counts = np.bincount(groups, minlength=num_groups)
        best = np.nonzero(counts == counts.max())[0]
        keep = int(best[pid % len(best)])
        doomed.extend((pid, i, j) for (i, j), g in zip(elems, groups) if g != keep)
    for pid, image_id, p2d in doomed:
        if out.exists_point3D(pid):
            out.delete_observation(image_id, p2d)
    return out


def corrupt_observations(rec, outlier_ratio: float = 0.1, outlier_offset_px: float = 20.0, seed: int = 0):
    """A copy of ``rec`` with gross offsets on a fraction of its observations, and their (K, 2) list.

    The offsets follow the paper's protocol as in :func:`colmap_linf.datasets.synthetic.make_scene`:
    each coordinate moves by ``sign * (5 + Exp(1)) * outlier_offset_px / 5`` pixels.
    """
    rng = np.random.default_rng(seed)
    chosen = choose_observations(rec, outlier_ratio, rng)
    k = len(chosen)
    scale = outlier_offset_px / 5.0
    offsets = rng.choice([-1.0, 1.0], size=(k, 2)) * (5.0 + rng.exponential(1.0, size=(k, 2))) * scale
    return perturb_observations(rec, chosen, offsets), chosen
