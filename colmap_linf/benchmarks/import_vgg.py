"""Convert the Oxford VGG dinosaur and model house data into COLMAP models.

Each P is decomposed into K [R | t] (RQ, proper rotation, scene in front); the
2D points are remapped exactly onto a skew-free PINHOLE camera (x' = K' K^-1 x,
normalized rays unchanged) and the script checks that every residual in
normalized units is the same under the original P and under the COLMAP model.

dinosaur: 36 views, one shared camera, points = DLT triangulation of each track
(the tracks hold real outliers). model house: 10 views, one camera per view,
points = the ground-truth house.p3d (``--house-points dlt`` for DLT instead).

Example:
    python scripts/import_vgg.py --out results/vgg_models
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from ..colmap_io import write_reconstruction
from ..datasets import vgg
from .harness import data_root, markdown_table, write_outputs

SEQUENCES = ("dinosaur", "model_house")


def import_sequence(name: str, root: Path, house_points: str = "truth") -> vgg.VggImport:
    if name == "dinosaur":
        return vgg.import_vgg(vgg.read_dinosaur(root / "vgg_dinosaur"), points="dlt")
    return vgg.import_vgg(vgg.read_model_house(root / "vgg_model_house"), points=house_points)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="shared data folder [../shared/data]")
    ap.add_argument("--out", type=Path, default=Path("results/vgg_models"), help="output folder")
    ap.add_argument("--only", choices=SEQUENCES, action="append", help="convert only this sequence (repeatable)")
    ap.add_argument("--house-points", choices=["truth", "dlt"], default="truth")
    ap.add_argument("--quick", action="store_true", help="accepted for symmetry with the benchmarks (same run)")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    root = data_root(a.data)
    rows, report = [], {}
    for name in a.only or SEQUENCES:
        imp = import_sequence(name, root, a.house_points)
        dst = a.out / name / "sparse"
        if dst.exists():
            shutil.rmtree(dst)
        write_reconstruction(imp.reconstruction, dst, "bin")
        chk = imp.geometry_check
        report[name] = {"model": str(dst), "cameras": imp.views.cameras, "check": chk,
                        "images": len(imp.data.P)}
        rows.append([name, len(imp.data.P), len(imp.views.cameras), chk["points"], chk["observations"],
                     chk["max_abs_residual_difference_normalized"], chk["depth_sign_agrees"], chk["in_front"],
                     chk["reprojection_px_original"]["median"], chk["reprojection_px_original"]["max"],
                     chk["reprojection_px_original"]["over_2px"]])
    md = "## VGG import\n\n" + markdown_table(
        ["sequence", "images", "cameras", "scene points", "image points", "max |residual diff| (normalized)",
         "depth signs agree", "in front", "median px", "max px", "> 2 px"], rows)
    write_outputs(a.out, "import_vgg", {"sequences": report}, md, quiet=a.quiet)
    return report


if __name__ == "__main__":
    main()
