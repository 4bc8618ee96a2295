"""The residual model reproduces the camera geometry exactly."""

import numpy as np
import pycolmap

from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.problem import build_residual_model, build_slack_lp
from colmap_linf.scene import connected_components, subset


def _model_at_input(scene, ref=0):
    fixed = np.zeros(scene.num_frames, bool)
    fixed[ref] = True
    model = build_residual_model(scene, fixed, scene.frame_translations)
    theta = model.layout.join(scene.frame_translations, scene.points)
    return model, theta


def test_residuals_match_projection(outlier_scene):
    scene = scene_from_reconstruction(outlier_scene.reconstruction)
    model, theta = _model_at_input(scene)
    r_model = model.residuals(theta)
    r_scene, z = scene.normalized_residuals()
    np.testing.assert_allclose(r_model, r_scene, atol=1e-12)
    np.testing.assert_allclose(model.depths(theta), z, rtol=1e-12)


def test_rig_residuals_match_pycolmap_projection(rig_scene):
    rec = rig_scene.reconstruction
    scene = scene_from_reconstruction(rec)
    assert np.abs(scene.sensor_translations).max() > 0  # the rig has a real baseline
    model, theta = _model_at_input(scene, ref=2)
    uv_model = scene.obs_uv - model.residuals(theta)
    # project with pycolmap's own cam_from_world poses, image by image
    for k, image_id in enumerate(scene.image_ids[:4]):
        image = rec.images[int(image_id)]
        sel = scene.obs_image == k
        X = scene.points[scene.obs_point[sel]]
        xc = np.array([image.cam_from_world() * x for x in X])
        np.testing.assert_allclose(uv_model[sel], xc[:, :2] / xc[:, 2:], atol=1e-10)


def test_rig_scale_column_is_homogeneous(rig_scene):
    scene = scene_from_reconstruction(rig_scene.reconstruction)
    fixed = np.zeros(scene.num_frames, bool)
    fixed[0] = True
    t = scene.frame_translations.copy()
    # put frame 0 at the origin by moving the world: X' = X + C0, translations t' = t - R C0 (rotations kept)
    C0 = scene.frame_centers()[0]
    t = t + np.einsum("fab,b->fa", scene.frame_rotations, C0)
    X = scene.points + C0
    model = build_residual_model(scene, fixed, np.zeros_like(t), rig_scale=True)
    assert model.layout.scale_column == model.num_variables - 1
    theta = model.layout.join(t, X)  # lambda = 1: the metric geometry
    r_scene, z = scene.normalized_residuals(t, X)
    np.testing.assert_allclose(model.residuals(theta), r_scene, atol=1e-10)
    # homogeneous: scaling everything, lambda included, changes no residual
    np.testing.assert_allclose(model.residuals(7.0 * theta), r_scene, atol=1e-10)
    assert np.all(model.b == 0) and np.all(model.d == 0)


def test_split_join_roundtrip(outlier_scene):
    scene = scene_from_reconstruction(outlier_scene.reconstruction)
    model, theta = _model_at_input(scene, ref=3)
    t, X = model.layout.split(theta, model.fixed_translations)
    np.testing.assert_allclose(X, scene.points)
    np.testing.assert_allclose(np.delete(t, 3, axis=0), np.delete(scene.frame_translations, 3, axis=0))
    assert model.layout.num_variables == 3 * (scene.num_frames - 1) + 3 * scene.num_points


def test_slack_lp_is_feasible_at_input_with_minimal_slacks(outlier_scene):
    scene = scene_from_reconstruction(outlier_scene.reconstruction)
    model, theta = _model_at_input(scene)
    sigma = 2.0 * scene.obs_norm_per_px
    scale = 1.0 / model.depths(theta).min()  # the gauge wants depths >= 1
    th = theta * scale
    num = np.abs(model.numerators(th)).max(axis=1)
    s = np.maximum(num - sigma * model.depths(th), 0)
    lp = build_slack_lp(model, sigma)
    x = np.concatenate([th, s])
    assert lp.violation(x) < 1e-9
    assert lp.violation(np.concatenate([th, s * 0.5])) > 0  # halving a positive slack breaks a row
    assert lp.A_ub.shape == (5 * scene.num_observations, model.num_variables + scene.num_observations)


def test_components_and_subset(outlier_scene):
    scene = scene_from_reconstruction(outlier_scene.reconstruction)
    n, labels = connected_components(scene)
    assert n == 1 and (labels == 0).all()
    # cut the graph: keep only observations of frames 0-2 for the first half of the points
    f = scene.obs_frame
    half = scene.obs_point < scene.num_points // 2
    mask = (half & (f <= 2)) | (~half & (f >= 5))
    n, labels = connected_components(scene, mask)
    assert n == 2
    assert (labels[[3, 4]] == -1).all()
    part = subset(scene, mask & (labels[f] == labels[0]))
    assert part.scene.num_frames == 3
    assert part.scene.num_points == scene.num_points // 2
    np.testing.assert_array_equal(part.scene.obs_xy, scene.obs_xy[part.observations])


def test_build_is_vectorized_for_large_models():
    # 2 frames, 200k points: if the builder looped per observation this would take minutes
    rng = np.random.default_rng(0)
    P = 200_000
    from colmap_linf.scene import Scene

    R = np.stack([np.eye(3), pycolmap.Rotation3d(np.array([0, 0.1, 0])).matrix()])
    scene = Scene(
        frame_ids=np.array([1, 2]), frame_rotations=R, frame_translations=np.array([[0, 0, 0], [1.0, 0, 0]]),
        image_ids=np.array([1, 2]), image_frame=np.array([0, 1]), image_camera_ids=np.array([1, 1]),
        sensor_rotations=np.tile(np.eye(3), (2, 1, 1)), sensor_translations=np.zeros((2, 3)),
        point_ids=np.arange(P), points=rng.normal(size=(P, 3)) + [0, 0, 10],
        obs_image=np.repeat([0, 1], P), obs_point=np.tile(np.arange(P), 2),
        obs_point2D_idx=np.tile(np.arange(P), 2), obs_xy=rng.normal(size=(2 * P, 2)),
        obs_uv=rng.normal(size=(2 * P, 2)) * 0.1, obs_norm_per_px=np.full(2 * P, 1e-3),
    )
    model = build_residual_model(scene, np.array([True, False]))
    assert model.A.shape == (4 * P, 3 + 3 * P)
    theta = model.layout.join(scene.frame_translations, scene.points)
    np.testing.assert_allclose(model.residuals(theta), scene.normalized_residuals()[0], atol=1e-10)
