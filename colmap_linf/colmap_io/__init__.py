"""The pycolmap adapter: the package that talks to pycolmap.

Everything else works on numpy arrays: :class:`~colmap_linf.scene.Scene`
(what the estimators see) and :class:`~.model_view.ModelView` (what the
viewer, the plots and the PLY export see). The modules:

* :mod:`.native` - the lazily imported pycolmap module (:func:`get_pycolmap`,
  :func:`load_native`); every other module takes pycolmap from it.
* :mod:`.adapter` - reading, validating (:mod:`.validate`) and writing model
  folders, the conversion to a Scene and back (:func:`apply_solution`), and
  the one reprojection loop over cameras (:func:`pixel_errors`,
  :func:`pixel_residual_vectors`).
* :mod:`.bundle_adjustment` - every bundle adjustment the pipeline runs (the
  ``--refine`` step, the x-step of ``prox``, the final pass of partitioned
  cleaning).
* :mod:`.model_view` - what ``inspect`` and ``view`` need beyond the Scene.

Two packages outside this one still build or change reconstructions and take
pycolmap from :func:`get_pycolmap`: :mod:`colmap_linf.datasets` (synthetic
scenes, test beds, the VGG import) and the COLMAP / GLOMAP baselines of
:mod:`colmap_linf.benchmarks`.
"""

from .adapter import (
    apply_solution,
    check_output_path,
    detect_format,
    image_centers_by_id,
    pixel_errors,
    pixel_residual_vectors,
    read_reconstruction,
    scene_from_reconstruction,
    write_reconstruction,
)
from .native import get_pycolmap, load_native

__all__ = [
    "apply_solution",
    "check_output_path",
    "detect_format",
    "get_pycolmap",
    "image_centers_by_id",
    "load_native",
    "pixel_errors",
    "pixel_residual_vectors",
    "read_reconstruction",
    "scene_from_reconstruction",
    "write_reconstruction",
]
