"""GLOMAP baseline (benchmarks.baselines.glomap_positioning): it runs, keeps every image, stays in the input frame,
and removes injected gross observations.

Centre bound: largest distance between a camera centre after the similarity
back to the input and the input's centre, divided by the scene radius (mean
distance of the input centres to their centroid).
"""

import numpy as np
import pytest

from colmap_linf.benchmarks import baselines
from colmap_linf.colmap_io import apply_solution, image_centers_by_id, read_reconstruction, scene_from_reconstruction
from colmap_linf.datasets.synthetic import make_scene, perturb_observations

from conftest import model_path, pairs

pytestmark = pytest.mark.skipif(not baselines.glomap_available(), reason="pycolmap has no run_global_positioning")


def _centre_error(out, ref) -> float:
    """Largest centre distance to ``ref`` (image_id -> centre) over the scene radius."""
    est = image_centers_by_id(out)
    ids = sorted(ref)
    c = np.array([est[i] for i in ids])
    r = np.array([ref[i] for i in ids])
    return float(np.max(np.linalg.norm(c - r, axis=1)) / np.mean(np.linalg.norm(r - r.mean(axis=0), axis=1)))


def _truncate_tracks(rec, every: int = 3):
    """A copy with every ``every``-th point cut down to its first two observations (2-view tracks)."""
    sc = scene_from_reconstruction(rec)
    order = np.lexsort((np.arange(sc.num_observations), sc.obs_point))
    rank = np.empty(sc.num_observations, np.int64)
    start = np.searchsorted(sc.obs_point[order], np.arange(sc.num_points))
    rank[order] = np.arange(sc.num_observations) - start[sc.obs_point[order]]
    cut = (sc.obs_point % every == 0) & (rank >= 2)
    return apply_solution(rec, sc, sc.frame_translations, sc.points, cut, np.zeros(sc.num_points, bool))


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 3.0]
    s, R2, t = baselines.umeyama(src, dst)
    assert s == pytest.approx(2.5, rel=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-9)


def test_glomap_synthetic_with_two_view_tracks():
    """10% gross outliers (>= 20 px), a third of the points seen in only two images."""
    s = make_scene(num_frames=10, num_points=300, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0, seed=3)
    rec = _truncate_tracks(s.reconstruction)
    sc = scene_from_reconstruction(rec)
    views = baselines._track_views(sc)
    assert (views == 2).sum() >= 90 and (views >= 3).sum() >= 190
    outliers = pairs(s.outliers) & pairs(baselines.observation_pairs(rec))
    ref = image_centers_by_id(rec)
    n_obs = rec.compute_num_observations()
    b = baselines.glomap_positioning(rec, seed=0)
    assert rec.compute_num_observations() == n_obs  # the input is not modified
    assert all(np.array_equal(c, ref[i]) for i, c in image_centers_by_id(rec).items())
    assert b.info["positioning_ok"] and b.info["aligned"] and b.info["min_views"] == 3
    assert b.info["retriangulated"] == (views < 3).sum()
    assert b.info["registered"] == rec.num_reg_images() == len(ref)
    assert b.info["positioning_centre_error"] < 0.01
    assert _centre_error(b.reconstruction, ref) < 0.03  # measured 0.010 (seeds 3-5: 0.009-0.010)
    removed = pairs(b.removed)
    assert len(removed & outliers) / len(outliers) >= 0.95  # measured 0.995
    kept = 1 - len(removed - outliers) / (len(baselines.observation_pairs(rec)) - len(outliers))
    assert kept >= 0.65  # measured 0.70 (COLMAP's filter after a non-robust BA, as colmap_filter); 0.62 untriangulated
    # the 2-view points are triangulated from the new poses (left in the input's gauge, BA and the filter drop them all)
    two_view = set(sc.point_ids[views == 2].tolist())
    assert len(two_view & set(b.reconstruction.point3D_ids())) >= 0.7 * len(two_view)  # measured 85 of 100


def test_glomap_legacy_real_model():
    """bridge_drone_outdoor (legacy 3-file model, 2515 two-view tracks): 5% observations moved >= 20 px."""
    rec0 = read_reconstruction(model_path("bridge_drone_outdoor"))
    obs = baselines.observation_pairs(rec0)
    rng = np.random.default_rng(0)
    k = int(round(0.05 * len(obs)))
    idx = np.sort(rng.choice(len(obs), size=k, replace=False))
    off = rng.choice([-1.0, 1.0], size=(k, 2)) * (20.0 + 4.0 * rng.exponential(1.0, size=(k, 2)))
    rec = perturb_observations(rec0, obs[idx], off)
    bad = pairs(obs[idx])
    ref = image_centers_by_id(rec0)
    b = baselines.glomap_positioning(rec, seed=0)
    assert b.info["positioning_ok"] and b.info["aligned"], b.info
    assert b.info["registered"] == rec0.num_reg_images() == 25
    assert b.info["positioning_centre_error"] < 0.02  # GLOMAP's positions themselves
    # after BA: measured 0.25; COLMAP's own BA moves this model's centres 0.10 (clean) and 0.40 (this input)
    assert _centre_error(b.reconstruction, ref) < 0.35
    removed = pairs(b.removed)
    assert len(removed & bad) / k >= 0.95  # measured 0.97
    assert 1 - len(removed - bad) / (len(obs) - k) >= 0.8  # measured 0.86


@pytest.fixture(scope="module")
def two_view_rec():
    s = make_scene(num_frames=10, num_points=300, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0, seed=3)
    return _truncate_tracks(s.reconstruction)


def test_glomap_umeyama_fallback(two_view_rec, monkeypatch):
    """Without pycolmap.estimate_sim3d the numpy similarity gives the same frame."""
    import pycolmap

    ref = image_centers_by_id(two_view_rec)
    monkeypatch.setattr(pycolmap, "estimate_sim3d", lambda src, dst: None)
    b = baselines.glomap_positioning(two_view_rec, seed=0)
    assert b.info["aligned"]
    assert _centre_error(b.reconstruction, ref) < 0.03


def test_glomap_reports_its_error(two_view_rec, monkeypatch):
    """A positioner that throws: positioning_ok False, GLOMAP's message in info, nothing removed, input returned."""
    import pycolmap

    def boom(opts, graph, rec):
        raise RuntimeError("Check failed: something in GLOMAP")

    monkeypatch.setattr(pycolmap, "run_global_positioning", boom)
    b = baselines.glomap_positioning(two_view_rec, seed=0)
    assert not b.info["positioning_ok"] and "Check failed: something in GLOMAP" in b.info["error"]
    assert len(b.removed) == 0
    assert b.reconstruction.compute_num_observations() == two_view_rec.compute_num_observations()


def test_glomap_only_two_view_tracks():
    """Every track of two views: no image would be placed with GLOMAP's 3-view tracks, so all tracks are used."""
    s = make_scene(num_frames=8, num_points=400, noise_px=0.5, outlier_ratio=0.0, track_length=2, seed=6)
    ref = image_centers_by_id(s.reconstruction)
    b = baselines.glomap_positioning(s.reconstruction, seed=0)
    assert b.info["positioning_ok"] and b.info["min_views"] == 2 and b.info["retriangulated"] == 0
    assert b.info["registered"] == len(ref)
    assert b.info["positioning_centre_error"] < 0.005  # measured 0.0002-0.0008 (seeds 6-8)
    assert _centre_error(b.reconstruction, ref) < 0.01  # measured 0.0015-0.0020
