"""``--refine``: BA of the inliers lowers their error, keeps ids, names and the frame."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from colmap_linf import colmap_io  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402
from colmap_linf.pipeline.clean import clean  # noqa: E402
from colmap_linf.pipeline.options import CleanOptions, RemovalReason  # noqa: E402

from conftest import tree_checksum  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return make_scene(num_frames=8, num_points=200, noise_px=0.5, outlier_ratio=0.08, seed=3)


def model_checksum(rec, folder) -> str:
    """Every value of the model (cameras, rigs, frames, images, 2D points, tracks) as a text-file checksum."""
    colmap_io.write_reconstruction(rec, folder, "txt")
    return tree_checksum(folder)


@pytest.fixture(scope="module")
def input_before(scene, tmp_path_factory):
    return model_checksum(scene.reconstruction, tmp_path_factory.mktemp("refine_input") / "before")


@pytest.fixture(scope="module")
def cleaned(scene, input_before):
    plain = clean(scene.reconstruction, CleanOptions(sigma=2.0))
    refined = clean(scene.reconstruction, CleanOptions(sigma=2.0, refine=True))
    return plain, refined


def test_input_is_never_modified(scene, input_before, cleaned, tmp_path):
    # by the cleaning or by the bundle adjustment of the inliers: the same values as before both runs
    assert model_checksum(scene.reconstruction, tmp_path / "after") == input_before


def test_refine_lowers_mean_error_of_kept_observations(cleaned):
    plain, refined = cleaned
    r = refined.refine
    # the same first pass: the refine step starts from the plain result
    assert r["error_px_before_ba"]["count"] == plain.counts["observations_after"]
    assert abs(r["error_px_before_ba"]["mean"] - plain.after.mean) < 1e-9
    assert r["error_px_after_ba"]["mean"] < r["error_px_before_ba"]["mean"]
    assert r["error_px_final"]["mean"] <= r["error_px_after_ba"]["mean"] + 1e-12
    assert refined.after.mean < plain.after.mean
    # the reported final model agrees with the counts
    assert refined.reconstruction.compute_num_observations() == refined.counts["observations_after"]
    assert refined.counts["observations_after"] == r["observations_after"]
    n_refine = int(np.sum(refined.removed_reason == RemovalReason.REFINE_OUTLIER))
    assert n_refine == r["removed_by_rule"] + r["observations_dropped_by_ba"]
    # every kept observation satisfies the rule after the step
    assert refined.after.max <= np.sqrt(2) * r["threshold_px"] + 1e-9


def test_refine_keeps_ids_names_and_frame(scene, cleaned):
    _, refined = cleaned
    rec_in, rec_out = scene.reconstruction, refined.reconstruction
    assert sorted(rec_out.reg_image_ids()) == sorted(rec_in.reg_image_ids())
    assert {i: rec_out.images[i].name for i in rec_out.reg_image_ids()} == \
        {i: rec_in.images[i].name for i in rec_in.reg_image_ids()}
    assert sorted(rec_out.cameras) == sorted(rec_in.cameras)
    assert set(rec_out.point3D_ids()) <= set(rec_in.point3D_ids())
    # the frame: camera centres after BA are the input's up to noise, no similarity jump
    s_in = colmap_io.scene_from_reconstruction(rec_in)
    s_out = colmap_io.scene_from_reconstruction(rec_out)
    shift = np.linalg.norm(s_out.image_centers() - s_in.image_centers(), axis=1)
    extent = np.linalg.norm(np.ptp(s_in.image_centers(), axis=0))
    assert shift.max() < 0.01 * extent
    assert refined.refine["camera_centre_shift_relative"] < 0.01
    # intrinsics untouched without --refine-intrinsics
    for cid, cam in rec_in.cameras.items():
        assert np.array_equal(np.asarray(rec_out.cameras[cid].params), np.asarray(cam.params))


def test_refine_intrinsics_changes_cameras_and_fits_better(scene, cleaned):
    _, refined = cleaned
    res = clean(scene.reconstruction, CleanOptions(sigma=2.0, refine=True, refine_intrinsics=True))
    changed = any(not np.allclose(np.asarray(res.reconstruction.cameras[c].params), np.asarray(cam.params))
                  for c, cam in scene.reconstruction.cameras.items())
    assert changed
    assert res.refine["error_px_after_ba"]["mean"] <= refined.refine["error_px_after_ba"]["mean"] + 1e-9


def test_cli_refine_is_silent_without_verbose(tmp_path):
    from colmap_linf.colmap_io import write_reconstruction

    sc = make_scene(num_frames=6, num_points=120, outlier_ratio=0.05, seed=5)
    src = tmp_path / "in"
    write_reconstruction(sc.reconstruction, src)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "colmap_linf.cli", "clean", str(src), "-o", str(out), "--sigma", "2", "--refine"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "refine: mean error" in p.stdout + p.stderr
    # glog lines look like "I20261212 09:15:59.943491 ... bundle_adjustment.cc:46]"
    assert ".cc:" not in p.stderr and ".cc:" not in p.stdout
    cmd_v = cmd[:5] + ["-o", str(tmp_path / "out2"), "--sigma", "2", "--refine", "-v"]
    pv = subprocess.run(cmd_v, capture_output=True, text=True)
    assert pv.returncode == 0, pv.stderr
    assert "bundle_adjustment.cc" in pv.stderr


@pytest.fixture(scope="module")
def two_cameras():
    """A rig of two cameras (8 frames, 150 points), the second camera's observations 1.5 px noisier: its
    calibrated threshold is above the mapper's 4 px floor, the first camera's is the floor."""
    from colmap_linf.datasets.synthetic import perturb_observations

    sc = make_scene(num_frames=8, num_points=150, cameras_per_rig=2, noise_px=0.5, outlier_ratio=0.0, seed=5)
    scene = colmap_io.scene_from_reconstruction(sc.reconstruction)
    cams = scene.image_camera_ids[scene.obs_image]
    noisy = np.nonzero(cams == cams.max())[0]
    pairs = np.stack([scene.image_ids[scene.obs_image], scene.obs_point2D_idx], axis=1)[noisy]
    offsets = np.random.default_rng(0).normal(scale=1.5, size=(len(noisy), 2))
    return perturb_observations(sc.reconstruction, pairs, offsets)


def test_refine_applies_each_cameras_threshold(two_cameras):
    """An observation goes when it exceeds its own camera's threshold: here every observation of the camera
    with a 1e-3 px threshold and none of the other's (the default, 1e9 px, is what an unlisted camera gets)."""
    from colmap_linf.pipeline.refine import refine_cleaned

    scene = colmap_io.scene_from_reconstruction(two_cameras)
    cams = scene.image_camera_ids[scene.obs_image]
    low, high = int(cams.max()), int(cams.min())
    refined = refine_cleaned(two_cameras, 1e9 / 1.25, tau_px_per_camera={low: 1e-3})
    r = refined.info
    assert r["observations_dropped_by_ba"] == 0
    assert r["removed_by_rule"] == int(np.sum(cams == low)) and r["points_removed"] == 0
    kept = colmap_io.scene_from_reconstruction(refined.reconstruction)
    assert set(kept.image_camera_ids[kept.obs_image].tolist()) == {high}
    assert r["threshold_px_per_camera"] == {str(low): 1e-3}
    assert refine_cleaned(two_cameras, 1e9 / 1.25).info["removed_by_rule"] == 0


def test_refine_with_sigma_auto_keeps_the_decisions_threshold_of_each_camera(two_cameras):
    """``clean --refine`` with sigma auto: the refine step's thresholds are each camera's threshold of the
    decision (two different values here), not their median: the first calibration's, or the refit stage's
    recalibrated one where that lowered it (the noisy camera's here: the refit residuals are smaller)."""
    from colmap_linf.pipeline.threshold import choose_threshold

    scene = colmap_io.scene_from_reconstruction(two_cameras)
    tau = choose_threshold(scene, "auto").rule.tau_px
    cams = scene.image_camera_ids[scene.obs_image]
    first = {str(int(c)): float(tau[cams == c][0]) for c in np.unique(cams)}
    quiet, noisy = str(int(cams.min())), str(int(cams.max()))
    assert first[quiet] == 4.0 and first[noisy] > 4.0
    res = clean(two_cameras, CleanOptions(refine=True))
    recal = res.decision["recalibrated"]
    assert recal["lowered"] > 0 and recal["threshold_px_max"] < first[noisy]
    assert res.refine["threshold_px_per_camera"] == {quiet: 4.0, noisy: recal["threshold_px_max"]}
