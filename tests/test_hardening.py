"""Issue 7: malformed input, degenerate geometry, data safety, limits, determinism."""

from __future__ import annotations

import json
import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harden_helpers import (  # noqa: E402
    ROOT,
    assert_refused,
    bounded_observations_ok,
    copy_model,
    crop_model,
    look_at,
    real_model,
    reproject,
    split_components,
    tree_checksums,
)

from colmap_linf import CleanOptions, InputError, clean, clean_model  # noqa: E402
from colmap_linf.cli import cli  # noqa: E402
from colmap_linf.colmap_io import read_reconstruction, write_reconstruction  # noqa: E402
from colmap_linf.colmap_io.validate import check_binary_model  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402
from colmap_linf.pipeline.limits import estimate_lp_bytes, parse_size  # noqa: E402

SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"
KINECT = "kinect_indoor_handheld"  # one OPENCV camera, legacy layout: fixed byte offsets below
TEXT = "table_ar_text"


def small_model(folder: Path, seed: int = 1) -> Path:
    """A small synthetic model with gross outliers, written as binary (solves in well under a second)."""
    syn = make_scene(num_frames=6, num_points=150, noise_px=0.5, outlier_ratio=0.1, seed=seed)
    write_reconstruction(syn.reconstruction, folder)
    return folder


def cli_clean(*args):
    return CliRunner().invoke(cli, ["clean", *map(str, args)], catch_exceptions=False)


@pytest.fixture(scope="module")
def originals():
    """Checksums of the shared models before the module; verified unchanged after it."""
    names = (KINECT, TEXT, "drone_indoor_tello")
    before = {n: tree_checksums(real_model(n)) for n in names}
    yield
    for n in names:
        assert tree_checksums(real_model(n)) == before[n], f"{n} changed"


def _patch(path: Path, offset: int, fmt: str, value) -> None:
    b = bytearray(path.read_bytes())
    struct.pack_into(fmt, b, offset, value)
    path.write_bytes(bytes(b))


def _first_p2d_offset(images_bin: Path) -> int:
    b = images_bin.read_bytes()
    name_end = b.index(b"\0", 8 + 64)
    return name_end + 1 + 8  # after the name and the count of 2D points


def _first_track_offset() -> int:
    return 8 + 8 + 24 + 3 + 8 + 8  # count, id, xyz, rgb, error, track length


# (name, mutation(folder), words the one error line must contain)
BINARY_CASES = [
    ("nan_intrinsics", lambda d: _patch(d / "cameras.bin", 32, "<d", float("nan")), ["non-finite"]),
    ("inf_intrinsics", lambda d: _patch(d / "cameras.bin", 48, "<d", float("inf")), ["non-finite"]),
    ("zero_focal", lambda d: _patch(d / "cameras.bin", 32, "<d", 0.0), ["focal"]),
    ("negative_focal", lambda d: _patch(d / "cameras.bin", 40, "<d", -500.0), ["focal"]),
    ("unknown_model", lambda d: _patch(d / "cameras.bin", 12, "<i", 99), ["unknown camera model"]),
    ("nan_pose", lambda d: _patch(d / "images.bin", 8 + 4 + 32, "<d", float("nan")), ["pose"]),
    ("nan_keypoint", lambda d: _patch(d / "images.bin", _first_p2d_offset(d / "images.bin"), "<d", float("nan")),
     ["non-finite", "keypoint"]),
    ("inf_point", lambda d: _patch(d / "points3D.bin", 16, "<d", float("inf")), ["non-finite"]),
    ("track_missing_image", lambda d: _patch(d / "points3D.bin", _first_track_offset(), "<I", 987654),
     ["image 987654"]),
    ("track_missing_point2D", lambda d: _patch(d / "points3D.bin", _first_track_offset() + 4, "<I", 10**8),
     ["2d point"]),
    ("duplicate_camera_id", lambda d: _duplicate_camera(d / "cameras.bin"), ["duplicate camera"]),
    ("duplicate_point_id", lambda d: _duplicate_first_point(d / "points3D.bin"), ["duplicate 3d point"]),
    ("duplicate_image_id", lambda d: _duplicate_first_image(d / "images.bin"), ["duplicate image"]),
    ("images_points_disagree", lambda d: shutil.copy(real_model("dancingq_arc_video") / "points3D.bin",
                                                     d / "points3D.bin"), ["disagree"]),
    ("truncated_cameras", lambda d: _truncate(d / "cameras.bin", 0.5), ["truncated"]),
    ("truncated_images", lambda d: _truncate(d / "images.bin", 0.7), ["truncated"]),
    ("truncated_points", lambda d: _truncate(d / "points3D.bin", 0.5), ["truncated"]),
    ("empty_points", lambda d: (d / "points3D.bin").write_bytes(b""), ["empty"]),
    ("random_points", lambda d: _randomize(d / "points3D.bin"), ["points3D.bin"]),
    ("random_images", lambda d: _randomize(d / "images.bin"), ["images.bin"]),
    ("missing_file", lambda d: (d / "images.bin").unlink(), ["not a colmap model"]),
]


def _duplicate_camera(path: Path) -> None:
    b = path.read_bytes()
    rec = b[8:]
    path.write_bytes(struct.pack("<Q", 2) + rec + rec)


def _duplicate_first_point(path: Path) -> None:
    b = path.read_bytes()
    (n,) = struct.unpack_from("<Q", b, 0)
    (length,) = struct.unpack_from("<Q", b, 8 + 43)
    first = b[8:8 + 51 + 8 * length]
    path.write_bytes(struct.pack("<Q", n + 1) + first + b[8:])


def _duplicate_first_image(path: Path) -> None:
    b = path.read_bytes()
    (n,) = struct.unpack_from("<Q", b, 0)
    name_end = b.index(b"\0", 8 + 64)
    (m,) = struct.unpack_from("<Q", b, name_end + 1)
    first = b[8:name_end + 1 + 8 + 24 * m]
    path.write_bytes(struct.pack("<Q", n + 1) + first + b[8:])


def _truncate(path: Path, frac: float) -> None:
    b = path.read_bytes()
    path.write_bytes(b[: int(len(b) * frac)])


def _randomize(path: Path) -> None:
    n = path.stat().st_size
    path.write_bytes(np.random.default_rng(5).integers(0, 256, n, dtype=np.uint8).tobytes())


@pytest.fixture(scope="module")
def kinect_crop(tmp_path_factory):
    """The real kinect model cut to 8 frames (pycolmap writes it; one OPENCV camera: offsets above hold)."""
    return crop_model(real_model(KINECT), tmp_path_factory.mktemp("crop") / "kinect", 8, "bin")


@pytest.mark.parametrize("case", BINARY_CASES, ids=[c[0] for c in BINARY_CASES])
def test_malformed_binary_input_refused(case, tmp_path, originals, kinect_crop):
    name, mutate, words = case
    model = copy_model(kinect_crop, tmp_path / "model")
    mutate(model)
    before = tree_checksums(model)
    out = tmp_path / "out"
    assert_refused(cli_clean(model, "-o", out), out, *words)
    assert tree_checksums(model) == before


def _text_edit(path: Path, line_no: int, token: int, value: str) -> None:
    lines = path.read_text().split("\n")
    data = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    t = lines[data[line_no]].split()
    t[token] = value
    lines[data[line_no]] = " ".join(t)
    path.write_text("\n".join(lines))


TEXT_CASES = [
    ("negative_focal", lambda d: _text_edit(d / "cameras.txt", 0, 4, "-800"), ["focal"]),
    ("nan_point", lambda d: _text_edit(d / "points3D.txt", 0, 1, "nan"), ["cannot read"]),
    ("non_unit_quaternion", lambda d: _text_edit(d / "images.txt", 0, 1, "1.5"), ["quaternion", "not a rotation"]),
    ("unknown_model", lambda d: _text_edit(d / "cameras.txt", 0, 1, "NO_SUCH_MODEL"), ["cannot read"]),
    ("truncated_points_at_line", lambda d: _truncate_lines(d / "points3D.txt", 0.5), ["disagree"]),
    ("truncated_images_mid_line", lambda d: _truncate(d / "images.txt", 0.5), ["cannot read"]),
    ("empty_points", lambda d: (d / "points3D.txt").write_text(""), ["disagree"]),
    ("random_cameras", lambda d: _randomize(d / "cameras.txt"), ["cannot read"]),
]


def _truncate_lines(path: Path, frac: float) -> None:
    lines = path.read_text().split("\n")
    path.write_text("\n".join(lines[: int(len(lines) * frac)]) + "\n")


@pytest.mark.parametrize("case", TEXT_CASES, ids=[c[0] for c in TEXT_CASES])
def test_malformed_text_input_refused(case, tmp_path, originals):
    name, mutate, words = case
    model = copy_model(real_model(TEXT), tmp_path / "model")
    mutate(model)
    out = tmp_path / "out"
    assert_refused(cli_clean(model, "-o", out), out, *words)


def test_binary_walk_agrees_with_pycolmap_on_real_models():
    """The pre-read walk accepts every real binary model and counts what pycolmap reads."""
    for d in sorted(real_model(KINECT).parents[2].glob("*/sparse/0")):
        if not (d / "images.bin").is_file():
            continue
        s = check_binary_model(d)
        rec = pycolmap.Reconstruction(str(d))
        assert (s.cameras, s.images, s.points3D) == (rec.num_cameras(), rec.num_images(), rec.num_points3D())
        assert s.observations == rec.compute_num_observations()


# ---------------------------------------------------------------- degenerate geometry


def test_two_components_each_solved_in_own_gauge(tmp_path):
    syn = make_scene(num_frames=10, num_points=250, noise_px=0.5, outlier_ratio=0.08, seed=11)
    rec = syn.reconstruction
    fids = sorted(rec.reg_frame_ids())
    split_components(rec, [fids[:5], fids[5:]])
    res = clean(rec, CleanOptions())
    solved = [c for c in res.components if c["status"] == "solved"]
    assert len(solved) == 2 and res.counts["components"] == 2
    assert sorted(c["frames"] for c in solved) == [5, 5]
    assert len({c["reference_frame_id"] for c in solved}) == 2
    n, worst = bounded_observations_ok(res, rec, res.reconstruction, 0.25)
    assert n > 0.8 * res.counts["observations_after"]
    # outliers that survived the split are found in both components
    present = {(int(a), int(b)) for a, b in syn.outliers.tolist()
               if rec.images[int(a)].points2D[int(b)].has_point3D()}
    removed = {(int(a), int(b)) for a, b, _ in res.removed.tolist()}
    assert len(present & removed) >= 0.9 * len(present)


def test_single_frame_component_skipped_and_reported():
    syn = make_scene(num_frames=6, num_points=200, cameras_per_rig=2, noise_px=0.5, outlier_ratio=0.0, seed=4)
    rec = syn.reconstruction
    fids = sorted(rec.reg_frame_ids())
    split_components(rec, [fids[:-1], fids[-1:]])
    before = {p: rec.points3D[p].xyz.copy() for p in rec.point3D_ids()}
    last_images = [i for i in rec.reg_image_ids() if rec.images[i].frame_id == fids[-1]]
    lone = {p for p in rec.point3D_ids()
            if {e.image_id for e in rec.points3D[p].track.elements} <= set(last_images)}
    assert lone, "the construction must leave points seen only by the last frame"
    res = clean(rec, CleanOptions())
    skipped = [c for c in res.components if c["status"].startswith("skipped: one frame")]
    assert len(skipped) == 1 and skipped[0]["frame_ids"] == [fids[-1]]
    assert res.counts["unsolved_points"] == len(lone - set(res.far_point_ids.tolist())) > 0
    out = res.reconstruction
    for p in lone:
        np.testing.assert_array_equal(out.points3D[p].xyz, before[p])
    np.testing.assert_array_equal(out.frames[fids[-1]].rig_from_world.translation,
                                  rec.frames[fids[-1]].rig_from_world.translation)


def test_image_without_observations_kept_unchanged():
    syn = make_scene(num_frames=8, num_points=200, noise_px=0.5, outlier_ratio=0.05, seed=2)
    rec = syn.reconstruction
    iid = sorted(rec.reg_image_ids())[3]
    for idx in rec.images[iid].get_observation_point2D_idxs():
        if rec.images[iid].points2D[idx].has_point3D():
            rec.delete_observation(iid, idx)
    assert rec.images[iid].num_points3D == 0
    res = clean(rec, CleanOptions())
    assert res.counts["frames_without_observations"] == 1
    fid = rec.images[iid].frame_id
    np.testing.assert_array_equal(res.reconstruction.frames[fid].rig_from_world.translation,
                                  rec.frames[fid].rig_from_world.translation)
    bounded_observations_ok(res, rec, res.reconstruction, 0.25)


def test_pure_rotation_refused_with_reason(tmp_path):
    syn = make_scene(num_frames=6, num_points=150, noise_px=0.0, outlier_ratio=0.0, seed=3)
    rec = syn.reconstruction
    rng = np.random.default_rng(0)
    look_at(rec, {f: ([0.0, 0.0, -6.0], rng.normal(0, 0.3, 3)) for f in rec.reg_frame_ids()})
    reproject(rec, noise_px=0.5)
    model = tmp_path / "model"
    write_reconstruction(rec, model)
    out = tmp_path / "out"
    assert_refused(cli_clean(model, "-o", out), out, "pure rotation")


def test_collinear_camera_path_solved():
    syn = make_scene(num_frames=8, num_points=200, noise_px=0.0, outlier_ratio=0.0, seed=5)
    rec = syn.reconstruction
    fids = sorted(rec.reg_frame_ids())
    look_at(rec, {f: ([-3.0 + 6.0 * k / (len(fids) - 1), 0.0, -6.0], [0.0, 0.0, 0.0]) for k, f in enumerate(fids)})
    reproject(rec, noise_px=0.5, seed=1)
    res = clean(rec, CleanOptions())
    assert res.components[0]["camera_layout"] == "collinear"
    assert res.components[0]["status"] == "solved"
    assert res.num_removed_outliers <= 0.01 * res.counts["observations_before"]
    bounded_observations_ok(res, rec, res.reconstruction, 0.25)


def test_points_near_infinity_kept_out_and_unchanged():
    syn = make_scene(num_frames=8, num_points=200, noise_px=0.5, outlier_ratio=0.05, seed=6)
    rec = syn.reconstruction
    C = np.mean([rec.frames[f].rig_from_world.inverse().translation for f in rec.reg_frame_ids()], axis=0)
    moved = sorted(rec.point3D_ids())[:15]
    for p in moved:
        rec.points3D[p].xyz = C + 1e7 * (rec.points3D[p].xyz - C)
    reproject(rec, noise_px=0.5, seed=2)
    res = clean(rec, CleanOptions())
    assert set(moved) <= set(res.far_point_ids.tolist())
    for p in moved:
        np.testing.assert_array_equal(res.reconstruction.points3D[p].xyz, rec.points3D[p].xyz)
    bounded_observations_ok(res, rec, res.reconstruction, 0.25)


def test_point_seen_twice_in_one_image_counted_and_cleaned():
    """Real models have them (kinect: 437 in 6 frames); the LP treats them as two measurements."""
    rec = read_reconstruction(real_model("drone_indoor_tello"))
    for f in sorted(rec.reg_frame_ids())[6:]:
        rec.deregister_frame(f)
    res = clean(rec, CleanOptions())
    assert res.counts["repeated_in_image"] > 0
    bounded_observations_ok(res, rec, res.reconstruction, 0.25)


# ---------------------------------------------------------------- data safety


def test_read_only_input_unchanged_and_nothing_next_to_it(tmp_path, originals):
    model = small_model(tmp_path / "in" / "model")
    before = tree_checksums(model)
    for f in model.iterdir():
        f.chmod(0o444)
    model.chmod(0o555)
    siblings = sorted(p.name for p in model.parent.iterdir())
    out = tmp_path / "out" / "clean"
    try:
        res = cli_clean(model, "-o", out, "-q")
        assert res.exit_code == 0, res.stderr
    finally:
        model.chmod(0o755)
    assert tree_checksums(model) == before
    assert sorted(p.name for p in model.parent.iterdir()) == siblings
    assert sorted(p.name for p in out.parent.iterdir()) == ["clean"]
    assert read_reconstruction(out).num_reg_images() == read_reconstruction(model).num_reg_images()


def test_output_inside_input_or_containing_it_refused(tmp_path):
    model = copy_model(SAMPLE, tmp_path / "model")
    before = tree_checksums(model)
    assert_refused(cli_clean(model, "-o", tmp_path / "o", "--report", model / "r.json"), tmp_path / "o",
                   "report", "inside the input")
    assert_refused(cli_clean(model, "-o", model / "clean"), model / "clean", "inside the input")
    res = cli_clean(model, "-o", tmp_path, "--overwrite")
    assert res.exit_code != 0 and "delete the input" in res.stderr
    res = cli_clean(model, "-o", model, "--overwrite")
    assert res.exit_code != 0 and "is the input" in res.stderr
    assert tree_checksums(model) == before


def test_overwrite_replaces_only_after_success(tmp_path):
    model = small_model(tmp_path / "model")
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old output")
    res = cli_clean(model, "-o", out)
    assert res.exit_code != 0 and "exists" in res.stderr
    bad = copy_model(model, tmp_path / "bad")
    _truncate(bad / "points3D.bin", 0.5)
    res = cli_clean(bad, "-o", out, "--overwrite")
    assert res.exit_code != 0 and (out / "keep.txt").read_text() == "old output"
    res = cli_clean(model, "-o", out, "--overwrite", "-q")
    assert res.exit_code == 0
    assert not (out / "keep.txt").exists() and (out / "points3D.bin").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "model", "out"]


# ---------------------------------------------------------------- limits


def test_max_memory_refuses_before_building(tmp_path):
    model = copy_model(SAMPLE, tmp_path / "model")
    out = tmp_path / "out"
    assert_refused(cli_clean(model, "-o", out, "--max-memory", "10M"), out, "--max-memory", "--fix-cameras")
    n = read_reconstruction(model).compute_num_observations()
    assert estimate_lp_bytes(n, 12, 400) > 10 * 2**20
    assert_refused(cli_clean(model, "-o", out, "--max-memory", "lots"), out, "not understood")


def test_parse_size():
    assert parse_size("8G") == 8 * 2**30
    assert parse_size("512m") == 512 * 2**20
    assert parse_size("1.5GB") == int(1.5 * 2**30)
    assert parse_size(1000) == 1000
    with pytest.raises(InputError):
        parse_size("-3G")


def test_time_limit_gives_clean_error(tmp_path):
    model = small_model(tmp_path / "model")
    out = tmp_path / "out"
    assert_refused(cli_clean(model, "-o", out, "--time-limit", "0.0001"), out, "time_limit")


# ---------------------------------------------------------------- determinism


def _strip_timings(report: dict) -> dict:
    r = json.loads(json.dumps(report))
    r.pop("timings_s", None)
    r.pop("output", None)
    for c in r.get("components", []):
        c.pop("solver_seconds", None)
    return r


def test_same_input_same_bytes(tmp_path):
    model = small_model(tmp_path / "model", seed=8)
    outs = []
    for k in range(2):
        out, rep = tmp_path / f"out{k}", tmp_path / f"r{k}.json"
        assert cli_clean(model, "-o", out, "--report", rep, "-q").exit_code == 0
        outs.append((out, json.loads(rep.read_text())))
    (a, ra), (b, rb) = outs
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    for f in a.iterdir():
        assert f.read_bytes() == (b / f.name).read_bytes(), f.name
    assert _strip_timings(ra) == _strip_timings(rb)
    assert ra["counts"]["removed_outliers"] > 0


def test_clean_model_library_path_refuses_bad_input(tmp_path):
    bad = copy_model(SAMPLE, tmp_path / "bad")
    _truncate(bad / "images.bin", 0.3)
    with pytest.raises(InputError, match="truncated"):
        clean_model(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_rig_component_not_rescaled():
    """Found by the fuzzer: known sensor offsets fix the scale; rescaling the estimate broke the bound (1.78x)."""
    syn = make_scene(num_frames=2, num_points=15, cameras_per_rig=2, noise_px=0.5, outlier_ratio=0.1, seed=0)
    res = clean(syn.reconstruction, CleanOptions())
    assert res.components[0]["scale"] == 1.0
    bounded_observations_ok(res, syn.reconstruction, res.reconstruction, 0.25)
