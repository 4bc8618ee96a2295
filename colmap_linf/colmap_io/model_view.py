"""What ``inspect``, ``view``, the plots and the PLY export need of a model beyond the Scene.

:func:`model_facts` gathers the counts only pycolmap knows (all images, the
unregistered ones, cameras, rigs, frames); :func:`model_view` the points with
their colours and the registered cameras' poses and intrinsics, as a
:class:`ModelView` of numpy arrays, which :mod:`colmap_linf.viewer` draws (the
viewer imports this module, never the other way). The reprojection errors
come from :func:`~colmap_linf.colmap_io.adapter.pixel_errors`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import progress
from .adapter import pixel_errors, scene_from_reconstruction


@dataclass
class ModelView:
    """What the viewer needs of one model, as numpy (no pycolmap)."""

    point_ids: np.ndarray  # (P,) point3D ids
    points: np.ndarray  # (P, 3) positions
    colors: np.ndarray  # (P, 3) uint8 stored colours
    image_ids: np.ndarray  # (I,) registered image ids
    rotations: np.ndarray  # (I, 3, 3) cam_from_world rotations
    translations: np.ndarray  # (I, 3) cam_from_world translations
    intrinsics: np.ndarray  # (I, 4) fx, fy, cx, cy (pinhole part of the camera)
    sizes: np.ndarray  # (I, 2) image width, height in pixels

    def centers(self) -> np.ndarray:
        """(I, 3) camera centres -R^T t."""
        return -np.einsum("iba,ib->ia", self.rotations, self.translations)


@progress.staged("reading cameras and points")
def model_view(rec) -> ModelView:
    """Points (all of ``rec.points3D``) and registered images of ``rec`` as numpy."""
    point_ids = np.array(sorted(rec.point3D_ids()), dtype=np.int64)
    pts = [rec.points3D[int(p)] for p in point_ids]
    xyz = np.array([p.xyz for p in pts], dtype=float).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    image_ids = np.array(sorted(rec.reg_image_ids()), dtype=np.int64)
    images = [rec.images[int(i)] for i in image_ids]
    poses = [im.cam_from_world() for im in images]
    R = np.array([p.rotation.matrix() for p in poses], dtype=float).reshape(-1, 3, 3)
    t = np.array([p.translation for p in poses], dtype=float).reshape(-1, 3)
    intr, sizes = np.zeros((len(images), 4)), np.zeros((len(images), 2))
    for cam_id in {im.camera_id for im in images}:  # one per camera
        cam = rec.cameras[int(cam_id)]
        K = np.asarray(cam.calibration_matrix(), float)
        sel = np.array([im.camera_id == cam_id for im in images])
        intr[sel] = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        sizes[sel] = (cam.width, cam.height)
    return ModelView(point_ids=point_ids, points=xyz, colors=rgb, image_ids=image_ids, rotations=R,
                     translations=t, intrinsics=intr, sizes=sizes)


def model_facts(rec) -> dict:
    """Counts of images, cameras, rigs and frames that the Scene does not hold."""
    reg = set(int(i) for i in rec.reg_image_ids())
    unreg = sorted((int(i), im.name) for i, im in rec.images.items() if int(i) not in reg)
    cameras = []
    for cam_id in sorted(rec.cameras):
        cam = rec.cameras[cam_id]
        cameras.append({"camera_id": int(cam_id), "model": cam.model.name, "width": int(cam.width),
                        "height": int(cam.height), "params": [float(x) for x in cam.params]})
    rigs = []
    for rig_id in sorted(rec.rigs):
        rig = rec.rigs[rig_id]
        rigs.append({"rig_id": int(rig_id), "sensors": int(rig.num_sensors())})
    return {
        "images": {"total": int(rec.num_images()), "registered": len(reg), "unregistered": len(unreg),
                   "unregistered_names": [name for _, name in unreg]},
        "cameras": cameras,
        "rigs": rigs,
        "frames": {"total": int(rec.num_frames()), "registered": int(rec.num_reg_frames())},
        "points3D_total": int(rec.num_points3D()),
        "observations_total": int(rec.compute_num_observations()),
    }


def image_names(rec, image_ids: np.ndarray) -> list[str]:
    """The names of the images ``image_ids``, in that order."""
    return [rec.images[int(i)].name for i in image_ids]


def observation_errors(rec) -> np.ndarray:
    """(N,) recomputed pixel reprojection error of every observation in registered images (inf: behind)."""
    scene = scene_from_reconstruction(rec)
    return pixel_errors(rec, scene)
