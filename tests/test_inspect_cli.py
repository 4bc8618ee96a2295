"""inspect, clean --export-ply / --plots / --json / --quiet, and the progress hook."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from colmap_linf import progress
from colmap_linf.cli import cli
from colmap_linf.pipeline.clean import clean_model

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"


def run(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result


@pytest.fixture(scope="module")
def cleaned(tmp_path_factory):
    """The sample cleaned with a track-length limit that also deletes points, plus plots and PLY files.

    The refit stage tests with the estimator's cameras here, so that the cameras move and the plotted
    shifts are not all zero.
    """
    d = tmp_path_factory.mktemp("clean")
    r = run("clean", SAMPLE, "-o", d / "model", "--min-track-length", 11, "--plots", d / "plots",
            "--export-ply", d / "ply", "--decision-cameras", "estimate", "--json")
    assert r.exit_code == 0, r.output
    return d, json.loads(r.stdout)


# ----------------------------------------------------------------------------- independent numbers


def independent_stats(path: Path) -> dict:
    """Per-observation errors, depths, track lengths, angles with pycolmap loops (no colmap_linf code)."""
    rec = pycolmap.Reconstruction(str(path))
    errors, tracks, behind, narrow = [], [], 0, 0
    per_image = {i: 0 for i in rec.reg_image_ids()}
    for p in rec.points3D.values():
        tracks.append(p.track.length())
        rays = []
        for el in p.track.elements:
            im = rec.images[el.image_id]
            per_image[el.image_id] += 1
            xc = im.cam_from_world() * p.xyz
            rays.append((p.xyz - im.projection_center()) / np.linalg.norm(p.xyz - im.projection_center()))
            if xc[2] <= 0:
                behind += 1
                continue
            proj = im.camera.img_from_cam(xc[None, :])[0]
            errors.append(np.linalg.norm(proj - im.points2D[el.point2D_idx].xy))
        rays = np.array(rays)
        cos = np.clip(rays @ rays.T, -1, 1)
        narrow += np.degrees(np.arccos(cos.min())) < 0.5
    return {"errors": np.array(errors), "tracks": np.array(tracks), "behind": behind, "narrow": narrow,
            "per_image": per_image, "rec": rec}


def check_inspect(data: dict, ind: dict):
    rec = ind["rec"]
    assert data["images"]["total"] == rec.num_images()
    assert data["images"]["registered"] == rec.num_reg_images()
    assert data["points3D_total"] == rec.num_points3D()
    assert data["observations"] == int(ind["tracks"].sum())
    assert data["frames"]["total"] == rec.num_frames()
    assert data["camera_models"] == {"SIMPLE_RADIAL": 1}
    for q in (5, 25, 50, 75, 95, 99):
        assert data["track_length"][f"p{q}"] == pytest.approx(np.percentile(ind["tracks"], q))
        assert data["reprojection_error_px"][f"p{q}"] == pytest.approx(np.percentile(ind["errors"], q), rel=1e-6)
    assert data["reprojection_error_px"]["max"] == pytest.approx(ind["errors"].max(), rel=1e-6)
    assert data["reprojection_error_px"]["count"] == len(ind["errors"])
    assert data["behind_camera"]["observations"] == ind["behind"]
    assert data["small_triangulation_angle_points"] == ind["narrow"]


def test_inspect_json_matches_independent_numbers():
    r = run("inspect", SAMPLE, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    check_inspect(data, independent_stats(SAMPLE))
    assert data["warnings"] == []
    # the cached COLMAP errors are not what is reported: recomputed, and the sample's are the same model
    assert data["reprojection_error_px"]["mean"] == pytest.approx(
        independent_stats(SAMPLE)["errors"].mean(), rel=1e-6)


def test_inspect_warnings(tmp_path):
    """A point moved behind a camera, a point pushed to near infinity, an image left with 5 observations."""
    rec = pycolmap.Reconstruction(str(SAMPLE))
    ids = sorted(rec.point3D_ids())
    im1 = rec.images[1]
    # behind camera 1: mirror the point through the camera centre
    c = im1.projection_center()
    p = rec.points3D[ids[0]]
    p.xyz = c - 2.0 * (p.xyz - c)
    # near infinity along its first ray
    q = rec.points3D[ids[1]]
    el = q.track.elements[0]
    cq = rec.images[el.image_id].projection_center()
    q.xyz = cq + 1e7 * (q.xyz - cq)
    # image 2: keep only 5 observations
    im2 = rec.images[2]
    for idx in im2.get_observation_point2D_idxs()[5:]:
        rec.delete_observation(2, idx)
    model = tmp_path / "bad"
    model.mkdir()
    rec.write_binary(str(model))
    r = run("inspect", model, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    ind = independent_stats(model)
    assert ind["behind"] >= 1 and ind["narrow"] >= 1
    check_inspect(data, ind)
    kinds = {w["kind"]: w for w in data["warnings"]}
    assert kinds["behind_camera"]["observations"] == ind["behind"]
    assert kinds["small_triangulation_angle"]["points"] == ind["narrow"]
    few = [i for i, n in ind["per_image"].items() if n < 15]
    assert kinds["few_observations"]["images"] == len(few) == 1
    assert kinds["few_observations"]["names"] == [rec.images[2].name]
    # and the human output lists them
    human = run("inspect", model)
    assert human.exit_code == 0
    assert "behind their camera" in human.stdout and "fewer than 15" in human.stdout


def test_inspect_bad_input_one_line(tmp_path):
    r = run("inspect", tmp_path / "nope")
    assert r.exit_code != 0
    assert "does not exist" in r.stderr and "Traceback" not in r.output
    assert r.stdout == ""


# ----------------------------------------------------------------------------- clean extras


def test_clean_json_is_machine_readable(cleaned):
    d, data = cleaned
    rec_in = pycolmap.Reconstruction(str(SAMPLE))
    rec_out = pycolmap.Reconstruction(str(d / "model"))
    assert data["counts"]["points_after"] == rec_out.num_points3D()
    assert data["counts"]["removed_points"] == rec_in.num_points3D() - rec_out.num_points3D() > 0
    assert data["ply"]["kept"]["points"] == rec_out.num_points3D()
    assert set(data["plots"]) == {"reprojection_errors", "removed_per_image", "camera_shift"}


def test_ply_files_load_back(cleaned):
    plyfile = pytest.importorskip("plyfile")
    d, data = cleaned
    rec_in = pycolmap.Reconstruction(str(SAMPLE))
    rec_out = pycolmap.Reconstruction(str(d / "model"))
    kept = plyfile.PlyData.read(str(d / "ply" / "kept.ply"))
    removed = plyfile.PlyData.read(str(d / "ply" / "removed.ply"))
    assert not kept.text and kept.byte_order == "<"
    assert kept["vertex"].count == rec_out.num_points3D()
    gone = sorted(set(rec_in.point3D_ids()) - set(rec_out.point3D_ids()))
    assert removed["vertex"].count == len(gone) == data["counts"]["removed_points"]
    v = kept["vertex"]
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1)
    expect = np.array([rec_out.points3D[i].xyz for i in sorted(rec_out.point3D_ids())])
    np.testing.assert_allclose(xyz, expect)
    rv = removed["vertex"]
    np.testing.assert_allclose(np.stack([rv["x"], rv["y"], rv["z"]], 1),
                               np.array([rec_in.points3D[i].xyz for i in gone]))
    assert v["red"].dtype == np.uint8
    o3d = pytest.importorskip("open3d")
    pc = o3d.io.read_point_cloud(str(d / "ply" / "removed.ply"))
    assert len(pc.points) == len(gone) and pc.has_colors()


def test_plots_written(cleaned):
    image = pytest.importorskip("matplotlib.image")
    d, data = cleaned
    for name, path in data["plots"].items():
        img = image.imread(path)
        assert img.shape[0] > 100 and img.shape[1] > 100, name
        rgb = img[..., :3]
        assert (rgb < 0.9).any(axis=-1).mean() > 0.01, f"{name} is blank"


def test_plot_numbers(cleaned):
    """The numbers plotted: removed counts add up to the report, errors and shifts checked independently."""
    from colmap_linf.cli.plots import clean_plot_data
    from colmap_linf.colmap_io.model_view import model_view, observation_errors

    d, data = cleaned
    rec_in = pycolmap.Reconstruction(str(SAMPLE))
    rec_out = pycolmap.Reconstruction(str(d / "model"))
    removed_images = np.array([o["image_id"] for o in data["removed_observations"]])
    pd = clean_plot_data(model_view(rec_in), model_view(rec_out), observation_errors(rec_in),
                         observation_errors(rec_out), removed_images)
    assert pd.removed_per_image.sum() == len(data["removed_observations"]) == (
        data["counts"]["observations_before"] - data["counts"]["observations_after"])
    for k, image_id in enumerate(pd.image_ids):
        im_in, im_out = rec_in.images[image_id], rec_out.images[image_id]
        assert pd.removed_per_image[k] == im_in.num_points3D - im_out.num_points3D
        shift = np.linalg.norm(im_in.projection_center() - im_out.projection_center())
        assert pd.center_shift[k] == pytest.approx(shift, rel=1e-9, abs=1e-12)
    assert pd.center_shift.max() > 0
    assert len(pd.errors_before) == data["counts"]["observations_before"]
    assert len(pd.errors_after) == data["counts"]["observations_after"]
    assert np.sort(pd.errors_before) == pytest.approx(np.sort(independent_stats(SAMPLE)["errors"]), rel=1e-6)
    assert np.max(pd.errors_after) == pytest.approx(data["reprojection_error_px"]["after"]["max"], rel=1e-6)


def test_quiet_prints_nothing(tmp_path, capfd):
    r = run("clean", SAMPLE, "-o", tmp_path / "out", "--quiet", "--export-ply", tmp_path / "ply")
    assert r.exit_code == 0
    assert r.output == ""
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert (tmp_path / "ply" / "kept.ply").exists()
    r = run("inspect", SAMPLE, "-q")
    assert r.exit_code == 0 and r.output == ""


def test_default_output_is_a_table(tmp_path):
    r = run("clean", SAMPLE, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    assert "observations" in r.stdout and "┃" in r.stdout and "removed:" in r.stdout


# ----------------------------------------------------------------------------- progress hook


class Recorder(progress.Reporter):
    def __init__(self):
        self.events = []

    def begin(self, key, description, total):
        self.events.append(("begin", key, description))

    def advance(self, key, steps, note):
        self.events.append(("step", key, note))

    def end(self, key):
        self.events.append(("end", key, None))


def test_progress_hook_reports_stages_and_solver_steps(tmp_path):
    rec = Recorder()
    with progress.reporting(rec):
        clean_model(SAMPLE, tmp_path / "out")
    assert isinstance(progress.get_reporter(), progress.Reporter)
    assert progress.get_reporter() is not rec
    begins = {k: d for e, k, d in rec.events if e == "begin"}
    ends = [k for e, k, _ in rec.events if e == "end"]
    assert sorted(begins) == sorted(ends)
    names = list(begins.values())
    for stage in ("reading model", "cleaning", "writing model", "building residual model"):
        assert stage in names
    clean_key = next(k for k, d in begins.items() if d == "cleaning")
    steps = [n for e, k, n in rec.events if e == "step"]
    assert any("LP" in n for n in steps)
    # steps belong to the innermost running stage, which is inside "cleaning"
    i0 = rec.events.index(("begin", clean_key, "cleaning"))
    i1 = rec.events.index(("end", clean_key, None))
    assert all(i0 < i < i1 for i, e in enumerate(rec.events) if e[0] == "step")


def test_unwritable_extras_fail_before_anything_is_written(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = run("clean", SAMPLE, "-o", tmp_path / "out", "--plots", blocker / "plots")
    assert r.exit_code != 0
    assert "cannot create" in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_inspect_model_without_points(tmp_path):
    rec = pycolmap.Reconstruction(str(SAMPLE))
    for pid in list(rec.point3D_ids()):
        rec.delete_point3D(pid)
    rec.write_binary(str(tmp_path))
    r = run("inspect", tmp_path, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["observations"] == 0 and data["points3D_total"] == 0
    assert data["images"]["registered"] == rec.num_reg_images() == 12
    assert [w["kind"] for w in data["warnings"]] == ["empty"]
