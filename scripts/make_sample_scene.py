#!/usr/bin/env python
"""Build the committed sample scene: a synthetic model with known gross outliers.

pycolmap's synthesizer makes the cameras and points; Gaussian noise (0.5 px) is
added to the 2D points, then 10% of the observations are moved by gross offsets
of at least 20 px per coordinate (the protocol of Dalalyan & Keriven,
"Robust estimation for an inverse problem arising in multiview geometry", section 7.2).
The corrupted observations are listed in ``outliers.txt`` beside the model.

Example:
    python scripts/make_sample_scene.py --out sample_scenes/synthetic_outliers
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from colmap_linf.colmap_io import write_reconstruction
from colmap_linf.datasets.synthetic import make_scene, write_outlier_list


def main(out: Path, frames: int = 12, points: int = 400, outlier_ratio: float = 0.1, seed: int = 7) -> None:
    scene = make_scene(num_frames=frames, num_points=points, noise_px=0.5, outlier_ratio=outlier_ratio,
                       outlier_offset_px=20.0, seed=seed)
    if out.exists():
        shutil.rmtree(out)
    write_reconstruction(scene.reconstruction, out / "sparse", "bin")
    write_reconstruction(scene.truth, out / "ground_truth", "bin")
    write_outlier_list(out / "outliers.txt", scene.outliers)
    print(f"wrote {out}: {scene.reconstruction.num_images()} images, {scene.reconstruction.num_points3D()} points, "
          f"{len(scene.outliers)} corrupted observations")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("sample_scenes/synthetic_outliers"))
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--outlier-ratio", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    main(a.out, a.frames, a.points, a.outlier_ratio, a.seed)
