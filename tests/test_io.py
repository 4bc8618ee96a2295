"""Reading, writing and cleaning real COLMAP models (../shared/data)."""

import numpy as np
import pycolmap
import pytest

import colmap_linf as cl
from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction, write_reconstruction

from conftest import DATA, model_path, pairs, tree_checksum

ALL_MODELS = sorted(p.parent.parent.name for p in DATA.glob("*/sparse/0")) if DATA.is_dir() else []


def inject(rec, ratio, offset_px, seed):
    """Corrupt a fraction of observations by gross offsets; returns the (image_id, point2D_idx) pairs."""
    out = pycolmap.Reconstruction(rec)
    obs = np.array([(i, j) for i in sorted(out.reg_image_ids())
                    for j in out.images[i].get_observation_point2D_idxs()], dtype=np.int64)
    rng = np.random.default_rng(seed)
    chosen = obs[rng.choice(len(obs), size=int(ratio * len(obs)), replace=False)]
    for i, j in chosen.tolist():
        p = out.images[i].points2D[j]
        p.xy = p.xy + rng.choice([-1, 1], size=2) * (offset_px + rng.exponential(offset_px / 5, size=2))
    return out, chosen


@pytest.mark.parametrize("name", ALL_MODELS)
def test_every_shared_model_loads(name):
    rec = read_reconstruction(model_path(name))
    scene = scene_from_reconstruction(rec)
    assert scene.num_observations == rec.compute_num_observations()
    assert scene.num_points == rec.num_points3D()
    # the scene's own projection agrees with the stored mean error (full camera model)
    rec.update_point_3d_errors()
    errs = cl.colmap_io.pixel_errors(rec, scene)
    assert np.isfinite(errs).all()
    # COLMAP's figure is the mean over points of each track's mean error
    per_point = np.bincount(scene.obs_point, errs) / np.bincount(scene.obs_point)
    assert per_point.mean() == pytest.approx(rec.compute_mean_reprojection_error(), rel=1e-6)


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_roundtrip_formats(tmp_path, fmt, outlier_scene):
    out = tmp_path / "m"
    write_reconstruction(outlier_scene.reconstruction, out, fmt)
    assert cl.colmap_io.detect_format(out) == fmt
    back = read_reconstruction(out)
    assert back.num_points3D() == outlier_scene.reconstruction.num_points3D()
    assert back.compute_num_observations() == outlier_scene.reconstruction.compute_num_observations()
    assert not list(tmp_path.glob(".m.tmp-*"))


@pytest.mark.parametrize("name,fmt_in", [("drone_indoor_tello", "bin"), ("table_ar_text", "txt")])
def test_real_model_with_injected_outliers(tmp_path, name, fmt_in):
    src = model_path(name)
    checksum = tree_checksum(src)
    rec = read_reconstruction(src)
    bad, chosen = inject(rec, 0.05, 25.0, seed=1)
    corrupted = tmp_path / "corrupted"
    write_reconstruction(bad, corrupted, fmt_in)
    out = tmp_path / "clean"
    res = cl.clean_model(corrupted, out)
    assert cl.colmap_io.detect_format(out) == fmt_in
    recall = len(pairs(chosen) & pairs(res.removed)) / len(chosen)
    assert recall >= 0.95
    # most genuine observations are kept
    genuine = res.counts["observations_before"] - len(chosen)
    assert len(pairs(res.removed) - pairs(chosen)) <= 0.10 * genuine
    # COLMAP 4 layout: rigs and frames survive; cameras unchanged
    cleaned = read_reconstruction(out)
    assert cleaned.num_rigs() == rec.num_rigs() and cleaned.num_frames() == rec.num_frames()
    for cid, cam in rec.cameras.items():
        np.testing.assert_array_equal(cleaned.cameras[cid].params, cam.params)
    # the frame is the input's: camera centres move little against the scene extent
    ids = sorted(rec.reg_image_ids())
    c_in = np.array([rec.images[i].projection_center() for i in ids])
    c_out = np.array([cleaned.images[i].projection_center() for i in ids])
    extent = np.linalg.norm(c_in - c_in.mean(0), axis=1).mean()
    assert np.median(np.linalg.norm(c_out - c_in, axis=1)) < 0.05 * extent
    assert tree_checksum(src) == checksum
    if name == "drone_indoor_tello":
        assert (out / "rigs.bin").exists() and (out / "frames.bin").exists()


def test_bulk_unpacking_equals_the_per_object_path(rig_scene, monkeypatch):
    """The 2D points read in bulk (COLMAP's binary writer) are the pycolmap objects' values, bit for bit;
    when that write fails, the per-object path gives the same scene."""
    from colmap_linf.colmap_io import adapter

    rec = pycolmap.Reconstruction(rig_scene.reconstruction)
    image_ids = np.array(sorted(rec.reg_image_ids()), dtype=np.int64)
    im = rec.images[int(image_ids[0])]
    im.points2D.append(pycolmap.Point2D(np.array([1.5, 2.5])))  # a 2D point without a 3D point
    rec.deregister_frame(rec.images[int(image_ids[-1])].frame_id)  # an unregistered image
    image_ids = np.array(sorted(rec.reg_image_ids()), dtype=np.int64)
    images = [rec.images[int(i)] for i in image_ids]
    records = adapter._binary_points2D(rec)  # the bulk read itself works (a silent fallback would hide it)
    assert sorted(records) == image_ids.tolist()
    assert [len(records[int(i)]) for i in image_ids] == [len(im.points2D) for im in images]
    bulk = adapter._observations(rec, image_ids, images)
    slow = adapter._observations_by_object(images)
    for a, b in zip(bulk, slow):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    scene = scene_from_reconstruction(rec)

    def fail(rec):
        raise OSError("no space left")

    monkeypatch.setattr(adapter, "_binary_points2D", fail)
    again = scene_from_reconstruction(rec)
    for name in ("obs_image", "obs_point", "obs_point2D_idx", "obs_xy", "obs_uv", "obs_norm_per_px"):
        assert np.array_equal(getattr(scene, name), getattr(again, name))
