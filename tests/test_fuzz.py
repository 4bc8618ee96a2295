"""Fuzzing (issue 7.3): corrupted real models and random degenerate scenes through ``clean_model``.

Each case ends in one of two ways, and nothing else is allowed:

* a clean error (:class:`~colmap_linf.errors.InputError`: the input is refused), with no output folder
  and no temporary folder left; a :class:`~colmap_linf.errors.SolverError` or a time-out on a model that
  passed the reader's checks is a failure;
* a clean result that passes its own checks: the output re-reads (pycolmap + the validators), ids are
  consistent with the input, and every kept observation of a solved component is within
  (1 + outlier_factor) x sigma after the final step.

In both cases the input folder is byte-identical afterwards and nothing appears next to it. Solver
calls run with a time limit, so no case can hang. A traceback (any other exception) or a crash fails the
test. The default run is bounded (derandomized, a fixed number of examples); set
``COLMAP_LINF_FUZZ_EXAMPLES=N`` for a longer random run, and ``COLMAP_LINF_FUZZ_LOG=file`` to append a
one-line outcome per case (docs/reliability.md records such a run).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harden_helpers import (  # noqa: E402,I001
    bounded_observations_ok, crop_model, look_at, real_model, reproject, split_components, tree_checksums)

from colmap_linf import CleanOptions, ColmapLinfError, InputError, clean_model  # noqa: E402
from colmap_linf.colmap_io import read_reconstruction, write_reconstruction  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402

LONG = int(os.environ.get("COLMAP_LINF_FUZZ_EXAMPLES", "0"))
LOG = os.environ.get("COLMAP_LINF_FUZZ_LOG")
FACTOR = 0.25
OUTCOMES: Counter = Counter()


def fuzz_settings(default: int):
    return settings(max_examples=LONG or default, deadline=None, derandomize=not LONG, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Small copies of real models: COLMAP 4 binary, legacy 3-file binary, text."""
    base = tmp_path_factory.mktemp("fuzz_sources")
    out = {
        "drone_bin": crop_model(real_model("drone_indoor_tello"), base / "drone", 6, "bin"),
        "kinect_legacy_bin": crop_model(real_model("kinect_indoor_handheld"), base / "kinect", 3, "bin"),
        "table_txt": crop_model(real_model("table_ar_text"), base / "table", 3, "txt"),
    }
    for name in ("rigs.bin", "frames.bin"):  # the legacy layout: pycolmap makes one rig/frame per image
        (out["kinect_legacy_bin"] / name).unlink()
    originals = {n: tree_checksums(real_model(n)) for n in ("drone_indoor_tello", "kinect_indoor_handheld",
                                                             "table_ar_text")}
    yield out
    for n, sums in originals.items():
        assert tree_checksums(real_model(n)) == sums


def run_case(model: Path, label: str) -> str:
    """Clean ``model`` into a fresh folder and check the outcome contract; returns the outcome."""
    before = tree_checksums(model)
    siblings = sorted(p.name for p in model.parent.iterdir())
    out_parent = Path(tempfile.mkdtemp(prefix="fuzz_out_"))
    out = out_parent / "clean"
    try:
        try:
            res = clean_model(model, out, CleanOptions(time_limit=20.0, max_memory="4G"))
        except InputError as exc:  # the model (or what is left of it) is unusable: refused
            outcome = "error: " + " ".join(str(exc).replace(str(model), "<model>").split()[:6])
            assert not out.exists()
        except ColmapLinfError as exc:  # a SolverError or a time-out on a model the reader accepted
            pytest.fail(f"{label}: not a clean error, the model was valid: {type(exc).__name__}: {exc}")
        else:
            out_rec = read_reconstruction(out)
            in_rec = read_reconstruction(model)
            n, worst = bounded_observations_ok(res, in_rec, out_rec, FACTOR)
            outcome = f"clean: {res.counts['removed_outliers']} outliers"
            outcome = "clean result" if n >= 0 else outcome
        assert sorted(p.name for p in out_parent.iterdir()) in ([], ["clean"])
        assert tree_checksums(model) == before
        assert sorted(p.name for p in model.parent.iterdir()) == siblings
    finally:
        shutil.rmtree(out_parent, ignore_errors=True)
    OUTCOMES[outcome] += 1
    if LOG:
        with open(LOG, "a") as f:
            f.write(f"{label}\t{outcome}\n")
    return outcome


MUTATIONS = ("truncate", "flip", "overwrite", "empty", "append", "duplicate_span", "delete_span")


@fuzz_settings(100)
@given(data=st.data())
def test_corrupted_real_models(sources, data, tmp_path_factory):
    src_name = data.draw(st.sampled_from(sorted(sources)), label="source")
    src = sources[src_name]
    fname = data.draw(st.sampled_from(sorted(p.name for p in src.iterdir())), label="file")
    kind = data.draw(st.sampled_from(MUTATIONS), label="mutation")
    case = Path(tempfile.mkdtemp(prefix="fuzz_in_", dir=tmp_path_factory.getbasetemp()))
    model = case / "model"
    shutil.copytree(src, model)
    path = model / fname
    b = bytearray(path.read_bytes())
    n = len(b)
    at = data.draw(st.integers(0, max(n - 1, 0)), label="offset")
    if kind == "truncate":
        b = b[:at]
    elif kind == "flip":
        for bit in data.draw(st.lists(st.integers(0, 8 * n - 1), min_size=1, max_size=16), label="bits"):
            b[bit // 8] ^= 1 << (bit % 8)
    elif kind == "overwrite":
        junk = data.draw(st.binary(min_size=1, max_size=64), label="junk")
        b[at:at + len(junk)] = junk
    elif kind == "empty":
        b = bytearray()
    elif kind == "append":
        b += data.draw(st.binary(min_size=1, max_size=64), label="junk")
    elif kind == "duplicate_span":
        ln = data.draw(st.integers(1, 256), label="length")
        b[at:at] = b[at:at + ln]
    else:
        ln = data.draw(st.integers(1, 256), label="length")
        del b[at:at + ln]
    path.write_bytes(bytes(b))
    run_case(model, f"{src_name}/{fname}/{kind}@{at}")
    shutil.rmtree(case, ignore_errors=True)


DEGENERACIES = ("split", "empty_image", "pure_rotation", "collinear", "far_points", "nan_keypoint",
                "zero_focal", "lone_frame", "outlier_storm", "tiny")


@fuzz_settings(50)
@given(num_frames=st.integers(2, 6), num_points=st.integers(15, 60), rig=st.sampled_from([1, 2]),
       outliers=st.sampled_from([0.0, 0.1, 0.3]), seed=st.integers(0, 10_000),
       degeneracies=st.lists(st.sampled_from(DEGENERACIES), max_size=3, unique=True),
       fmt=st.sampled_from(["bin", "txt"]))
def test_random_degenerate_scenes(num_frames, num_points, rig, outliers, seed, degeneracies, fmt,
                                  tmp_path_factory):
    rng = np.random.default_rng(seed)
    syn = make_scene(num_frames=num_frames, num_points=num_points, cameras_per_rig=rig, noise_px=0.5,
                     outlier_ratio=outliers, seed=seed)
    rec = syn.reconstruction
    fids = sorted(rec.reg_frame_ids())
    for d in degeneracies:
        if d == "pure_rotation":
            look_at(rec, {f: ([0.0, 0.0, -6.0], rng.normal(0, 0.3, 3)) for f in fids})
            reproject(rec, 0.5, seed)
        elif d == "collinear":
            look_at(rec, {f: ([-3 + 6 * k / max(len(fids) - 1, 1), 0, -6], [0, 0, 0]) for k, f in enumerate(fids)})
            reproject(rec, 0.5, seed)
        elif d == "far_points":
            for p in list(rec.point3D_ids())[: max(1, len(rec.point3D_ids()) // 4)]:
                rec.points3D[p].xyz = rec.points3D[p].xyz * 1e7
            reproject(rec, 0.5, seed)
        elif d in ("split", "lone_frame") and len(fids) >= 2:
            groups = [fids[: len(fids) // 2], fids[len(fids) // 2:]] if d == "split" else [fids[:-1], fids[-1:]]
            split_components(rec, groups)
        elif d == "empty_image":
            iid = sorted(rec.reg_image_ids())[int(rng.integers(rec.num_reg_images()))]
            for idx in rec.images[iid].get_observation_point2D_idxs():
                if rec.images[iid].points2D[idx].has_point3D():
                    rec.delete_observation(iid, idx)
        elif d == "nan_keypoint":
            iid = sorted(rec.reg_image_ids())[0]
            idxs = rec.images[iid].get_observation_point2D_idxs()
            if idxs:
                rec.images[iid].points2D[idxs[0]].xy = np.array([np.nan, 1.0])
        elif d == "zero_focal":
            cam = next(iter(rec.cameras.values()))
            params = np.asarray(cam.params, float)
            params[0] = 0.0
            cam.params = params
        elif d == "outlier_storm":
            for iid in rec.reg_image_ids():
                for idx in rec.images[iid].get_observation_point2D_idxs()[::2]:
                    p2 = rec.images[iid].points2D[idx]
                    p2.xy = p2.xy + rng.normal(0, 80, 2)
        elif d == "tiny":
            for p in list(rec.point3D_ids())[3:]:
                rec.delete_point3D(p)
    case = Path(tempfile.mkdtemp(prefix="fuzz_scene_", dir=tmp_path_factory.getbasetemp()))
    model = case / "model"
    try:
        write_reconstruction(rec, model, fmt)
    except ColmapLinfError:
        return
    run_case(model, f"scene/{num_frames}x{num_points}/rig{rig}/{'+'.join(degeneracies) or 'plain'}/{fmt}")
    shutil.rmtree(case, ignore_errors=True)


def test_fuzz_outcomes_seen():
    """Runs last in this module: both kinds of outcome occurred (the fuzzers reach past the reader)."""
    if not OUTCOMES:
        pytest.skip("run with the fuzz tests")
    assert any(k.startswith("clean") for k in OUTCOMES), OUTCOMES
    assert any(k.startswith("error") for k in OUTCOMES), OUTCOMES
    print(dict(OUTCOMES))
