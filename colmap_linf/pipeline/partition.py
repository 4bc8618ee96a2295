"""Partitioned cleaning: overlapping frame clusters cleaned as separate tasks, then merged.

For models whose single LP does not fit one machine. The recipe of
:func:`clean_partitioned`:

1. the covisibility graph of the frames (edge weight = shared 3D points) is
   cut by recursive spectral bisection into clusters of at most
   ``max_frames`` frames; each cluster then grows by the ``overlap`` fraction
   of its size with the outside frames most covisible with it;
2. each cluster's sub-model (its frames' observations of points it sees at
   least twice) is cleaned as one task (:func:`clean_cluster`: every connected
   component with :func:`colmap_linf.pipeline.component.solve_component`, aligned to the
   input frame: the same step as :func:`~colmap_linf.pipeline.clean.clean`);
3. the decisions are merged per observation (:func:`merge_decisions`; rule
   ``track`` by default: the cluster in which the observation's point has
   its longest track decides, an outlier vote wins ties); frame centres are
   averaged over the clusters that hold the frame (weighted by observations),
   points come from the cluster of their longest track;
4. one final pass on the merged model puts everything into one frame:
   ``ba`` a positions-only bundle adjustment of the kept observations
   (pycolmap), ``lp`` one L1 LP on the merged inliers (when it fits: it may
   remove a few more outliers), or ``none``.

Everything here but the final BA is numpy/scipy on :class:`~colmap_linf.scene.Scene` arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..log import logger
from ..parallel import SerialExecutor
from ..scene import Scene, connected_components, subset
from ..solvers import SolverOptions, get_backend
from .clean import on_folders, result_of, unpack
from .component import align_to_input, counts_over_the_model, needs_context, solve_component
from .options import CleanOptions, CleanResult, estimator_options, validate
from .removal import Removal, base_counts, decide_removal, write_back
from .threshold import threshold_in_force

MERGE_RULES = ("track", "any", "all")
FINAL_PASSES = ("ba", "lp", "none")


@dataclass
class PartitionOptions:
    """Options of :func:`clean_partitioned`; every field has a default."""

    max_frames: int = 40  # frames per cluster before the overlap is added
    overlap: float = 0.25  # each cluster grows by this fraction of its frames (the most covisible outside frames)
    merge_rule: str = "track"  # "track" (longest track decides), "any" (union of outliers), "all" (intersection)
    final_pass: str = "ba"  # "ba" (positions-only bundle adjustment), "lp" (one L1 LP on merged inliers), "none"
    ba_iterations: int = 100  # final bundle adjustment: iteration limit


# ---------------------------------------------------------------------------
# the graph and its partition


def covisibility(scene: Scene, obs_mask: np.ndarray | None = None) -> sp.csr_matrix:
    """(F, F) symmetric: number of 3D points seen by both frames (zero diagonal)."""
    mask = np.ones(scene.num_observations, bool) if obs_mask is None else obs_mask
    B = sp.csr_matrix((np.ones(int(mask.sum())), (scene.obs_frame[mask], scene.obs_point[mask])),
                      shape=(scene.num_frames, scene.num_points))
    B.data[:] = 1.0  # several images of one frame seeing one point count once
    W = (B @ B.T).tocsr()
    W.setdiag(0)
    W.eliminate_zeros()
    return W


def _fiedler(W: sp.csr_matrix) -> np.ndarray:
    """The second eigenvector of the normalized Laplacian of W (the spectral bisection direction)."""
    n = W.shape[0]
    deg = np.asarray(W.sum(axis=1)).ravel()
    dinv = 1.0 / np.sqrt(np.maximum(deg, 1e-12))
    L = sp.identity(n) - sp.diags(dinv) @ W @ sp.diags(dinv)
    if n <= 1500:
        _, vecs = np.linalg.eigh(L.toarray())
    else:
        from scipy.sparse.linalg import eigsh

        _, vecs = eigsh(L.tocsc(), k=2, sigma=-1e-3, which="LM")
    return vecs[:, 1] * dinv


def partition_frames(W: sp.csr_matrix, max_frames: int, frames: np.ndarray | None = None) -> list[np.ndarray]:
    """Disjoint clusters of at most ``max_frames`` frames (recursive spectral bisection at the median).

    ``frames``: the frames to split (default: every frame with a covisible neighbour or an observation).
    Connected components of the graph are split first.
    """
    if max_frames < 2:
        raise InputError("max_frames must be at least 2")
    frames = np.arange(W.shape[0]) if frames is None else np.asarray(frames)
    n_comp, labels = sp.csgraph.connected_components(W[frames][:, frames], directed=False)
    todo = [frames[labels == c] for c in range(n_comp)]
    out = []
    while todo:  # one iteration per cluster split
        part = todo.pop()
        if len(part) <= max_frames:
            out.append(np.sort(part))
            continue
        order = np.argsort(_fiedler(W[part][:, part]), kind="stable")
        half = len(part) // 2
        todo.extend([part[order[:half]], part[order[half:]]])
    out.sort(key=lambda c: int(c[0]))
    return out


def add_overlap(W: sp.csr_matrix, clusters: list[np.ndarray], overlap: float) -> list[np.ndarray]:
    """Each cluster plus the ``ceil(overlap * size)`` outside frames sharing the most points with it."""
    out = []
    F = W.shape[0]
    for core in clusters:  # one per cluster
        k = int(np.ceil(overlap * len(core)))
        inside = np.zeros(F, bool)
        inside[core] = True
        score = np.asarray(W[:, core].sum(axis=1)).ravel()
        score[inside] = 0
        cand = np.nonzero(score > 0)[0]
        extra = cand[np.argsort(-score[cand], kind="stable")[:k]]
        out.append(np.sort(np.concatenate([core, extra])))
    return out


def cluster_observations(scene: Scene, frames: np.ndarray, base_mask: np.ndarray) -> np.ndarray:
    """(N,) the cluster's sub-model: observations of its frames, of points it sees at least twice."""
    in_frames = np.zeros(scene.num_frames, bool)
    in_frames[frames] = True
    mask = base_mask & in_frames[scene.obs_frame]
    track = np.bincount(scene.obs_point[mask], minlength=scene.num_points)
    return mask & (track[scene.obs_point] >= 2)


# ---------------------------------------------------------------------------
# one cluster (the task)


@dataclass
class ClusterSolution:
    """Plain numpy result of one cluster, in the input's coordinate frame."""

    frame_centers: np.ndarray  # (F', 3), NaN where the frame was not solved
    points: np.ndarray  # (P', 3), NaN where the point was not solved
    outliers: np.ndarray  # (N',) bool
    solved_obs: np.ndarray  # (N',) bool: observations the cluster decided on
    records: list = field(default_factory=list)  # one per component
    seconds: float = 0.0


def clean_cluster(item: tuple[Scene, np.ndarray], estimator: str, est_options, solver: str,
                  solver_options: SolverOptions) -> ClusterSolution:
    """Clean one cluster ``(sub_scene, sigma_obs)``: every connected component with >= 2 frames."""
    t0 = time.perf_counter()
    sub, sigma = item
    C = np.full((sub.num_frames, 3), np.nan)
    X = np.full((sub.num_points, 3), np.nan)
    outliers = np.zeros(sub.num_observations, bool)
    solved = np.zeros(sub.num_observations, bool)
    n_comp, labels = connected_components(sub)
    records = []
    for comp in range(n_comp):  # one per component
        part = subset(sub, labels[sub.obs_frame] == comp)
        if part.scene.num_frames < 2:
            continue
        sol = solve_component((part.scene, sigma[part.observations]), estimator, est_options, solver, solver_options)
        C[part.frames] = part.scene.frame_centers(sol.frame_translations)
        X[part.points] = sol.points
        outliers[part.observations] = sol.outliers
        solved[part.observations] = True
        records.append({"frames": part.scene.num_frames, "observations": part.scene.num_observations,
                        **{k: v for k, v in sol.record.items() if np.isscalar(v)}})
    return ClusterSolution(C, X, outliers, solved, records, time.perf_counter() - t0)


# ---------------------------------------------------------------------------
# merging


def _pick_best(index: np.ndarray, score: np.ndarray, tiebreak: np.ndarray, size: int) -> np.ndarray:
    """For each target in ``range(size)``, the entry (row) with the highest (score, tiebreak); -1 if none."""
    order = np.lexsort((-tiebreak, -score, index))
    idx = index[order]
    first = np.ones(len(idx), bool)
    first[1:] = idx[1:] != idx[:-1]
    best = np.full(size, -1)
    best[idx[first]] = order[first]
    return best


def merge_decisions(num_obs: int, obs: np.ndarray, outlier: np.ndarray, track: np.ndarray,
                    rule: str = "track") -> tuple[np.ndarray, np.ndarray]:
    """One decision per observation from the clusters' entries.

    ``obs``, ``outlier``, ``track``: one entry per (cluster, observation) the
    cluster decided on: the parent observation index, its decision, and the
    length of its point's track in that cluster. Returns ``(outlier (N,),
    decided (N,))``; undecided observations are not outliers.
    """
    if rule not in MERGE_RULES:
        raise InputError(f"merge rule must be one of {', '.join(MERGE_RULES)}")
    votes = np.bincount(obs, minlength=num_obs)
    decided = votes > 0
    if rule == "any":
        return np.bincount(obs, weights=outlier, minlength=num_obs) > 0, decided
    if rule == "all":
        return decided & (np.bincount(obs, weights=outlier, minlength=num_obs) == votes), decided
    best = _pick_best(obs, track, outlier.astype(float), num_obs)
    out = np.zeros(num_obs, bool)
    out[decided] = outlier[best[decided]]
    return out, decided


# ---------------------------------------------------------------------------
# the pipeline


def _check_partitioned(options: CleanOptions, popts: PartitionOptions) -> None:
    """Refuse what the partitioned path does not do (rather than ignore it)."""
    if options.fix_cameras:
        raise InputError("fix_cameras (--fix-cameras) does not apply to partitioned cleaning: use clean")
    if options.refine or options.refine_intrinsics:
        raise InputError("refine (--refine) does not apply to partitioned cleaning: it has its own final pass")
    if options.decision == "refit" or options.decision_cameras is not None:
        raise InputError("--decision refit does not apply to partitioned cleaning (it needs the whole model): "
                         "clean-partitioned decides by the estimator's rule")
    if needs_context(options.estimator):
        raise InputError(f"estimator {options.estimator!r} does not apply to partitioned cleaning "
                         f"(it needs the whole model): use clean")
    count = counts_over_the_model(estimator_options(options))
    if count is not None:
        raise InputError(f"{count} counts over the whole model, which partitioned cleaning solves cluster by "
                         "cluster: use clean")
    if popts.final_pass not in FINAL_PASSES:
        raise InputError(f"final pass must be one of {', '.join(FINAL_PASSES)}")
    if popts.merge_rule not in MERGE_RULES:
        raise InputError(f"merge rule must be one of {', '.join(MERGE_RULES)}")
    if not 0 <= popts.overlap <= 1:
        raise InputError("overlap must be between 0 and 1")


def clean_partitioned(reconstruction, options: CleanOptions | None = None,
                      partition: PartitionOptions | None = None, executor=None) -> CleanResult:
    """Clean a ``pycolmap.Reconstruction`` cluster by cluster (tasks of ``executor``, None: serial), then merge."""
    options, popts = options or CleanOptions(), partition or PartitionOptions()
    validate(options)
    _check_partitioned(options, popts)
    executor = executor or SerialExecutor()
    t0 = time.perf_counter()
    model = unpack(reconstruction, options)
    scene, far, in_lp = model.scene, model.far, model.in_lp
    if scene.num_frames < 2:
        raise InputError(f"the model has {scene.num_frames} registered frame(s); at least 2 are needed")
    timings = {"unpack": time.perf_counter() - t0}
    threshold = threshold_in_force(scene, options)
    sigma_obs = threshold.sigma_px * scene.obs_norm_per_px  # one band for every cluster: the median camera's

    t1 = time.perf_counter()
    clusters = _clusters(scene, in_lp, popts)
    cores, parts = clusters.cores, clusters.parts
    timings["partition"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    get_backend(options.solver)
    solve = dict(estimator=options.estimator, est_options=estimator_options(options), solver=options.solver,
                 solver_options=SolverOptions(time_limit=options.time_limit))
    sols = executor.map(clean_cluster, [(p.scene, sigma_obs[p.observations]) for p in parts], **solve)
    timings["clusters"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    merged = _merge(scene, parts, sols, popts.merge_rule)
    timings["merge"] = time.perf_counter() - t3
    undecided = in_lp & ~merged.decided
    if undecided.any():
        logger.info("%d observations were in no cluster's sub-model (their point seen once per cluster): kept",
                    int(undecided.sum()))

    t4 = time.perf_counter()
    final = _final_pass(reconstruction, scene, merged, far, in_lp, sigma_obs, options, popts, executor, solve)
    removal, final_info = final.removal, final.info
    timings["final"] = time.perf_counter() - t4

    t5 = time.perf_counter()
    out, errors_after = write_back(reconstruction, scene, merged.frame_translations, merged.points, removal)
    timings["apply"] = time.perf_counter() - t5
    timings["total"] = time.perf_counter() - t0
    counts = {**base_counts(scene, removal, merged.outlier, far),
              "unsolved_points": int((merged.point_source < 0).sum() - far.sum()),
              "undecided_observations": int(undecided.sum())}
    return result_of(model, out, errors_after, removal.rows(scene), removal.removed_reasons(), removal.points,
                     threshold, options, counts=counts, timings=timings,
                     components=_cluster_records(parts, cores, sols),
                     estimator_info={"partition": {"clusters": len(parts), "max_frames": popts.max_frames,
                                                   "overlap": popts.overlap, "merge_rule": popts.merge_rule,
                                                   "observations_in_several_clusters": merged.shared_observations},
                                     "final": final_info})


class _Clusters(NamedTuple):
    cores: list  # the core frame clusters (frame indices)
    parts: list  # the clusters' sub-scenes (scene.subset) with their overlap


class _FinalPass(NamedTuple):
    removal: Removal  # what is removed from the merged model
    info: dict  # the final pass's figures


def _clusters(scene: Scene, in_lp: np.ndarray, popts: PartitionOptions) -> _Clusters:
    """The core frame clusters and the clusters' sub-scenes with their overlap."""
    W = covisibility(scene, in_lp)
    used = np.unique(scene.obs_frame[in_lp])
    cores = partition_frames(W, popts.max_frames, used)
    clusters = add_overlap(W, cores, popts.overlap)
    masks = [cluster_observations(scene, c, in_lp) for c in clusters]
    parts = [subset(scene, m) for m in masks if m.any()]
    logger.info("%d clusters of %d-%d frames (cores of at most %d, overlap %.0f%%)", len(parts),
                min(p.scene.num_frames for p in parts), max(p.scene.num_frames for p in parts), popts.max_frames,
                100 * popts.overlap)
    return _Clusters(cores, parts)


@dataclass
class Merged:
    """The clusters' results merged into one model (before the final pass)."""

    outlier: np.ndarray  # (N,) bool
    decided: np.ndarray  # (N,) bool: some cluster decided on the observation
    frame_translations: np.ndarray  # (F, 3): centres averaged over the clusters holding the frame
    points: np.ndarray  # (P, 3): from the cluster of the point's longest track
    point_source: np.ndarray  # (P,) the entry each point came from, -1 if none
    shared_observations: int  # observations decided on by more than one cluster


def _merge(scene: Scene, parts: list, sols: list, rule: str) -> Merged:
    """One decision per observation, one centre per frame, one position per point (see the module docstring)."""
    obs_e, out_e, track_e, fr_e, fc_e, fw_e, pt_e, px_e, pl_e = [], [], [], [], [], [], [], [], []
    for p, s in zip(parts, sols):  # one per cluster
        track = p.scene.track_lengths()
        obs_e.append(p.observations[s.solved_obs])
        out_e.append(s.outliers[s.solved_obs])
        track_e.append(track[p.scene.obs_point[s.solved_obs]])
        ok_f = np.all(np.isfinite(s.frame_centers), axis=1)
        fr_e.append(p.frames[ok_f])
        fc_e.append(s.frame_centers[ok_f])
        fw_e.append(np.bincount(p.scene.obs_frame, minlength=p.scene.num_frames)[ok_f])
        ok_p = np.all(np.isfinite(s.points), axis=1)
        pt_e.append(p.points[ok_p])
        px_e.append(s.points[ok_p])
        pl_e.append(track[ok_p])
    obs_e, out_e, track_e = np.concatenate(obs_e), np.concatenate(out_e), np.concatenate(track_e)
    outlier, decided = merge_decisions(scene.num_observations, obs_e, out_e, track_e, rule)
    fr_e, fc_e, fw_e = np.concatenate(fr_e), np.concatenate(fc_e), np.concatenate(fw_e).astype(float)
    wsum = np.bincount(fr_e, weights=fw_e, minlength=scene.num_frames)
    centers = scene.frame_centers().copy()
    has = wsum > 0
    for a in range(3):
        centers[has, a] = np.bincount(fr_e, weights=fw_e * fc_e[:, a], minlength=scene.num_frames)[has] / wsum[has]
    new_t = -np.einsum("fab,fb->fa", scene.frame_rotations, centers)
    pt_e, px_e, pl_e = np.concatenate(pt_e), np.concatenate(px_e), np.concatenate(pl_e)
    best = _pick_best(pt_e, pl_e.astype(float), np.zeros(len(pt_e)), scene.num_points)
    new_X = scene.points.copy()
    new_X[best >= 0] = px_e[best[best >= 0]]
    shared = int(np.sum(np.bincount(obs_e, minlength=scene.num_observations) > 1))
    return Merged(outlier, decided, new_t, new_X, best, shared)


def _final_pass(reconstruction, scene: Scene, merged: Merged, far: np.ndarray, in_lp: np.ndarray,
                sigma_obs: np.ndarray, options: CleanOptions, popts: PartitionOptions, executor,
                solve: dict) -> _FinalPass:
    """The final pass on the merged model (``popts.final_pass``), in place on ``merged``; the removal, figures."""
    info: dict = {"final_pass": popts.final_pass}
    if popts.final_pass == "lp":
        info["extra_outliers"] = _final_lp(scene, merged, in_lp, sigma_obs, executor, solve)
    removal = decide_removal(scene, merged.outlier, far & (options.far_points == "drop"), options.min_track_length)
    if popts.final_pass == "ba":
        from ..colmap_io.bundle_adjustment import refine_positions

        ba = refine_positions(reconstruction, scene, merged.frame_translations, merged.points, removal.observations,
                              removal.points, constant_points=far, max_iterations=popts.ba_iterations,
                              quiet=options.quiet_colmap)
        new_t, new_X = ba.frame_translations, ba.points
        info.update(ba.info)
        # back to the input frame: scale + translation of the centres (the BA gauge is arbitrary)
        frames_kept = np.unique(scene.obs_frame[~removal.observations])
        C = scene.frame_centers(new_t)
        align = align_to_input(C[frames_kept], scene.frame_centers()[frames_kept], allow_mirror=True)
        merged.frame_translations = align.translations(scene.frame_rotations, C)
        moved = ~far
        new_X[moved] = align.points(new_X[moved])
        merged.points = new_X
        info["scale"] = align.scale
    return _FinalPass(removal, info)


def _final_lp(scene: Scene, merged: Merged, in_lp: np.ndarray, sigma_obs: np.ndarray, executor, solve: dict) -> int:
    """One L1 LP per component of the merged inliers, in place on ``merged``; how many more outliers it found."""
    keep = in_lp & ~merged.outlier
    n_comp, labels = connected_components(scene, keep)
    fparts = [subset(scene, keep & (labels[scene.obs_frame] == c)) for c in range(n_comp)]
    fparts = [fp for fp in fparts if fp.scene.num_frames >= 2]
    fsols = executor.map(solve_component, [(fp.scene, sigma_obs[fp.observations]) for fp in fparts], **solve)
    extra = 0
    for fp, fs in zip(fparts, fsols):  # one per component
        merged.frame_translations[fp.frames] = fs.frame_translations
        merged.points[fp.points] = fs.points
        merged.outlier[fp.observations[fs.outliers]] = True
        extra += int(fs.outliers.sum())
    return extra


def _cluster_records(parts: list, cores: list, sols: list) -> list:
    return [{"cluster": k, "frames": p.scene.num_frames, "core_frames": len(c),
             "observations": p.scene.num_observations, "outliers": int(s.outliers.sum()),
             "seconds": s.seconds, "components": s.records}
            for k, (p, c, s) in enumerate(zip(parts, cores, sols))]


def clean_partitioned_model(input_path, output_path, options: CleanOptions | None = None,
                            partition: PartitionOptions | None = None, fmt: str | None = None,
                            overwrite: bool = False, executor=None) -> CleanResult:
    """Read a model folder, clean it partitioned (:func:`clean_partitioned`), write the result atomically."""
    options, popts = options or CleanOptions(), partition or PartitionOptions()
    validate(options)  # before reading: a refused option costs nothing
    _check_partitioned(options, popts)
    return on_folders(lambda rec: clean_partitioned(rec, options, popts, executor), input_path, output_path,
                      options, fmt, overwrite)
