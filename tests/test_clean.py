"""End-to-end cleaning on synthetic scenes with ground truth."""

import numpy as np
import pycolmap
import pytest
from est_helpers import centers, normalized_center_error

import colmap_linf as cl
from colmap_linf import RemovalReason
from colmap_linf.colmap_io import scene_from_reconstruction

from conftest import pairs


@pytest.fixture(scope="module")
def cleaned(outlier_scene):
    return cl.clean(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0))


def test_recall_and_precision_of_injected_outliers(outlier_scene, cleaned):
    truth = pairs(outlier_scene.outliers)
    found = pairs(cleaned.removed[cleaned.removed_reason == RemovalReason.OUTLIER])
    recall = len(truth & found) / len(truth)
    assert recall >= 0.95
    genuine = cleaned.counts["observations_before"] - len(truth)
    assert len(found - truth) <= 0.05 * genuine


def test_camera_centres_close_to_ground_truth(outlier_scene, cleaned):
    err_clean = normalized_center_error(centers(cleaned.reconstruction), centers(outlier_scene.truth))
    assert err_clean < 0.02


def test_output_in_input_frame(outlier_scene, cleaned):
    # kept cameras overlay the input: centres within 2% of the scene extent
    c_in = centers(outlier_scene.reconstruction)
    c_out = centers(cleaned.reconstruction)
    extent = np.linalg.norm(c_in - c_in.mean(0), axis=1).mean()
    assert np.abs(c_out - c_in).max() < 0.02 * extent
    # rotations are kept exactly
    for i in outlier_scene.reconstruction.reg_image_ids():
        r_in = outlier_scene.reconstruction.images[i].cam_from_world().rotation.matrix()
        r_out = cleaned.reconstruction.images[i].cam_from_world().rotation.matrix()
        np.testing.assert_allclose(r_in, r_out, atol=1e-12)


def test_kept_observations_within_bound(cleaned):
    # the LP bounds every kept coordinate residual by sigma (1 + factor); pixels via the full camera model
    rec = cleaned.reconstruction
    rec.update_point_3d_errors()
    scene = scene_from_reconstruction(rec)
    r, z = scene.normalized_residuals()
    r_px = np.abs(r).max(axis=1) / scene.obs_norm_per_px
    assert (z > 0).all()
    assert r_px.max() <= 2.0 * (1 + 0.25) * 1.01


def test_input_is_not_modified(outlier_scene):
    rec = outlier_scene.reconstruction
    before = (rec.num_points3D(), rec.compute_num_observations(),
              {i: rec.images[i].cam_from_world().translation.copy() for i in rec.reg_image_ids()})
    cl.clean(rec, cl.CleanOptions(sigma=2.0))
    after = (rec.num_points3D(), rec.compute_num_observations(),
             {i: rec.images[i].cam_from_world().translation for i in rec.reg_image_ids()})
    assert before[:2] == after[:2]
    for i in before[2]:
        np.testing.assert_array_equal(before[2][i], after[2][i])


def test_ids_names_and_references_consistent(outlier_scene, cleaned):
    out = cleaned.reconstruction
    rec = outlier_scene.reconstruction
    assert sorted(out.images) == sorted(rec.images)
    assert all(out.images[i].name == rec.images[i].name for i in rec.images)
    assert set(out.points3D) <= set(rec.points3D)
    # every track element points back at its point, and removed observations are cleared
    for pid, p in out.points3D.items():
        for el in p.track.elements:
            assert out.images[el.image_id].points2D[el.point2D_idx].point3D_id == pid
    for image_id, p2d, _ in cleaned.removed.tolist():
        assert not out.images[image_id].points2D[p2d].has_point3D()
    assert out.compute_num_observations() == cleaned.counts["observations_after"]


def test_no_outliers_removes_almost_nothing(clean_scene):
    res = cl.clean(clean_scene.reconstruction)  # sigma auto
    assert res.sigma_auto and 1.0 < res.sigma_px < 6.0
    assert res.counts["removed_outliers"] <= 0.01 * res.counts["observations_before"]


def test_auto_sigma_finds_outliers(outlier_scene):
    res = cl.clean(outlier_scene.reconstruction)
    # noise 0.5 px -> v about 0.5; the Gaussian part 4.29 v is below the mapper's 4 px, so tau = 4 px
    # and the LP band sigma = tau / (1 + 1/4)
    assert 0.4 < res.noise_px < 0.7
    thr = res.decision["threshold"]
    assert thr["threshold_px_min"] == thr["threshold_px_max"] == 4.0
    assert res.sigma_px == pytest.approx(4.0 / 1.25)
    recall = len(pairs(outlier_scene.outliers) & pairs(res.removed)) / len(outlier_scene.outliers)
    assert recall >= 0.95


def test_rigs_with_sensor_offsets(rig_scene):
    res = cl.clean(rig_scene.reconstruction, cl.CleanOptions(sigma=2.0))
    recall = len(pairs(rig_scene.outliers) & pairs(res.removed)) / len(rig_scene.outliers)
    assert recall >= 0.95
    # frames (rigs) keep their sensor_from_rig: compare image centres with ground truth
    err = normalized_center_error(centers(res.reconstruction), centers(rig_scene.truth))
    assert err < 0.02


def test_rig_with_small_metric_depths(rig_scene):
    # sensor offsets fix the scale: with every depth well below 1 unit, depth >= 1 must not be imposed
    rec = pycolmap.Reconstruction(rig_scene.reconstruction)
    rec.transform(pycolmap.Sim3d(0.01, pycolmap.Rotation3d(), np.zeros(3)))
    res = cl.clean(rec, cl.CleanOptions(sigma=2.0))
    truth, found = pairs(rig_scene.outliers), pairs(res.removed)
    assert len(truth & found) / len(truth) >= 0.95
    assert len(found - truth) <= 0.05 * (res.counts["observations_before"] - len(truth))


@pytest.mark.parametrize("solver", ["clarabel", "highs"])
def test_depth_weighted_pass_and_backends_agree(outlier_scene, solver):
    res = cl.clean(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0, depth_weighted=True, solver=solver))
    assert res.components[0]["passes"] == 2
    recall = len(pairs(outlier_scene.outliers) & pairs(res.removed)) / len(outlier_scene.outliers)
    assert recall >= 0.95


def test_backends_give_same_outliers(outlier_scene):
    a = cl.clean(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0, solver="clarabel"))
    b = cl.clean(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0, solver="highs"))
    assert a.components[0]["objective"] == pytest.approx(b.components[0]["objective"], rel=1e-6)
    sa, sb = pairs(a.removed), pairs(b.removed)
    assert len(sa ^ sb) <= 0.01 * len(sa)


def test_min_track_length_deletes_short_points(outlier_scene):
    res = cl.clean(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0, min_track_length=9))
    out = res.reconstruction
    assert min(p.track.length() for p in out.points3D.values()) >= 9
    assert res.counts["removed_points"] == outlier_scene.reconstruction.num_points3D() - out.num_points3D()
    assert res.counts["removed_points"] > 0


def test_far_points_kept_out_of_the_lp(outlier_scene):
    # push 5 points 1e5 scene units away along a ray of their first observation: almost no parallax
    rec = pycolmap.Reconstruction(outlier_scene.reconstruction)
    ids = sorted(rec.points3D)[:5]
    for pid in ids:
        el = rec.points3D[pid].track.elements[0]
        c = rec.images[el.image_id].projection_center()
        rec.points3D[pid].xyz = c + (rec.points3D[pid].xyz - c) * 1e5
    keep = cl.clean(rec, cl.CleanOptions(sigma=2.0, decision="estimator"))
    assert set(keep.far_point_ids.tolist()) == set(ids)
    for pid in ids:  # unchanged
        np.testing.assert_allclose(keep.reconstruction.points3D[pid].xyz, rec.points3D[pid].xyz)
    # the refit stage leaves them in place too, but tests their observations: pushed along the first ray,
    # a point no longer fits its other observations, which go (and with them the point: track < 2)
    refit = cl.clean(rec, cl.CleanOptions(sigma=2.0))
    assert set(refit.far_point_ids.tolist()) == set(ids)
    assert refit.decision["far_point_outliers"] >= 2 * len(ids)
    assert set(ids) <= set(refit.removed_point_ids.tolist())
    drop = cl.clean(rec, cl.CleanOptions(sigma=2.0, far_points="drop"))
    assert not any(drop.reconstruction.exists_point3D(p) for p in ids)
    assert set(ids) <= set(drop.removed_point_ids.tolist())


def _two_components(outlier_scene):
    # delete every observation that links frames {0..4} with frames {5..9}: two components
    rec = pycolmap.Reconstruction(outlier_scene.reconstruction)
    scene = scene_from_reconstruction(rec)
    half = scene.obs_point < scene.num_points // 2
    cut = (half & (scene.obs_frame >= 5)) | (~half & (scene.obs_frame < 5))
    for k in np.nonzero(cut)[0]:
        rec.delete_observation(int(scene.image_ids[scene.obs_image[k]]), int(scene.obs_point2D_idx[k]))
    return rec, scene, cut


def test_disconnected_components_each_solved(outlier_scene):
    rec, scene, cut = _two_components(outlier_scene)
    res = cl.clean(rec, cl.CleanOptions(sigma=2.0))
    solved = [c for c in res.components if c["status"] == "solved"]
    assert len(solved) == 2
    truth = pairs(outlier_scene.outliers) & pairs(np.stack(
        [scene.image_ids[scene.obs_image[~cut]], scene.obs_point2D_idx[~cut]], 1))
    assert len(truth & pairs(res.removed)) / len(truth) >= 0.95
    c_in, c_out = centers(rec), centers(res.reconstruction)
    extent = np.linalg.norm(c_in - c_in.mean(0), axis=1).mean()
    assert np.abs(c_out - c_in).max() < 0.05 * extent


@pytest.mark.parametrize("estimator, kw", [("kk", {"num_outliers": 20}), ("sh", {"max_removed": 20})])
def test_a_count_over_the_model_is_refused_on_several_components(outlier_scene, estimator, kw):
    """kk's num_outliers and sh's max_removed count over the whole model; its components are solved one by
    one, each of which would get the whole count (kk: 2 x 20), so clean refuses (with --fix-cameras the
    points are one problem: allowed)."""
    rec, _, _ = _two_components(outlier_scene)
    with pytest.raises(cl.InputError, match=r"counts over the whole model, but its 2 connected components "
                                            r"\(\d+, \d+ observations\)"):
        cl.clean(rec, cl.CleanOptions(sigma=2.0, estimator=estimator, estimator_options=kw))
    res = cl.clean(rec, cl.CleanOptions(sigma=2.0, estimator=estimator, estimator_options=kw, fix_cameras=True,
                                        decision="estimator"))
    assert 0 < res.counts["removed_by_stage1"] <= 20 + (8 if estimator == "sh" else 0)


def test_counts_over_the_model_are_those_of_kk_and_sh_only(outlier_scene):
    from colmap_linf.estimators.options import KKOptions, SHOptions, ShProxOptions
    from colmap_linf.pipeline.component import counts_over_the_model
    from colmap_linf.pipeline.partition import clean_partitioned

    assert counts_over_the_model(KKOptions(num_outliers=np.int64(3))) == "num_outliers (--num-outliers)"
    assert counts_over_the_model(KKOptions()) is None  # m = 0: no count
    assert counts_over_the_model(SHOptions(max_removed=np.int64(5))) == "max_removed (--max-removed)"
    assert counts_over_the_model(SHOptions()) is None
    assert counts_over_the_model(ShProxOptions(max_removed=1)) is None  # a fraction of each problem
    with pytest.raises(cl.InputError, match="partitioned cleaning solves cluster by cluster"):
        clean_partitioned(outlier_scene.reconstruction, cl.CleanOptions(sigma=2.0, estimator="kk",
                                                                        estimator_options={"num_outliers": 5}))


@pytest.mark.parametrize("bad", [{"sigma": -1.0}, {"sigma": "x"}, {"sigma": 0}, {"min_track_length": 1},
                                 {"estimator": "nope"}, {"far_points": "maybe"}, {"norm": "3"}])
def test_bad_options_are_input_errors(outlier_scene, bad):
    with pytest.raises(cl.InputError):
        cl.clean(outlier_scene.reconstruction, cl.CleanOptions(**bad))
