"""The CLI through click's CliRunner, including every bad input of the core issue."""

import json
import shutil
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from colmap_linf.cli import cli

from conftest import ROOT, pairs, tree_checksum

SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_clean_failure(result, out: Path, match: str):
    assert result.exit_code != 0
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("Error:") and any(m in lines[0] for m in match.split("|")), lines[0]
    assert "Traceback" not in result.output
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.tmp-*"))


@pytest.fixture()
def sample(tmp_path):
    dst = tmp_path / "in"
    shutil.copytree(SAMPLE / "sparse", dst)
    return dst


def test_clean_sample_scene_with_report(tmp_path, sample):
    checksum = tree_checksum(sample)
    out, report = tmp_path / "out", tmp_path / "r.json"
    res = run("clean", sample, "-o", out, "--report", report)
    assert res.exit_code == 0, res.output
    assert "removed:" in res.output and "observations" in res.output
    data = json.loads(report.read_text())
    truth = set(map(tuple, np.loadtxt(SAMPLE / "outliers.txt", dtype=int).tolist()))
    found = {(o["image_id"], o["point2D_idx"]) for o in data["removed_observations"] if o["reason"] == "outlier"}
    # the README's sample output: the removed set is exactly the 480 corrupted observations; the LP flagged
    # 495 and the refit stage gave the 15 genuine ones back; the kept observations fit better than the input
    removed = {(o["image_id"], o["point2D_idx"]) for o in data["removed_observations"]}
    assert found == removed == truth and len(truth) == 480
    assert data["decision"]["readmitted_by_stage2"] == 15 and data["counts"]["removed_by_stage2_only"] == 0
    err = data["reprojection_error_px"]
    assert err["after"]["median"] < err["before"]["median"] and err["after"]["max"] < 2.0
    assert data["counts"]["observations_after"] == data["counts"]["observations_before"] - len(
        data["removed_observations"])
    assert data["sigma_auto"] is True and data["sigma_px"] > 0
    written = pycolmap.Reconstruction(str(out))
    assert written.compute_num_observations() == data["counts"]["observations_after"]
    assert tree_checksum(sample) == checksum


def test_json_output_and_text_format(tmp_path, sample):
    out = tmp_path / "out"
    res = run("clean", sample, "-o", out, "--sigma", "2", "--format", "txt", "--json", "--solver", "highs")
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["sigma_px"] == 2.0 and not data["sigma_auto"]
    assert (out / "images.txt").exists() and not (out / "images.bin").exists()


def test_quiet_prints_nothing(tmp_path, sample):
    res = run("clean", sample, "-o", tmp_path / "out", "-q")
    assert res.exit_code == 0 and res.output == ""


def test_overwrite_replaces_existing_output(tmp_path, sample):
    out = tmp_path / "out"
    assert run("clean", sample, "-o", out).exit_code == 0
    (out / "stale.txt").write_text("old")
    res = run("clean", sample, "-o", out)
    assert_failure_keeps(res, out, "exists")
    res = run("clean", sample, "-o", out, "--overwrite", "--sigma", "2.5")
    assert res.exit_code == 0, res.output
    assert not (out / "stale.txt").exists() and (out / "points3D.bin").exists()


def assert_failure_keeps(result, out, match):
    assert result.exit_code != 0 and match in result.output and "Traceback" not in result.output
    assert out.exists()


def test_help_shows_examples():
    for args in (["--help"], ["clean", "--help"]):
        res = run(*args)
        assert res.exit_code == 0 and "Example" in res.output and "colmap-linf clean" in res.output


# ---------------------------------------------------------------- bad input
def _truncated_bin(tmp_path, sample):
    data = (sample / "points3D.bin").read_bytes()
    (sample / "points3D.bin").write_bytes(data[: len(data) // 3])
    return sample


def _garbled_txt(tmp_path, sample):
    txt = tmp_path / "txt"
    txt.mkdir()
    pycolmap.Reconstruction(str(sample)).write_text(str(txt))
    lines = (txt / "images.txt").read_text().splitlines()
    lines[6] = "this is not an image line"
    (txt / "images.txt").write_text("\n".join(lines))
    return txt


def _random_bytes(tmp_path, sample):
    rng = np.random.default_rng(0)
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        (sample / name).write_bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return sample


def _empty_model(tmp_path, sample):
    empty = tmp_path / "empty"
    empty.mkdir()
    pycolmap.Reconstruction().write_text(str(empty))
    return empty


def _one_image(tmp_path, sample):
    rec = pycolmap.Reconstruction(str(sample))
    for fid in sorted(rec.reg_frame_ids())[1:]:
        rec.deregister_frame(fid)
    one = tmp_path / "one"
    one.mkdir()
    rec.write_binary(str(one))
    return one


def _not_a_model(tmp_path, sample):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"\xff\xd8")
    return folder


def _empty_file(tmp_path, sample):
    (sample / "images.bin").write_bytes(b"")
    return sample


BAD_MODELS = {
    "missing folder": (lambda t, s: t / "nope", "does not exist"),
    "not a model": (_not_a_model, "not a COLMAP model"),
    "truncated bin": (_truncated_bin, "cannot read|truncated or corrupt"),
    "garbled txt": (_garbled_txt, "cannot read|truncated or corrupt"),
    "random bytes": (_random_bytes, "cannot read|truncated or corrupt"),
    "empty file": (_empty_file, "empty|truncated or corrupt"),
    "empty model": (_empty_model, "no registered images"),
    "one registered image": (_one_image, "at least 2"),
}


@pytest.mark.parametrize("case", sorted(BAD_MODELS))
def test_bad_models(tmp_path, sample, case):
    make, match = BAD_MODELS[case]
    model = make(tmp_path, sample)
    before = tree_checksum(model) if model.exists() else None
    out = tmp_path / "out"
    assert_clean_failure(run("clean", model, "-o", out), out, match)
    if before is not None:
        assert tree_checksum(model) == before


@pytest.mark.parametrize("sigma", ["0", "-1", "abc", "nan", "inf"])
def test_bad_sigma(tmp_path, sample, sigma):
    out = tmp_path / "out"
    res = run("clean", sample, "-o", out, "--sigma", sigma)
    assert res.exit_code == 2 and "--sigma" in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_output_equal_to_input_is_refused(sample):
    before = tree_checksum(sample)
    res = run("clean", sample, "-o", sample, "--overwrite")
    assert res.exit_code != 0 and "input folder" in res.output and "Traceback" not in res.output
    assert tree_checksum(sample) == before


def test_output_exists_without_overwrite(tmp_path, sample):
    out = tmp_path / "out"
    out.mkdir()
    res = run("clean", sample, "-o", out)
    assert res.exit_code != 0 and "--overwrite" in res.output and "Traceback" not in res.output
    assert list(out.iterdir()) == []


def test_solver_time_limit_writes_nothing(tmp_path, sample):
    out = tmp_path / "out"
    res = run("clean", sample, "-o", out, "--time-limit", "1e-6")
    assert_clean_failure(res, out, "time_limit")


def test_cli_removed_matches_library(tmp_path, sample):
    import colmap_linf as cl

    out, report = tmp_path / "out", tmp_path / "r.json"
    assert run("clean", sample, "-o", out, "--sigma", "2", "--report", report).exit_code == 0
    data = json.loads(report.read_text())
    lib = cl.clean(pycolmap.Reconstruction(str(sample)), cl.CleanOptions(sigma=2.0))
    assert {(o["image_id"], o["point2D_idx"]) for o in data["removed_observations"]} == pairs(lib.removed)


def test_the_command_line_fixes_the_allocator_thresholds_unless_the_user_set_them(monkeypatch):
    """main() calls memory.reuse_freed_memory once; that sets glibc's thresholds (True where mallopt exists)
    and leaves them to the user's MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ when either is set."""
    from colmap_linf import memory
    from colmap_linf.cli import main

    calls = []
    real = memory.reuse_freed_memory
    monkeypatch.setattr(memory, "reuse_freed_memory", lambda: calls.append(1) or True)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert calls == [1]
    if memory._mallopt is None:
        pytest.skip("no mallopt in this C library")
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    monkeypatch.delenv("GLIBC_TUNABLES", raising=False)
    assert real() is True
    for name, value in (("MALLOC_TRIM_THRESHOLD_", "1000000"), ("MALLOC_MMAP_THRESHOLD_", "1000000"),
                        ("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=1000000")):
        with monkeypatch.context() as m:
            m.setenv(name, value)
            assert real() is False, name
    assert real() is True
