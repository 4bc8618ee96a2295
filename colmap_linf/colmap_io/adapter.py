"""Read, convert and write COLMAP models with pycolmap.

It turns a ``pycolmap.Reconstruction`` into a
:class:`~colmap_linf.scene.Scene` of numpy arrays, writes an estimate back
into a copy of the reconstruction, reads and writes model folders (binary or
text, legacy 3-file or COLMAP 4 layout with rigs and frames), and reprojects
the observations with the full camera model (:func:`pixel_errors`,
:func:`pixel_residual_vectors`: one loop over the cameras).

pycolmap exposes no array view of an image's 2D points (``Image.points2D`` is
a list of ``Point2D`` objects, one Python object per element), so
:func:`scene_from_reconstruction` reads them in bulk from COLMAP's own binary
writer instead: ``Reconstruction.write_binary`` into a temporary folder, then
``images.bin`` as numpy records, one slice per image (the values are COLMAP's
doubles, bit for bit). Only if that write fails does it fall back to a list
comprehension over each image's observed points. Everything after it is
vectorized.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .. import interrupt, progress
from ..errors import InputError
from ..log import capture_native_output, logger
from ..scene import Scene
from .native import get_pycolmap
from .validate import (
    INVALID_ID64,
    check_binary_model,
    points2D_by_image,
    validate_cameras_and_poses,
    validate_observations,
)

MODEL_FILES = ("cameras", "images", "points3D")


def detect_format(path: str | os.PathLike) -> str:
    """'bin' or 'txt', from the files in a model folder; raises InputError."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"model folder {str(p)!r} does not exist")
    if not p.is_dir():
        raise InputError(f"{str(p)!r} is not a folder (expected a COLMAP model folder)")
    for ext in ("bin", "txt"):
        if all((p / f"{name}.{ext}").is_file() for name in MODEL_FILES):
            return ext
    found = sorted(x.name for x in p.iterdir())[:8]
    raise InputError(
        f"{str(p)!r} is not a COLMAP model: it needs cameras, images and points3D "
        f"(.bin or .txt); found {found or 'nothing'}"
    )


def read_reconstruction(path: str | os.PathLike, quiet: bool = True):
    """Read a model folder with pycolmap; every failure becomes one InputError."""
    fmt = detect_format(path)
    pycolmap = get_pycolmap()
    if fmt == "bin":  # pycolmap trusts the counts in the files: walk them first (see validate.py)
        check_binary_model(path)
    try:
        with capture_native_output(quiet):
            rec = pycolmap.Reconstruction()
            if fmt == "bin":
                rec.read_binary(str(path))
            else:
                rec.read_text(str(path))
    except MemoryError:
        raise InputError(f"cannot read {str(path)!r}: a .{fmt} file is truncated or garbled") from None
    except Exception as exc:  # pycolmap raises ValueError/RuntimeError on bad files
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"cannot read {str(path)!r} as a COLMAP model: {msg}") from None
    logger.debug("read %s (%s): %d images, %d points", path, fmt, rec.num_images(), rec.num_points3D())
    return rec


def _rotation_matrices(rigids) -> np.ndarray:
    return np.array([r.rotation.matrix() for r in rigids], dtype=float).reshape(-1, 3, 3)


@progress.staged("unpacking observations")
def scene_from_reconstruction(rec) -> Scene:
    """Unpack the registered part of ``rec`` into numpy arrays.

    Observations are the track elements of every 3D point whose images are
    registered. Pixel coordinates are normalized and undistorted per camera
    with ``Camera.cam_from_img``; the local pixel scale comes from a one-pixel
    finite difference, so the pixel threshold is right for distorted cameras too.
    """
    frame_ids, frame_R, frame_t = _registered_frames(rec)
    image_ids, images, image_frame, image_cam, sensor_R, sensor_t = _registered_images(rec, frame_ids)
    validate_cameras_and_poses(rec)
    _check_cameras(rec)
    obs_img, obs_idx, obs_pid, obs_xy = _observations(rec, image_ids, images)
    validate_observations(rec, image_ids[obs_img], obs_idx, obs_pid)
    point_ids, obs_point = np.unique(obs_pid, return_inverse=True)
    points = np.array([rec.points3D[int(p)].xyz for p in point_ids], dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        raise InputError("points3D holds non-finite coordinates")
    if not (np.all(np.isfinite(frame_R)) and np.all(np.isfinite(frame_t))):
        raise InputError("a registered frame has a non-finite pose")
    if not np.all(np.isfinite(obs_xy)):
        raise InputError("images hold non-finite 2D point coordinates")
    obs_uv, norm_per_px = _undistort(rec, obs_xy, image_cam[obs_img])
    bad = ~(np.all(np.isfinite(obs_uv), axis=1) & np.isfinite(norm_per_px) & (norm_per_px > 0))
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise InputError(
            f"{int(bad.sum())} 2D points cannot be undistorted by their camera "
            f"(first: image {int(image_ids[obs_img[k]])}, point2D {int(obs_idx[k])})"
        )
    return Scene(
        frame_ids=frame_ids, frame_rotations=frame_R, frame_translations=frame_t,
        image_ids=image_ids, image_frame=image_frame, image_camera_ids=image_cam,
        sensor_rotations=sensor_R, sensor_translations=sensor_t,
        point_ids=point_ids, points=points,
        obs_image=obs_img, obs_point=obs_point, obs_point2D_idx=obs_idx,
        obs_xy=obs_xy, obs_uv=obs_uv, obs_norm_per_px=norm_per_px,
    )


def _registered_frames(rec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F,) ids, (F, 3, 3) rotations and (F, 3) translations of the registered frames; at least two."""
    frame_ids = np.array(sorted(rec.reg_frame_ids()), dtype=np.int64)
    if len(frame_ids) == 0:
        raise InputError("the model has no registered images")
    if len(frame_ids) < 2:
        raise InputError(f"the model has {len(frame_ids)} registered frame(s); at least 2 are needed")
    rig_from_world = [rec.frames[int(f)].rig_from_world for f in frame_ids]
    frame_R = _rotation_matrices(rig_from_world)
    frame_t = np.array([r.translation for r in rig_from_world], dtype=float).reshape(-1, 3)
    return frame_ids, frame_R, frame_t


def _registered_images(rec, frame_ids: np.ndarray):
    """The registered images: ids, pycolmap objects, frame index, camera id and sensor_from_rig of each."""
    frame_index = {int(f): k for k, f in enumerate(frame_ids)}
    image_ids = np.array(sorted(rec.reg_image_ids()), dtype=np.int64)
    images = [rec.images[int(i)] for i in image_ids]
    image_frame = np.array([frame_index[im.frame_id] for im in images], dtype=np.int64)
    image_cam = np.array([im.camera_id for im in images], dtype=np.int64)
    sensor_R = np.tile(np.eye(3), (len(images), 1, 1))
    sensor_t = np.zeros((len(images), 3))
    for k, im in enumerate(images):  # one per image
        rig = im.frame.rig
        sid = im.camera.sensor_id
        if not rig.is_ref_sensor(sid):
            s = rig.sensor_from_rig(sid)
            sensor_R[k] = s.rotation.matrix()
            sensor_t[k] = s.translation
    return image_ids, images, image_frame, image_cam, sensor_R, sensor_t


def _check_cameras(rec) -> None:
    """Every camera is perspective, with finite parameters and a positive focal length."""
    for cam in rec.cameras.values():
        if not cam.is_perspective():
            raise InputError(f"camera {cam.camera_id} ({cam.model.name}) is not a perspective camera")
        params = np.asarray(cam.params, float)
        if not np.all(np.isfinite(params)):
            raise InputError(f"camera {cam.camera_id} has non-finite parameters")
        if cam.mean_focal_length() <= 0:
            raise InputError(f"camera {cam.camera_id} has a non-positive focal length")


class Observations(NamedTuple):
    """The observations of the registered images, image by image: (N,) arrays and (N, 2) pixels."""

    image: np.ndarray  # (N,) index into the registered images
    point2D_idx: np.ndarray  # (N,) index of the 2D point in its image
    point3D_id: np.ndarray  # (N,) COLMAP point3D id
    xy: np.ndarray  # (N, 2) pixel coordinates


def _observations(rec, image_ids: np.ndarray, images: list) -> Observations:
    """(N,) image index, point2D index, point3D id and (N, 2) pixels of every observation, image by image.

    ``image_ids`` (I,) and ``images`` are the registered images, in order.
    Read in bulk from COLMAP's binary writer (:func:`_binary_points2D`); the
    per-observation fallback (:func:`_observations_by_object`) only when that
    write fails.
    """
    try:
        records = _binary_points2D(rec)
        missing = set(image_ids.tolist()) - records.keys()
        if missing:
            raise KeyError(f"images {sorted(missing)[:5]} are not in the written images.bin")
    except (OSError, RuntimeError, ValueError, KeyError, InputError) as exc:  # not writable here: the slow path
        logger.debug("bulk read of the 2D points failed (%s): reading them one by one", exc)
        return _observations_by_object(images)
    obs_img, obs_idx, obs_pid, obs_xy = [], [], [], []
    for k, image_id in enumerate(image_ids.tolist()):  # one per image
        a = records[image_id]
        idx = np.flatnonzero(a["p"] != INVALID_ID64)
        if not len(idx):
            continue
        obs_img.append(np.full(len(idx), k, dtype=np.int64))
        obs_idx.append(idx.astype(np.int64))
        obs_pid.append(a["p"][idx].astype(np.int64))
        obs_xy.append(np.stack([a["x"][idx], a["y"][idx]], axis=1))
    return _joined(obs_img, obs_idx, obs_pid, obs_xy)


def _binary_points2D(rec) -> dict:
    """image_id -> (n,) records (x, y, point3D id ``p``) of all the image's 2D points, for every registered image.

    ``rec.write_binary`` into a temporary folder (``$TMPDIR``; the whole model, about the size of its
    binary files, removed at once), then its ``images.bin`` walked by :func:`validate.points2D_by_image`
    (one Python step per image; the points are one numpy view each).
    """
    with tempfile.TemporaryDirectory(prefix="colmap-linf-unpack-") as tmp:
        rec.write_binary(tmp)
        return points2D_by_image(Path(tmp, "images.bin"))


def _observations_by_object(images: list) -> Observations:
    """:func:`_observations` through the pycolmap objects: one list comprehension over each image's 2D points."""
    obs_img, obs_idx, obs_pid, obs_xy = [], [], [], []
    for k, im in enumerate(images):
        idxs = im.get_observation_point2D_idxs()
        if not idxs:
            continue
        pts = im.points2D
        sel = [pts[j] for j in idxs]
        obs_img.append(np.full(len(idxs), k, dtype=np.int64))
        obs_idx.append(np.asarray(idxs, dtype=np.int64))
        obs_pid.append(np.fromiter((p.point3D_id for p in sel), dtype=np.int64, count=len(sel)))
        obs_xy.append(np.array([p.xy for p in sel], dtype=float).reshape(-1, 2))
    return _joined(obs_img, obs_idx, obs_pid, obs_xy)


def _joined(obs_img: list, obs_idx: list, obs_pid: list, obs_xy: list) -> Observations:
    """The per-image pieces of :func:`_observations` concatenated; refuses a model without observations."""
    if not obs_img:
        raise InputError("the model has no 3D points observed in registered images")
    return Observations(np.concatenate(obs_img), np.concatenate(obs_idx), np.concatenate(obs_pid),
                        np.concatenate(obs_xy))


def _undistort(rec, obs_xy: np.ndarray, obs_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) normalized undistorted coordinates and (N,) normalized units per pixel, camera by camera."""
    obs_uv = np.empty_like(obs_xy)
    norm_per_px = np.empty(len(obs_xy))
    for cam_id in np.unique(obs_cam):
        sel = np.nonzero(obs_cam == cam_id)[0]
        cam = rec.cameras[int(cam_id)]
        xy = obs_xy[sel]
        uv = cam.cam_from_img(xy)
        du = np.linalg.norm(cam.cam_from_img(xy + [1.0, 0.0]) - uv, axis=1)
        dv = np.linalg.norm(cam.cam_from_img(xy + [0.0, 1.0]) - uv, axis=1)
        obs_uv[sel] = uv
        norm_per_px[sel] = 0.5 * (du + dv)
    return obs_uv, norm_per_px


def _projections_by_camera(rec, scene: Scene, xc: np.ndarray, mask: np.ndarray | None = None):
    """The one reprojection loop: ``(sel, projected pixels)`` per camera, for the observations in ``mask``.

    ``xc`` (N, 3) holds the points in their cameras' frames; each camera's
    ``img_from_cam`` (the full camera model) projects its observations.
    """
    obs_cam = scene.image_camera_ids[scene.obs_image]
    for cam_id in np.unique(obs_cam if mask is None else obs_cam[mask]):  # one per camera
        hit = obs_cam == cam_id
        sel = np.nonzero(hit if mask is None else mask & hit)[0]
        with np.errstate(all="ignore"):
            proj = rec.cameras[int(cam_id)].img_from_cam(xc[sel])
        yield sel, proj


def pixel_errors(rec, scene: Scene, frame_translations=None, points=None, obs_mask=None) -> np.ndarray:
    """(N,) Euclidean reprojection errors in pixels with the full camera model.

    Observations behind their camera get ``inf``. ``obs_mask`` limits the
    computation (others are NaN).
    """
    mask = np.ones(scene.num_observations, bool) if obs_mask is None else obs_mask
    xc = scene.camera_points(frame_translations, points)
    err = np.full(scene.num_observations, np.nan)
    for sel, proj in _projections_by_camera(rec, scene, xc, mask):
        e = np.linalg.norm(proj - scene.obs_xy[sel], axis=1)
        e[~np.isfinite(e) | (xc[sel, 2] <= 0)] = np.inf
        err[sel] = e
    return err


def pixel_residual_vectors(rec, scene: Scene, frame_translations=None, points=None) -> np.ndarray:
    """(N, 2) pixel residuals ``xy - project(X)`` with the full camera model; inf behind the camera."""
    xc = scene.camera_points(frame_translations, points)
    res = np.full((scene.num_observations, 2), np.inf)
    for sel, proj in _projections_by_camera(rec, scene, xc):
        r = scene.obs_xy[sel] - proj
        r[~np.all(np.isfinite(r), axis=1) | (xc[sel, 2] <= 0)] = np.inf
        res[sel] = r
    return res


def image_centers_by_id(rec) -> dict:
    """image_id -> camera centre (world coordinates) of every registered image (one per image)."""
    return {int(i): np.asarray(rec.images[i].projection_center(), float) for i in rec.reg_image_ids()}


def apply_solution(rec, scene: Scene, frame_translations: np.ndarray, points: np.ndarray,
                   remove_obs: np.ndarray, remove_points: np.ndarray):
    """A copy of ``rec`` with new translations and points, minus removed data.

    ``remove_obs`` (N,) bool: observations to delete; ``remove_points`` (P,)
    bool: points to delete with all their observations. Rotations, cameras,
    ids and names are untouched; every deleted observation clears its
    image's point3D reference (pycolmap keeps both sides consistent).
    """
    pycolmap = get_pycolmap()
    out = pycolmap.Reconstruction(rec)
    for k, fid in enumerate(scene.frame_ids):
        frame = out.frames[int(fid)]
        frame.rig_from_world = pycolmap.Rigid3d(frame.rig_from_world.rotation, frame_translations[k])
    for k in np.nonzero(~remove_points)[0]:
        out.points3D[int(scene.point_ids[k])].xyz = points[k]
    for k in np.nonzero(remove_points)[0]:
        out.delete_point3D(int(scene.point_ids[k]))
    # observations of points that survive: delete one by one (only the removed ones)
    sel = np.nonzero(remove_obs & ~remove_points[scene.obs_point])[0]
    img_ids = scene.image_ids[scene.obs_image[sel]]
    for image_id, p2d, pid in zip(img_ids.tolist(), scene.obs_point2D_idx[sel].tolist(),
                                  scene.point_ids[scene.obs_point[sel]].tolist()):
        if out.exists_point3D(pid):
            out.delete_observation(image_id, p2d)
    return out


def check_output_path(src: str | os.PathLike, dst: str | os.PathLike, overwrite: bool = False) -> None:
    """Refuse outputs that would write into, or (with overwrite) delete, the input folder."""
    s, d = Path(src).resolve(), Path(dst).resolve()
    if d == s:
        raise InputError("the output folder is the input folder: choose another (the input is never modified)")
    if s in d.parents:
        raise InputError(f"the output folder {str(dst)!r} is inside the input folder: choose one outside it "
                         f"(the input folder is never written to)")
    if d in s.parents and Path(dst).exists():
        raise InputError(f"the output folder {str(dst)!r} contains the input folder: replacing it would delete the "
                         f"input; choose another")


def write_reconstruction(rec, path: str | os.PathLike, fmt: str = "bin", overwrite: bool = False,
                         quiet: bool = True) -> None:
    """Write ``rec`` to ``path`` atomically: a temporary sibling folder renamed into place.

    With ``overwrite`` an existing folder is replaced only once the new model
    is complete.
    """
    target = Path(path)
    if target.exists() and not overwrite:
        raise InputError(f"output folder {str(target)!r} exists (use --overwrite to replace it)")
    if target.exists() and not target.is_dir():
        raise InputError(f"output {str(target)!r} exists and is not a folder")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.exists():
        parent.mkdir(parents=True, exist_ok=True)
    with interrupt.writing():  # no temporary folder is created once a signal came
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it 0700; the output gets the usual permissions
        with interrupt.pending_output(tmp):  # registered until it is renamed or deleted
            try:
                with capture_native_output(quiet):
                    if fmt == "txt":
                        rec.write_text(str(tmp))
                    else:
                        rec.write_binary(str(tmp))
                interrupt.commit(lambda: _replace_folder(tmp, target), target)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise


def _replace_folder(new: Path, target: Path) -> None:
    """Rename ``new`` to ``target``; an existing ``target`` is moved aside first and restored on failure."""
    if not target.exists():
        os.rename(new, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rename(target, old / "model")
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old / "model", target)
        shutil.rmtree(old, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
