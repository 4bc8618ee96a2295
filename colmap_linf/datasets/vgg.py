"""Oxford VGG multi-view data (P matrices + tracks) as COLMAP models.

The VGG sequences give 3x4 projection matrices ``P`` and 2D tracks. COLMAP
has no camera model with skew, so each ``P`` is decomposed by RQ into
``P = lambda K [R | t]`` (K upper triangular with positive diagonal, R a proper
rotation, the sign of lambda chosen so that the scene lies in front of the
cameras), and every 2D point is remapped exactly onto a skew-free PINHOLE
camera ``K'`` (K without its skew entry)::

    x' = K' K^-1 x

The normalized rays ``K^-1 x`` are unchanged, so the geometry (which 3D point
projects onto which ray, and every residual measured in normalized units) is
exactly the original one. Residuals in PINHOLE pixels differ from those in the
original pixels by the shear ``K' K^-1`` (for the dinosaur, x' = x - s (y - cy)
/ fy with s / fy = -0.017).

Readers (numpy only) return :class:`VggData`; :func:`build_reconstruction`
writes any such data (or a synthetic scene) into a ``pycolmap.Reconstruction``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..colmap_io import get_pycolmap, scene_from_reconstruction
from ..errors import InputError


@dataclass
class VggData:
    """Cameras and tracks of one VGG sequence, in the original pixel frame."""

    P: np.ndarray  # (V, 3, 4) projection matrices
    points2D: list  # per view: (n_v, 2) keypoints (original pixels)
    obs_view: np.ndarray  # (N,) view index of each observation
    obs_point2D: np.ndarray  # (N,) row in that view's points2D
    obs_track: np.ndarray  # (N,) track (3D point) index
    num_tracks: int
    image_size: tuple  # (width, height) of the original images
    names: list  # image names
    points3D: np.ndarray | None = None  # (num_tracks, 3) ground truth, when given
    extras: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- readers
def read_dinosaur(folder: str | os.PathLike) -> VggData:
    """``viff.xy`` (4983 tracks x 36 views, -1 = unseen) and ``dino_Ps.mat``."""
    from scipy.io import loadmat

    folder = Path(folder)
    xy_file, p_file = folder / "viff.xy", folder / "dino_Ps.mat"
    for f in (xy_file, p_file):
        if not f.is_file():
            raise InputError(f"{str(f)!r} not found (expected the VGG dinosaur data)")
    tracks = np.loadtxt(xy_file)
    V = tracks.shape[1] // 2
    cells = loadmat(str(p_file))["P"]
    P = np.stack([np.asarray(cells[0, v], float) for v in range(V)])
    xy = tracks.reshape(len(tracks), V, 2)
    seen = ~np.all(xy == -1, axis=2)  # (T, V)
    view_major = np.nonzero(seen.T)  # sorted by view, then track
    obs_view, obs_track = view_major
    counts = np.bincount(obs_view, minlength=V)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    obs_point2D = np.arange(len(obs_view)) - starts[obs_view]
    pts = xy[obs_track, obs_view]
    points2D = [pts[obs_view == v] for v in range(V)]
    return VggData(P=P, points2D=points2D, obs_view=obs_view, obs_point2D=obs_point2D, obs_track=obs_track,
                   num_tracks=len(tracks), image_size=(720, 576), names=[f"viff.{v:03d}.ppm" for v in range(V)])


def read_model_house(folder: str | os.PathLike) -> VggData:
    """``2D/house.00N.corners``, ``2D/house.nview-corners``, ``3D/house.00N.P``, ``3D/house.p3d``."""
    folder = Path(folder)
    nview = folder / "2D" / "house.nview-corners"
    if not nview.is_file():
        raise InputError(f"{str(nview)!r} not found (expected the VGG model house data)")
    text = nview.read_text().replace("*", "-1")
    table = np.array([[int(v) for v in line.split()] for line in text.splitlines() if line.strip()])
    V = table.shape[1]
    P = np.stack([np.loadtxt(folder / "3D" / f"house.{v:03d}.P") for v in range(V)])
    points2D = [np.loadtxt(folder / "2D" / f"house.{v:03d}.corners").reshape(-1, 2) for v in range(V)]
    X = np.loadtxt(folder / "3D" / "house.p3d").reshape(-1, 3)
    track, view = np.nonzero(table >= 0)
    order = np.lexsort((track, view))
    track, view = track[order], view[order]
    return VggData(P=P, points2D=points2D, obs_view=view, obs_point2D=table[track, view], obs_track=track,
                   num_tracks=len(table), image_size=(768, 576), names=[f"house.{v:03d}.pgm" for v in range(V)],
                   points3D=X)


# ----------------------------------------------------------------------------- geometry
def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """RQ: ``P = lam K [R | t]`` with K[2,2] = 1, positive diagonal, det R = +1.

    Returns ``(K, R, t, lam)``; ``lam`` may be negative (P has an arbitrary
    sign): then ``K [R | t] = P / lam`` and depths come out positive for
    points that the original P sees with positive ``lam * (P X)_3``.
    """
    from scipy.linalg import rq

    M = P[:, :3]
    K, R = rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R  # positive diagonal of K
    lam = K[2, 2]
    K = K / lam
    if np.linalg.det(R) < 0:  # absorb the reflection into the (sign of the) scale
        R, lam = -R, -lam
    t = np.linalg.solve(lam * K, P[:, 3])
    return K, R, t, float(lam)


def triangulate_dlt(P: np.ndarray, obs_view: np.ndarray, obs_track: np.ndarray, xy: np.ndarray,
                    num_tracks: int) -> np.ndarray:
    """Linear (DLT) triangulation of every track, batched by track length.

    ``P`` (V, 3, 4), ``xy`` (N, 2) in the pixel frame of ``P``. Each track's
    rows ``x P3 - P1``, ``y P3 - P2`` are stacked and the 4-vector of smallest
    singular value is taken (numpy batched SVD, one call per track length).
    """
    order = np.argsort(obs_track, kind="stable")
    tr = obs_track[order]
    length = np.bincount(tr, minlength=num_tracks)
    Pv = P[obs_view[order]]  # (N, 3, 4)
    x = xy[order]
    rows = np.stack([x[:, :1] * Pv[:, 2] - Pv[:, 0], x[:, 1:] * Pv[:, 2] - Pv[:, 1]], axis=1)  # (N, 2, 4)
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    start = np.concatenate([[0], np.cumsum(length)[:-1]])
    X = np.full((num_tracks, 3), np.nan)
    for L in np.unique(length[length >= 2]):
        ids = np.nonzero(length == L)[0]
        idx = start[ids][:, None] + np.arange(L)  # (T, L)
        A = rows[idx].reshape(len(ids), 2 * L, 4)
        _, _, vt = np.linalg.svd(A)
        h = vt[:, -1]
        X[ids] = h[:, :3] / h[:, 3:]
    return X


def project(P: np.ndarray, obs_view: np.ndarray, obs_track: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) projections of the tracks' points with the original P, and (N,) the homogeneous third coordinate."""
    Xh = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    h = np.einsum("nab,nb->na", P[obs_view], Xh[obs_track])
    return h[:, :2] / h[:, 2:], h[:, 2]


@dataclass
class PinholeViews:
    """The skew-free PINHOLE form of a set of projection matrices."""

    K: np.ndarray  # (V, 3, 3) RQ calibration (with skew)
    K_pinhole: np.ndarray  # (V, 3, 3) the same without skew
    R: np.ndarray  # (V, 3, 3) cam_from_world rotations (det +1)
    t: np.ndarray  # (V, 3) cam_from_world translations
    lam: np.ndarray  # (V,) P = lam K [R | t]
    camera_of_view: np.ndarray  # (V,) index into the distinct K's
    cameras: np.ndarray  # (C, 4) PINHOLE params fx, fy, cx, cy

    def remap(self, view: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """x' = K' K^-1 x for points of the given views."""
        h = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        ray = np.einsum("nab,nb->na", np.linalg.inv(self.K)[view], h)
        out = np.einsum("nab,nb->na", self.K_pinhole[view], ray)
        return out[:, :2] / out[:, 2:]


def pinhole_views(P: np.ndarray, share_tol: float = 1e-6) -> PinholeViews:
    """Decompose every P; views whose K agree to ``share_tol`` (relative) share one camera."""
    parts = [decompose_projection(p) for p in P]
    K = np.stack([p[0] for p in parts])
    R = np.stack([p[1] for p in parts])
    t = np.stack([p[2] for p in parts])
    lam = np.array([p[3] for p in parts])
    Kp = K.copy()
    Kp[:, 0, 1] = 0.0
    params = np.stack([Kp[:, 0, 0], Kp[:, 1, 1], Kp[:, 0, 2], Kp[:, 1, 2]], axis=1)
    cams, cam_of_view = [], np.zeros(len(P), np.int64)
    for v in range(len(P)):  # one per view
        for c, q in enumerate(cams):
            if np.all(np.abs(params[v] - q) <= share_tol * np.abs(q).max()):
                cam_of_view[v] = c
                break
        else:
            cams.append(params[v])
            cam_of_view[v] = len(cams) - 1
    return PinholeViews(K=K, K_pinhole=Kp, R=R, t=t, lam=lam, camera_of_view=cam_of_view, cameras=np.array(cams))


# ----------------------------------------------------------------------------- pycolmap
def build_reconstruction(cameras: np.ndarray, camera_size: list, image_camera: np.ndarray, R: np.ndarray,
                         t: np.ndarray, names: list, points2D: list, obs_image: np.ndarray,
                         obs_point2D: np.ndarray, obs_point: np.ndarray, points: np.ndarray):
    """A ``pycolmap.Reconstruction`` of PINHOLE cameras, posed images and tracks.

    ``cameras`` (C, 4) fx, fy, cx, cy with ``camera_size`` [(w, h)] per camera;
    ``image_camera`` (I,), ``R`` (I, 3, 3) / ``t`` (I, 3) cam_from_world;
    ``points2D`` per image (n_i, 2) keypoints; observation ``k`` says that
    keypoint ``obs_point2D[k]`` of image ``obs_image[k]`` sees point
    ``obs_point[k]`` of ``points`` (P, 3). Points with fewer than two
    observations or a non-finite position are left out. Ids: camera c -> c+1,
    image i -> i+1, point j -> j+1 (the track index of the source data plus one).
    """
    pycolmap = get_pycolmap()
    rec = pycolmap.Reconstruction()
    for c, prm in enumerate(np.asarray(cameras, float)):
        w, h = camera_size[c]
        cam = pycolmap.Camera(model="PINHOLE", width=int(w), height=int(h), params=prm.tolist(), camera_id=c + 1)
        rec.add_camera_with_trivial_rig(cam)
    for i in range(len(names)):  # one per image
        im = pycolmap.Image(name=names[i], keypoints=np.asarray(points2D[i], float).reshape(-1, 2),
                            camera_id=int(image_camera[i]) + 1, image_id=i + 1)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R[i], float)), np.asarray(t[i], float))
        rec.add_image_with_trivial_frame(im, pose)
    order = np.argsort(obs_point, kind="stable")
    length = np.bincount(obs_point, minlength=len(points))
    ends = np.cumsum(length)
    keep = (length >= 2) & np.all(np.isfinite(points), axis=1)
    img_sorted = obs_image[order] + 1
    p2d_sorted = obs_point2D[order]
    for j in np.nonzero(keep)[0]:  # one per point (the pycolmap boundary)
        s, e = ends[j] - length[j], ends[j]
        track = pycolmap.Track()
        track.add_elements([pycolmap.TrackElement(int(a), int(b))
                            for a, b in zip(img_sorted[s:e], p2d_sorted[s:e])])
        pt = pycolmap.Point3D()
        pt.xyz = points[j]
        pt.track = track
        rec.add_point3D_with_id(int(j) + 1, pt)
    rec.update_point_3d_errors()
    return rec


@dataclass
class VggImport:
    """The COLMAP model of a VGG sequence and what was checked on the way."""

    reconstruction: object
    views: PinholeViews
    data: VggData
    points3D: np.ndarray  # (T, 3) points written into the model (DLT, or ground truth)
    geometry_check: dict  # normalized residuals: original P vs COLMAP model


def import_vgg(data: VggData, points: str = "dlt") -> VggImport:
    """Convert ``data`` into a COLMAP model; ``points`` = "dlt" or "truth" (given 3D points)."""
    xy = _observed_xy(data)
    if points == "truth":
        if data.points3D is None:
            raise InputError("this sequence has no ground-truth 3D points")
        X = np.asarray(data.points3D, float)
    else:
        X = triangulate_dlt(data.P, data.obs_view, data.obs_track, xy, data.num_tracks)
    data, X, reflected = _make_right_handed(data, X)
    views = pinhole_views(data.P)
    kp = [views.remap(np.full(len(p), v), np.asarray(p, float)) for v, p in enumerate(data.points2D)]
    sizes = []
    for c in range(len(views.cameras)):  # image size that holds every remapped keypoint
        sel = [kp[v] for v in np.nonzero(views.camera_of_view == c)[0] if len(kp[v])]
        allpts = np.concatenate(sel) if sel else np.zeros((0, 2))
        w = max(data.image_size[0], int(np.ceil(allpts[:, 0].max())) + 1 if len(allpts) else 0)
        h = max(data.image_size[1], int(np.ceil(allpts[:, 1].max())) + 1 if len(allpts) else 0)
        sizes.append((w, h))
    rec = build_reconstruction(views.cameras, sizes, views.camera_of_view, views.R, views.t, data.names, kp,
                               data.obs_view, data.obs_point2D, data.obs_track, X)
    check = geometry_check(rec, data, views, X)
    check["world_reflected"] = reflected
    return VggImport(rec, views, data, X, check)


def _make_right_handed(data: VggData, X: np.ndarray) -> tuple[VggData, np.ndarray, bool]:
    """Mirror the world (z -> -z) when the P's only see the points in front through a reflection.

    With K's diagonal positive and det R = +1, the depth of X is ``(P X)_3 /
    lam``. If that is negative for (nearly) every observation, the P's describe
    a left-handed world: flipping the world z axis (in P and in the points)
    makes every camera a proper rotation looking at the scene. Camera-centre
    comparisons are unaffected (truth and estimate get the same mirror).
    """
    lam = np.array([decompose_projection(p)[3] for p in data.P])
    ok = np.all(np.isfinite(X), axis=1)[data.obs_track]
    _, w = project(data.P, data.obs_view[ok], data.obs_track[ok], X)
    front = (w * lam[data.obs_view[ok]]) > 0
    if front.mean() >= 0.5:
        return data, X, False
    F = np.diag([1.0, 1.0, -1.0])
    P = data.P.copy()
    P[:, :, :3] = P[:, :, :3] @ F
    Xr = X @ F
    gt = None if data.points3D is None else np.asarray(data.points3D, float) @ F
    import dataclasses

    return dataclasses.replace(data, P=P, points3D=gt), Xr, True


def _observed_xy(data: VggData) -> np.ndarray:
    xy = np.empty((len(data.obs_view), 2))
    for v in range(len(data.P)):  # one per view
        sel = data.obs_view == v
        xy[sel] = np.asarray(data.points2D[v], float)[data.obs_point2D[sel]]
    return xy


def geometry_check(rec, data: VggData, views: PinholeViews, X: np.ndarray) -> dict:
    """Residuals of every observation in normalized units, original P against the COLMAP model.

    Original: ``K^-1 x - K^-1 proj_P(X)`` (affine part of K^-1 applied to the
    pixel residual). COLMAP: ``cam_from_img(x') - (R X + t)_{xy} / z`` with the
    stored keypoint x', pose and point. Also the depths' signs.
    """
    scene = scene_from_reconstruction(rec)
    # observations of the scene -> source observations: (image, point2D_idx) keys
    key_src = data.obs_view.astype(np.int64) * 1_000_000 + data.obs_point2D
    key_sc = (scene.image_ids[scene.obs_image] - 1) * 1_000_000 + scene.obs_point2D_idx
    pos = np.searchsorted(np.sort(key_src), key_sc)
    src = np.argsort(key_src)[pos]
    xy = _observed_xy(data)[src]
    v = data.obs_view[src]
    proj, w = project(data.P, v, data.obs_track[src], X)
    Kinv = np.linalg.inv(views.K)[v][:, :2, :2]
    r_orig = np.einsum("nab,nb->na", Kinv, xy - proj)
    r_col, z = scene.normalized_residuals()
    diff = np.abs(r_orig - r_col).max()
    front_orig = (w * views.lam[v]) > 0
    px_orig = np.linalg.norm(xy - proj, axis=1)
    return {
        "observations": int(scene.num_observations),
        "points": int(scene.num_points),
        "max_abs_residual_difference_normalized": float(diff),
        "max_abs_residual_normalized": float(np.abs(r_orig).max()),
        "depth_sign_agrees": bool(np.all(front_orig == (z > 0))),
        "in_front": int(np.sum(z > 0)),
        "reprojection_px_original": {"median": float(np.median(px_orig)), "mean": float(px_orig.mean()),
                                     "max": float(px_orig.max()), "over_2px": int(np.sum(px_orig > 2)),
                                     "over_5px": int(np.sum(px_orig > 5))},
    }
