"""Shared helpers of the hardening, fuzz and signal tests (real data, real pycolmap, no mocks)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest

ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    for p in (ROOT / ".." / "shared" / "data", Path("/work/shared/data")):
        if p.is_dir():
            return p.resolve()
    pytest.skip("shared data folder not found")


def real_model(name: str) -> Path:
    p = data_root() / name / "sparse" / "0"
    if not p.is_dir():
        pytest.skip(f"{p} missing")
    return p


def tree_checksums(path: Path) -> dict:
    """{relative path: sha256} of every file under ``path`` (and the folder listing itself)."""
    out = {}
    for f in sorted(Path(path).rglob("*")):
        rel = str(f.relative_to(path))
        out[rel] = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else "dir"
    return out


def copy_model(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    for f in dst.iterdir():
        f.chmod(0o644)
    return dst


def crop_model(src: Path, dst: Path, frames: int, fmt: str) -> Path:
    """A real model cut down to its first ``frames`` registered frames (pycolmap deregisters the rest)."""
    rec = pycolmap.Reconstruction(str(src))
    for f in sorted(rec.reg_frame_ids())[frames:]:
        rec.deregister_frame(f)
    dst.mkdir(parents=True)
    (rec.write_text if fmt == "txt" else rec.write_binary)(str(dst))
    return dst


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def run_cli(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "colmap_linf.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, env=env(), timeout=timeout)


def reproject(rec, noise_px: float = 0.0, seed: int = 0) -> None:
    """Set every observation to the exact projection of its 3D point (plus Gaussian noise); drop those behind."""
    rng = np.random.default_rng(seed)
    behind = []
    for image_id in rec.reg_image_ids():
        im = rec.images[image_id]
        cam = rec.cameras[im.camera_id]
        T = im.cam_from_world()
        for idx in im.get_observation_point2D_idxs():
            p2 = im.points2D[idx]
            xc = T * rec.points3D[p2.point3D_id].xyz
            if xc[2] > 1e-3:
                p2.xy = np.asarray(cam.img_from_cam(xc[None]), float).ravel() + rng.normal(0, noise_px, 2)
            else:
                behind.append((image_id, idx))
    for image_id, idx in behind:  # observations behind their camera go (pycolmap drops points left with one)
        if rec.images[image_id].points2D[idx].has_point3D():
            rec.delete_observation(image_id, idx)


def set_centres(rec, centres: dict) -> None:
    """Move frames (frame_id -> world centre), keeping rotations."""
    for fid, c in centres.items():
        fr = rec.frames[fid]
        R = fr.rig_from_world.rotation
        fr.rig_from_world = pycolmap.Rigid3d(R, -(R.matrix() @ np.asarray(c, float)))


def look_at(rec, poses: dict) -> None:
    """Set frames (frame_id -> (centre, target)): each camera at ``centre`` looking at ``target``."""
    for fid, (c, target) in poses.items():
        c, target = np.asarray(c, float), np.asarray(target, float)
        z = (target - c) / np.linalg.norm(target - c)
        x = np.cross([0.0, 1.0, 0.3], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        rec.frames[fid].rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R), -(R @ c))


def bounded_observations_ok(result, input_rec, out_rec, factor: float) -> tuple[int, float]:
    """Check a clean result against its own contract; returns (observations checked, worst ratio).

    * ids: the output has the input's images (same ids, names, cameras), its points are a subset of the
      input's, and every kept observation names the same 3D point as in the input;
    * error bound: every kept observation of a solved component whose point is in the LP has an L-inf
      residual <= (1 + outlier_factor) * sigma (pixels at the local scale) at the written positions.
    """
    from colmap_linf.colmap_io import scene_from_reconstruction

    if out_rec.compute_num_observations() == 0:  # everything removed: nothing to bound, ids still checked
        assert set(out_rec.reg_image_ids()) == set(input_rec.reg_image_ids())
        return 0, 0.0
    assert set(out_rec.reg_image_ids()) == set(input_rec.reg_image_ids())
    for i in out_rec.reg_image_ids():
        assert out_rec.images[i].name == input_rec.images[i].name
        assert out_rec.images[i].camera_id == input_rec.images[i].camera_id
    out_pids = set(out_rec.point3D_ids())
    assert out_pids <= set(input_rec.point3D_ids())
    scene = scene_from_reconstruction(out_rec)
    in_scene = scene_from_reconstruction(input_rec)
    key_in = dict(zip(zip(in_scene.image_ids[in_scene.obs_image].tolist(), in_scene.obs_point2D_idx.tolist()),
                      in_scene.point_ids[in_scene.obs_point].tolist()))
    for k, pid in zip(zip(scene.image_ids[scene.obs_image].tolist(), scene.obs_point2D_idx.tolist()),
                      scene.point_ids[scene.obs_point].tolist()):
        assert key_in[k] == pid
    skipped = set()
    for c in result.components:
        if c.get("status") != "solved":
            skipped.update(c.get("frame_ids", []))
    far = np.isin(scene.point_ids, result.far_point_ids)[scene.obs_point]
    in_skipped = np.isin(scene.frame_ids[scene.obs_frame], list(skipped))
    check = ~far & ~in_skipped
    err = scene.pixel_residuals_approx()[check]
    # the threshold in force: per camera with sigma auto (its largest value bounds every kept observation)
    tau = (result.decision or {}).get("threshold", {}).get("threshold_px_max")
    bound = tau if tau is not None else (1.0 + factor) * result.sigma_px
    worst = float(err.max() / bound) if len(err) else 0.0
    assert worst <= 1.0 + 1e-4, f"kept observation {worst:.6f} x the bound"
    return int(check.sum()), worst


def split_components(rec, groups):
    """Delete observations so that no point is seen from two frame groups."""
    frame_of = {i: rec.images[i].frame_id for i in rec.reg_image_ids()}
    group_of = {f: g for g, fs in enumerate(groups) for f in fs}
    for pid in list(rec.point3D_ids()):
        els = [(e.image_id, e.point2D_idx) for e in rec.points3D[pid].track.elements]
        gs = [group_of[frame_of[i]] for i, _ in els]
        keep = pid % len(groups) if gs.count(pid % len(groups)) >= 2 else max(set(gs), key=gs.count)
        for (i, idx), g in zip(els, gs):
            if g != keep and rec.exists_point3D(pid):
                rec.delete_observation(i, idx)


def assert_refused(res, out: Path, *words):
    """Non-zero exit, exactly one error line on stderr naming the problem, no traceback, nothing written.

    (Progress lines of the logger, "[colmap-linf] ...", may precede it.)
    """
    assert res.exit_code != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("[colmap-linf]")]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("Error: ")
    assert "Traceback" not in res.stderr
    for w in words:
        assert w.lower() in lines[0].lower(), lines[0]
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    return lines[0]
