"""The viewer: pure geometry (no window), and offscreen snapshots of the sample scene."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from colmap_linf.cli import cli
from colmap_linf.colmap_io.model_view import ModelView, model_view
from colmap_linf.viewer import REMOVED_COLOR, ViewOptions, build_geometry

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"
W, H = 320, 240


def rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def small_views():
    """Three cameras looking roughly along +z at points near z = 10; the cleaned copy moves things."""
    rng = np.random.default_rng(0)
    R = np.stack([rot([0, 1, 0], a) for a in (-0.1, 0.0, 0.1)])
    C = np.array([[-2.0, 0, 0], [0, 0, 0], [2.0, 0, 0]])
    t = -np.einsum("iab,ib->ia", R, C)
    pts = rng.normal([0, 0, 10], 1.0, size=(50, 3))
    before = ModelView(point_ids=np.arange(1, 51), points=pts, colors=np.full((50, 3), 40, np.uint8),
                       image_ids=np.array([1, 2, 3]), rotations=R, translations=t,
                       intrinsics=np.tile([500.0, 500.0, 320.0, 240.0], (3, 1)), sizes=np.tile([640, 480], (3, 1)))
    keep = np.ones(50, bool)
    keep[[3, 10, 20]] = False
    new_pts = pts[keep].copy()
    new_pts[:5] += [0.1, 0, 0]  # 5 points moved
    C2 = C.copy()
    C2[2] += [0, 0.3, 0]  # camera 3 moved by 0.3
    after = ModelView(point_ids=before.point_ids[keep], points=new_pts, colors=before.colors[keep],
                      image_ids=before.image_ids, rotations=R, translations=-np.einsum("iab,ib->ia", R, C2),
                      intrinsics=before.intrinsics, sizes=before.sizes)
    return before, after, keep


def project(X, eye, center, up, fov, w, h):
    """A look-at pinhole projection with a vertical field of view (pixel x right, y down)."""
    f = center - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = X - eye
    x, y, z = v @ r, v @ u, v @ f
    s = (h / 2) / np.tan(np.radians(fov) / 2)
    return np.stack([w / 2 + s * x / z, h / 2 - s * y / z], axis=1), z


def test_geometry_compare():
    before, after, keep = small_views()
    g = build_geometry(before, after)
    assert g.removed.sum() == 3 and (~g.removed).sum() == keep.sum()
    np.testing.assert_allclose(g.points[g.removed], before.points[~keep])
    np.testing.assert_allclose(g.colors[g.removed], np.tile(REMOVED_COLOR, (3, 1)))
    np.testing.assert_allclose(g.colors[~g.removed], 40 / 255)
    # lines: exactly the 5 moved points, from old to new
    assert len(g.line_indices) == 5 == g.summary["points_moved"]
    old, new = g.line_vertices[g.line_indices[:, 0]], g.line_vertices[g.line_indices[:, 1]]
    np.testing.assert_allclose(new - old, np.tile([0.1, 0, 0], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(old, before.points[keep][:5])
    # camera shifts and colours: camera 3 is the largest (end of the ramp), the others did not move
    np.testing.assert_allclose(g.camera_shift, [0, 0, 0.3], atol=1e-12)
    cols = g.frustum_colors.reshape(3, 8, 3)[:, 0]
    assert not np.allclose(cols[0], cols[2]) and np.allclose(cols[0], cols[1])
    assert not np.any((g.frustum_colors[:, 0] > 0.8) & (g.frustum_colors[:, 1] < 0.3))  # no red in the ramp
    # without lines
    assert len(build_geometry(before, after, ViewOptions(lines=False)).line_indices) == 0


def test_frustums_match_the_cameras():
    before, after, _ = small_views()
    g = build_geometry(before, after, ViewOptions(frustum_size=1.5))
    V = g.frustum_vertices.reshape(3, 5, 3)
    np.testing.assert_allclose(V[:, 0], after.centers(), atol=1e-12)
    for i in range(3):
        xc = V[i, 1:] @ after.rotations[i].T + after.translations[i]
        np.testing.assert_allclose(xc[:, 2], 1.5 * 500 / 320)  # the longer half-side (320 px) spans 1.5
        fx, fy, cx, cy = after.intrinsics[i]
        px = np.stack([fx * xc[:, 0] / xc[:, 2] + cx, fy * xc[:, 1] / xc[:, 2] + cy], axis=1)
        np.testing.assert_allclose(px, [[0, 0], [640, 0], [640, 480], [0, 480]], atol=1e-9)
    # 8 edges per camera, apex to 4 corners and the rectangle
    assert g.frustum_lines.shape == (24, 2) and set(g.frustum_lines[:4, 0]) == {0}


def test_default_viewpoint_sees_everything_from_behind_the_cameras():
    before, after, _ = small_views()
    for compare in (None, after):
        g = build_geometry(before, compare)
        drawn = compare or before
        d = (g.center - g.eye) / np.linalg.norm(g.center - g.eye)
        # behind every camera, along their viewing direction
        assert np.all((drawn.centers() - g.eye) @ d > 0)
        assert d @ np.array([0, 0, 1.0]) > 0.9
        # screen up is the cameras' up (-y in COLMAP)
        assert g.up @ np.array([0, -1.0, 0]) > 0.9
        px, z = project(np.concatenate([g.points, drawn.centers()]), g.eye, g.center, g.up, g.field_of_view, W, H)
        assert np.all(z > 0)
        assert np.all((px[:, 1] > 0) & (px[:, 1] < H) & (px[:, 0] > 0) & (px[:, 0] < W))


def test_geometry_single_model_has_no_red_and_no_lines():
    before, _, _ = small_views()
    g = build_geometry(before)
    assert not g.removed.any() and len(g.line_indices) == 0 and g.camera_shift is None
    assert len(g.points) == 50


# ----------------------------------------------------------------------------- snapshots


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Two cleanings of the sample: default (removes observations only) and one that deletes points."""
    d = tmp_path_factory.mktemp("view")
    for name, extra in (("plain", []), ("points", ["--min-track-length", "11"])):
        r = CliRunner().invoke(cli, ["clean", str(SAMPLE), "-o", str(d / name), "-q", *extra])
        assert r.exit_code == 0, r.output
    return d


def snapshot(tmp_path, *args):
    pytest.importorskip("open3d")
    from matplotlib.image import imread

    out = tmp_path / "snap.png"
    r = CliRunner().invoke(cli, ["view", str(SAMPLE), *map(str, args), "--snapshot", str(out),
                                 "--width", str(W), "--height", str(H)])
    assert r.exit_code == 0, r.output
    img = (imread(out)[..., :3] * 255).round().astype(int)
    assert img.shape == (H, W, 3)
    return img, r


def red(img):
    return (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)


def test_snapshot_shows_removed_points_in_red(models, tmp_path):
    img, r = snapshot(tmp_path, "--compare", models / "points")
    not_white = (img < 250).any(axis=-1)
    assert not_white.mean() > 0.005  # not blank
    mask = red(img)
    assert mask.sum() > 20
    # the red pixels are where the removed points project
    g = build_geometry(model_view(pycolmap.Reconstruction(str(SAMPLE))),
                       model_view(pycolmap.Reconstruction(str(models / "points"))))
    assert g.removed.sum() > 0
    px, _ = project(g.points[g.removed], g.eye, g.center, g.up, g.field_of_view, W, H)
    ys, xs = np.nonzero(mask)
    margin = 4
    assert xs.min() >= px[:, 0].min() - margin and xs.max() <= px[:, 0].max() + margin
    assert ys.min() >= px[:, 1].min() - margin and ys.max() <= px[:, 1].max() + margin
    near = np.min(np.hypot(xs[:, None] - px[None, :, 0], ys[:, None] - px[None, :, 1]), axis=1)
    assert np.all(near < margin)
    assert f"{int(g.removed.sum())} removed points" in r.stdout


def test_snapshot_without_removed_points_has_no_red(models, tmp_path):
    for args in (("--compare", models / "plain"), ()):
        img, _ = snapshot(tmp_path, *args)
        assert (img < 250).any(axis=-1).mean() > 0.005
        assert (img < 60).all(axis=-1).sum() > 20  # the (black) stored point colours are drawn
        assert red(img).sum() == 0


def test_view_quiet_prints_nothing(models, tmp_path, capfd):
    pytest.importorskip("open3d")
    out = tmp_path / "q.png"
    r = CliRunner().invoke(cli, ["view", str(SAMPLE), "--compare", str(models / "plain"), "--snapshot", str(out),
                                 "--width", "64", "--height", "48", "-q"])
    assert r.exit_code == 0 and r.output == ""
    fd_out, fd_err = capfd.readouterr()
    assert fd_out == "" and fd_err == ""  # open3d's / Filament's own log lines are hidden too
    assert out.stat().st_size > 0


def test_view_without_display_or_snapshot_fails_cleanly(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = CliRunner().invoke(cli, ["view", str(SAMPLE)])
    assert r.exit_code != 0
    assert "--snapshot" in r.stderr and "Traceback" not in r.output


WINDOW_SCRIPT = """
import sys, numpy as np, pycolmap
from colmap_linf import viewer
from colmap_linf.colmap_io.model_view import model_view
views = [model_view(pycolmap.Reconstruction(p)) for p in sys.argv[1:3]]
g = viewer.build_geometry(views[0], views[1], viewer.ViewOptions(aspect=320 / 240))
img = viewer.show_window(g, 320, 240, run=False)
red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)
print("FRAME", img.shape[0], img.shape[1], int(red.sum()), float((img < 250).any(axis=-1).mean()))
"""


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run (Debian package xvfb)")
def test_interactive_window_draws_the_same_scene(models):
    """The window path under a virtual X display: one frame, removed points red in it."""
    pytest.importorskip("open3d")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("DISPLAY", None)
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable, "-c", WINDOW_SCRIPT,
                           str(SAMPLE), str(models / "points")], capture_output=True, text=True, env=env,
                          timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("FRAME"))
    _, h, w, red_px, ink = line.split()
    assert (int(h), int(w)) == (240, 320)
    assert int(red_px) > 20 and float(ink) > 0.005


def test_auto_frustum_depth_follows_camera_spacing():
    from colmap_linf.viewer import frustum_depth

    C = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    assert frustum_depth(C, 100.0, 0.08) == pytest.approx(0.6 * 1.0)  # median nearest-neighbour spacing 1
    assert frustum_depth(C, 5.0, 0.08) == pytest.approx(0.4)  # small scene: the fraction of its size
    before, _, _ = small_views()
    g = build_geometry(before)  # cameras 2 apart: the smaller of 0.6 x 2 and 0.08 x the scene size
    V = g.frustum_vertices.reshape(3, 5, 3)
    xc = V[0, 1:] @ before.rotations[0].T + before.translations[0]
    half_width = xc[0, 2] * 320 / 500  # the longer half-side of the image plane spans the depth
    assert half_width == pytest.approx(min(0.6 * 2.0, 0.08 * g.summary["scene_size"]))
