"""The VGG importer: the paper's counts, and the geometry is unchanged by the skew-free remapping."""

import numpy as np
import pytest

from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction, write_reconstruction
from colmap_linf.datasets import vgg


@pytest.fixture(scope="module")
def dino(data_dir):
    return vgg.import_vgg(vgg.read_dinosaur(data_dir / "vgg_dinosaur"), points="dlt")


@pytest.fixture(scope="module")
def house(data_dir):
    return vgg.import_vgg(vgg.read_model_house(data_dir / "vgg_model_house"), points="truth")


def test_dinosaur_counts_match_the_paper(dino):
    rec = dino.reconstruction
    assert rec.num_points3D() == 4983
    assert rec.compute_num_observations() == 16432
    assert rec.num_reg_images() == 36
    assert len(dino.views.cameras) == 1  # one K for all 36 views


def test_model_house_counts(house):
    rec = house.reconstruction
    assert rec.num_points3D() == 672
    assert rec.compute_num_observations() == 2846
    assert rec.num_reg_images() == 10
    assert house.geometry_check["world_reflected"]  # the house P's see the scene through a mirror


def test_decomposition_reproduces_P(data_dir):
    d = vgg.read_model_house(data_dir / "vgg_model_house")
    for P in d.P:
        K, R, t, lam = vgg.decompose_projection(P)
        assert np.allclose(lam * K @ np.c_[R, t], P, atol=1e-9 * np.abs(P).max())
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.diag(K) > 0) and K[2, 2] == 1.0


@pytest.mark.parametrize("which", ["dino", "house"])
def test_geometry_unchanged_in_normalized_units(which, request):
    imp = request.getfixturevalue(which)
    chk = imp.geometry_check
    scale = chk["max_abs_residual_normalized"]
    assert scale > 1e-3  # there are real residuals to compare
    assert chk["max_abs_residual_difference_normalized"] < 1e-9 * max(scale, 1.0)
    assert chk["depth_sign_agrees"] and chk["in_front"] == chk["observations"]


def test_remap_keeps_rays_and_removes_skew(dino):
    v = dino.views
    assert abs(v.K[0, 0, 1]) > 10  # the dinosaur K has skew
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 700, size=(50, 2))
    view = np.zeros(50, int)
    xp = v.remap(view, xy)
    ray = lambda K, p: (np.linalg.inv(K) @ np.c_[p, np.ones(len(p))].T).T  # noqa: E731
    assert np.allclose(ray(v.K[0], xy), ray(v.K_pinhole[0], xp), atol=1e-13)
    assert v.K_pinhole[0, 0, 1] == 0.0


def test_written_model_reads_back_with_same_residuals(dino, tmp_path):
    write_reconstruction(dino.reconstruction, tmp_path / "m", "bin")
    back = read_reconstruction(tmp_path / "m")
    s0 = scene_from_reconstruction(dino.reconstruction)
    s1 = scene_from_reconstruction(back)
    r0, _ = s0.normalized_residuals()
    r1, _ = s1.normalized_residuals()
    assert np.allclose(r0, r1, atol=1e-12)
    # the real outliers the MANIFEST reports are still there (DLT points, original pixels)
    assert dino.geometry_check["reprojection_px_original"]["over_5px"] == 210
