"""Dask paths: components as tasks, clean-many, partitioned cleaning (in-process LocalCluster, 2 workers)."""

from __future__ import annotations

import json

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from colmap_linf import RemovalReason, colmap_io  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402
from colmap_linf.datasets.testbeds import split_into_components  # noqa: E402
from colmap_linf.parallel import DaskExecutor  # noqa: E402
from colmap_linf.pipeline.batch import clean_many  # noqa: E402
from colmap_linf.pipeline.clean import clean  # noqa: E402
from colmap_linf.pipeline.options import CleanOptions  # noqa: E402
from colmap_linf.scene import connected_components  # noqa: E402


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def multi():
    s = make_scene(num_frames=12, num_points=400, outlier_ratio=0.1, seed=3)
    return split_into_components(s.reconstruction, 3)


def _arrays(rec):
    sc = colmap_io.scene_from_reconstruction(rec)
    return sc.frame_ids, sc.frame_translations, sc.point_ids, sc.points


def _strip(components):
    return [{k: v for k, v in c.items() if "seconds" not in k} for c in components]


def test_fix_cameras_point_groups_as_dask_tasks(client):
    s = make_scene(num_frames=6, num_points=300, outlier_ratio=0.1, seed=8)
    one = clean(s.reconstruction, CleanOptions(sigma=2.0, fix_cameras=True, points_per_task=10_000))
    serial = clean(s.reconstruction, CleanOptions(sigma=2.0, fix_cameras=True, points_per_task=70))
    with DaskExecutor(client=client) as ex:
        dask = clean(s.reconstruction, CleanOptions(sigma=2.0, fix_cameras=True, points_per_task=70), executor=ex)
    assert one.counts["components"] == 1 and serial.counts["components"] == 5
    truth = set(map(tuple, s.outliers.tolist()))
    assert len(truth & set(map(tuple, serial.removed[:, :2].tolist()))) / len(truth) >= 0.95
    for res in (serial, dask):  # the groups are independent problems: same decisions as one task
        np.testing.assert_array_equal(one.removed, res.removed)
    # an inlier point may sit anywhere in its sigma tube (the LP optimum is not unique), so positions
    # agree to the tube's width between groupings, and exactly between executors with the same grouping
    X1, Xs, Xd = (_arrays(r.reconstruction)[3] for r in (one, serial, dask))
    extent = np.linalg.norm(X1 - X1.mean(0), axis=1).mean()
    assert np.abs(X1 - Xs).max() < 1e-3 * extent
    np.testing.assert_allclose(Xs, Xd, rtol=0, atol=1e-12)
    # poses are kept bit-exactly
    np.testing.assert_array_equal(_arrays(s.reconstruction)[1], _arrays(dask.reconstruction)[1])


def test_components_as_dask_tasks_match_serial(client, multi):
    scene = colmap_io.scene_from_reconstruction(multi)
    assert connected_components(scene)[0] == 3
    serial = clean(multi, CleanOptions(sigma=2.0))
    with DaskExecutor(client=client) as ex:
        dask = clean(multi, CleanOptions(sigma=2.0), executor=ex)
    assert [c["status"] for c in dask.components] == ["solved"] * 3
    assert serial.num_removed_outliers > 0
    np.testing.assert_array_equal(serial.removed, dask.removed)
    np.testing.assert_array_equal(serial.removed_reason, dask.removed_reason)
    assert _strip(serial.components) == _strip(dask.components)
    fa, ta, pa, Xa = _arrays(serial.reconstruction)
    fb, tb, pb, Xb = _arrays(dask.reconstruction)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_allclose(ta, tb, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Xa, Xb, rtol=0, atol=1e-12)


def _write_models(root, seeds):
    paths = []
    for seed in seeds:
        s = make_scene(num_frames=8, num_points=200, outlier_ratio=0.1, seed=seed)
        p = root / "in" / f"m{seed}"
        colmap_io.write_reconstruction(s.reconstruction, p, "bin")
        paths.append(p)
    return paths


def test_clean_many_isolates_a_corrupt_model(client, tmp_path):
    good = _write_models(tmp_path, [1, 2])
    bad = tmp_path / "in" / "m_bad"
    bad.mkdir()
    for f in good[0].iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "points3D.bin").write_bytes((good[0] / "points3D.bin").read_bytes()[:100])  # truncated
    out = tmp_path / "out"
    with DaskExecutor(client=client) as ex:
        result = clean_many(str(tmp_path / "in" / "m*"), out, CleanOptions(sigma=2.0), executor=ex)
    status = {r["name"]: r["status"] for r in result.rows}
    assert status == {"m1": "ok", "m2": "ok", "m_bad": "failed"}
    assert "m_bad" in (out / "summary.md").read_text() and "2 of 3 models cleaned" in (out / "summary.md").read_text()
    assert json.loads((out / "m_bad" / "report.json").read_text())["status"] == "failed"
    assert not (out / "m_bad" / "sparse").exists()
    # each good model is exactly what a serial clean of it gives
    for p in good:
        serial = clean(colmap_io.read_reconstruction(p), CleanOptions(sigma=2.0))
        report = json.loads((out / p.name / "report.json").read_text())
        assert report["counts"] == serial.counts
        removed = sorted((r["image_id"], r["point2D_idx"]) for r in report["removed_observations"])
        assert removed == sorted(map(tuple, serial.removed[:, :2].tolist()))
        np.testing.assert_allclose(_arrays(colmap_io.read_reconstruction(out / p.name / "sparse"))[3],
                                   _arrays(serial.reconstruction)[3], rtol=0, atol=1e-9)
    assert json.loads((out / "summary.json").read_text())[0]["name"] == "m1"


def test_clean_many_cli_exit_status(tmp_path):
    from click.testing import CliRunner

    from colmap_linf.cli import cli

    _write_models(tmp_path, [4])
    bad = tmp_path / "in" / "m_empty"
    bad.mkdir()
    res = CliRunner().invoke(cli, ["clean-many", str(tmp_path / "in" / "m*"), "-o", str(tmp_path / "out"),
                                   "--workers", "1", "--sigma", "2"])
    assert res.exit_code == 1
    assert "1 of 2 models cleaned" in res.output
    assert (tmp_path / "out" / "m4" / "sparse" / "points3D.bin").is_file()
    res = CliRunner().invoke(cli, ["clean-many", str(tmp_path / "nothing*"), "-o", str(tmp_path / "o2")])
    assert res.exit_code != 0 and "no model folder matches" in res.output


# ---------------------------------------------------------------------------
# partitioned cleaning

from colmap_linf.pipeline.partition import (  # noqa: E402
    PartitionOptions,
    add_overlap,
    clean_partitioned,
    covisibility,
    merge_decisions,
    partition_frames,
)


def test_merge_rules_exact():
    # observation 0: two clusters disagree, the longer track (5) says outlier
    # observation 1: two clusters disagree, the longer track (6) says inlier
    # observation 2: one cluster, outlier; observation 3: in no cluster
    obs = np.array([0, 0, 1, 1, 2])
    out = np.array([True, False, True, False, True])
    track = np.array([5, 3, 2, 6, 4])
    o, d = merge_decisions(4, obs, out, track, "track")
    assert o.tolist() == [True, False, True, False] and d.tolist() == [True, True, True, False]
    assert merge_decisions(4, obs, out, track, "any")[0].tolist() == [True, True, True, False]
    assert merge_decisions(4, obs, out, track, "all")[0].tolist() == [False, False, True, False]
    # a tie in track length: the outlier vote wins
    tie = merge_decisions(1, np.array([0, 0]), np.array([False, True]), np.array([3, 3]), "track")[0]
    assert tie.tolist() == [True]


def test_partition_covers_frames_with_bounded_clusters():
    s = make_scene(num_frames=30, num_points=300, outlier_ratio=0.0, seed=5)
    scene = colmap_io.scene_from_reconstruction(s.reconstruction)
    W = covisibility(scene)
    cores = partition_frames(W, 7)
    allf = np.concatenate(cores)
    assert sorted(allf.tolist()) == list(range(scene.num_frames))  # disjoint cover
    assert sorted(len(c) for c in cores) == [4, 4, 4, 4, 7, 7]  # median bisection: 30 -> 15 -> 7 + 8 -> 7 + 4 + 4
    grown = add_overlap(W, cores, 0.25)
    for c, g in zip(cores, grown):
        assert set(c.tolist()) <= set(g.tolist()) and len(g) == len(c) + int(np.ceil(0.25 * len(c)))


def _quality(result, truth_rec, outliers):
    truth = set(map(tuple, outliers.tolist()))
    removed = set(map(tuple, result.removed[result.removed_reason == RemovalReason.OUTLIER][:, :2].tolist()))
    sc = colmap_io.scene_from_reconstruction(result.reconstruction)
    sc0 = colmap_io.scene_from_reconstruction(truth_rec)
    C, C0 = sc.frame_centers(), sc0.frame_centers()
    extent = np.median(np.linalg.norm(C0 - C0.mean(axis=0), axis=1))
    n_obs = result.counts["observations_before"]
    return (len(removed & truth) / len(truth), len(removed - truth) / (n_obs - len(truth)),
            float(np.median(np.linalg.norm(C - C0, axis=1)) / extent))


def test_partitioned_quality_within_bound_and_dask_identical(client):
    s = make_scene(num_frames=16, num_points=300, outlier_ratio=0.1, seed=3)
    opts = CleanOptions(sigma=2.0)
    popts = PartitionOptions(max_frames=6, overlap=0.25)
    full = clean(s.reconstruction, opts)
    part = clean_partitioned(s.reconstruction, opts, popts)
    assert part.estimator_info["partition"]["clusters"] == 4
    r0, fp0, c0 = _quality(full, s.truth, s.outliers)
    r1, fp1, c1 = _quality(part, s.truth, s.outliers)
    # the bound stated in docs/dask.md: recall within 1 point, false-positive rate within 3 points,
    # median camera-centre error (relative to the scene's extent) below 1e-3
    assert r1 >= r0 - 0.01
    assert fp1 <= fp0 + 0.03
    assert c1 < 1e-3
    with DaskExecutor(client=client) as ex:
        dpart = clean_partitioned(s.reconstruction, CleanOptions(sigma=2.0), popts, executor=ex)
    np.testing.assert_array_equal(part.removed, dpart.removed)
    np.testing.assert_allclose(_arrays(part.reconstruction)[3], _arrays(dpart.reconstruction)[3], rtol=0, atol=1e-9)
