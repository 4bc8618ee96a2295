"""The library entry point: ``clean(reconstruction, options) -> CleanResult``, and ``clean_model`` on folders.

:func:`clean` reads as its recipe: check the options; unpack the model into
numpy; choose the threshold of every observation; set aside the points the LP
cannot place; split the frame-point graph into parts; solve each part in its
own gauge and map it back to the input frame (:mod:`.component`); decide each
observation again against a fit that does not include it (:mod:`.decision`);
remove the outliers and the points left with too short tracks and write the
result into a copy of the input (:mod:`.removal`); optionally bundle-adjust
(:mod:`.refine`); report. The input reconstruction is never modified.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import colmap_io, progress
from ..errors import InputError
from ..log import logger
from ..memory import release_freed_memory
from ..scene import Scene
from ..solvers import get_backend
from . import decision, degenerate
from .component import Stage1, solve_components, split_components
from .options import CleanOptions, CleanResult, ReprojectionStats, estimator_options, validate
from .refine import Refined, refine_cleaned
from .removal import Removal, base_counts, decide_removal, write_back
from .threshold import ThresholdInForce, threshold_in_force


def clean(reconstruction, options: CleanOptions | None = None, executor=None) -> CleanResult:
    """Clean a ``pycolmap.Reconstruction``; returns a :class:`CleanResult` with a cleaned copy.

    ``executor`` runs the parts as tasks: None (serial) or a
    :class:`~colmap_linf.parallel.DaskExecutor`.
    """
    options = options or CleanOptions()
    validate(options)
    t0 = time.perf_counter()
    model = unpack(reconstruction, options)
    scene, far = model.scene, model.far
    timings = {"unpack": time.perf_counter() - t0}
    threshold = threshold_in_force(scene, options)
    est_options = estimator_options(options)
    parts = split_components(scene, model.in_lp, options, est_options)
    get_backend(options.solver)  # fail early on an unknown or missing backend
    stage1 = solve_components(reconstruction, scene, parts, threshold.sigma_obs, options, est_options, executor)
    timings.update(build=stage1.build_seconds, solve=stage1.solve_seconds)
    if not any(c.get("status") == "solved" for c in stage1.components):
        raise InputError(degenerate.why_nothing_solvable(scene, far, options.min_triangulation_angle,
                                                         stage1.components))

    t1 = time.perf_counter()
    decided = _decide(scene, stage1, far, threshold, options)
    if decided.stage == "refit":
        timings["decision"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    removal = decide_removal(scene, decided.outlier, far & (options.far_points == "drop"), options.min_track_length,
                             stage1.outlier)
    out, errors_after = write_back(reconstruction, scene, decided.frame_translations, decided.points, removal)
    timings["apply"] = time.perf_counter() - t2
    removed, removed_reason = removal.rows(scene), removal.removed_reasons()
    refine_info: dict = {}
    if options.refine:  # bundle adjustment of the inliers, then the outlier rule once more
        refined = _refine(out, scene, removal, removed, removed_reason, threshold, decided.tau_px, options)
        out, refine_info, errors_after = refined.reconstruction, refined.info, refined.errors_px
        removed, removed_reason = refined.removed, refined.reason
        timings["refine"] = refine_info["seconds"]
    timings["total"] = time.perf_counter() - t0

    counts = _counts(scene, removal, decided, far, stage1, len(parts.parts), len(removed_reason))
    _log_leftovers(counts, far, options, decided.stage)
    return result_of(model, out, errors_after, removed, removed_reason, removal.points, threshold, options,
                     counts=counts, timings=timings, components=stage1.components,
                     estimator_info=stage1.infos[0] if len(stage1.infos) == 1 else {"components": len(stage1.infos)},
                     refine=refine_info, decision=decided.info)


# ---------------------------------------------------------------------------
# the steps of clean (unpack and result_of are shared with partition.clean_partitioned)


@dataclass
class Unpacked:
    """The input as numpy, with what the LP cannot place."""

    scene: Scene
    errors_before: np.ndarray  # (N,) pixel errors of the input (full camera model)
    far: np.ndarray  # (P,) bool: points below the triangulation angle, kept out of the LP

    @property
    def in_lp(self) -> np.ndarray:
        """(N,) bool: the observations the LP sees."""
        return ~self.far[self.scene.obs_point]


def unpack(reconstruction, options: CleanOptions) -> Unpacked:
    """The reconstruction as a :class:`~colmap_linf.scene.Scene`, its errors, and its far points."""
    scene = colmap_io.scene_from_reconstruction(reconstruction)
    errors_before = colmap_io.pixel_errors(reconstruction, scene)
    far = np.degrees(scene.triangulation_angles()) < options.min_triangulation_angle
    return Unpacked(scene, errors_before, far)


def result_of(model: Unpacked, out, errors_after: np.ndarray, removed: np.ndarray, removed_reason: np.ndarray,
              removed_points: np.ndarray, threshold: ThresholdInForce, options: CleanOptions, **figures) -> CleanResult:
    """The :class:`CleanResult` of a clean; ``figures``: counts, timings, components and the other reports."""
    return CleanResult(
        reconstruction=out, removed=removed, removed_reason=removed_reason,
        removed_point_ids=model.scene.point_ids[removed_points], sigma_px=threshold.sigma_px,
        sigma_auto=options.sigma == "auto", noise_px=threshold.noise_px,
        before=ReprojectionStats.of(model.errors_before), after=ReprojectionStats.of(errors_after),
        far_point_ids=model.scene.point_ids[model.far], estimator=options.estimator, **figures)


@dataclass
class _Decided:
    """The final outlier decision and the geometry it was made under."""

    stage: str  # "refit" or "estimator"
    outlier: np.ndarray  # (N,) bool
    frame_translations: np.ndarray  # (F, 3)
    points: np.ndarray  # (P, 3)
    info: dict  # CleanResult.decision
    tau_px: np.ndarray  # (N,) the threshold each observation was decided with (the refit stage may lower it)


def _decide(scene: Scene, stage1: Stage1, far: np.ndarray, threshold: ThresholdInForce,
            options: CleanOptions) -> _Decided:
    """Stage 2 (decision "refit", the default): every observation decided against a fit that does not include it."""
    stage = options.decision or "refit"
    info = {"stage": stage, "threshold": threshold.rule.record()}
    outlier, t, X, tau = stage1.outlier, stage1.frame_translations, stage1.points, threshold.tau_px
    if stage == "refit":
        release_freed_memory()  # the solver's arrays, before the decision stage allocates its own
        recal = (decision.DecisionOptions(false_alarm=threshold.false_alarm,
                                          mapper_max_error_px=threshold.mapper_max_error)
                 if options.sigma == "auto" else None)
        refit = decision.refit_stage(scene, stage1.solved_obs, stage1.outlier, t, X, threshold.tau_px,
                                     options.decision_cameras or "auto", recal)
        outlier, t, X, tau = refit.outlier, refit.frame_translations, refit.points, refit.tau_px
        info.update(refit.info)
        if options.far_points == "keep" and far.any():  # kept out of the LP, but not out of the test
            outlier, info["far_point_outliers"] = decision.far_point_outliers(scene, far, stage1.solved_obs,
                                                                              outlier, t, refit.tau_px)
    info["removed_by_stage1"] = int(np.sum(outlier & stage1.outlier))
    info["removed_by_stage2_only"] = int(np.sum(outlier & ~stage1.outlier))
    info["readmitted_by_stage2"] = int(np.sum(stage1.outlier & ~outlier))
    return _Decided(stage, outlier, t, X, info, tau)


def _refine(out, scene: Scene, removal: Removal, removed: np.ndarray, removed_reason: np.ndarray,
            threshold: ThresholdInForce, tau_px: np.ndarray, options: CleanOptions) -> Refined:
    """``--refine``: BA of the cleaned model, the outlier rule once more; the removals of both steps.

    ``removal.points`` gains the points the refine step removed (the counts and the result read it). With
    sigma auto each camera keeps its threshold of the decision (``tau_px``: the smallest of its observations',
    i.e. the refit stage's recalibrated one where that lowered it).
    """
    per_camera = None
    if options.sigma == "auto":
        cams = scene.image_camera_ids[scene.obs_image]
        ids, inv = np.unique(cams, return_inverse=True)
        low = np.full(len(ids), np.inf)
        np.minimum.at(low, inv, tau_px)
        per_camera = {int(c): float(v) for c, v in zip(ids, low)}
    refined = refine_cleaned(out, threshold.sigma_px, threshold.factor, options.norm or "inf",
                             options.min_track_length, options.refine_intrinsics, quiet=options.quiet_colmap,
                             tau_px_per_camera=per_camera)
    removal.points = removal.points | ~np.isin(scene.point_ids, list(refined.reconstruction.point3D_ids()))
    info = refined.info
    logger.info("refine: mean error of kept observations %.3f -> %.3f px, %d more observations removed",
                info["error_px_before_ba"]["mean"], info["error_px_final"]["mean"], len(refined.removed))
    return Refined(refined.reconstruction, info, np.concatenate([removed, refined.removed]),
                   np.concatenate([removed_reason, refined.reason]).astype(np.int64), refined.errors_px)


def _counts(scene: Scene, removal: Removal, decided: _Decided, far: np.ndarray, stage1: Stage1, num_parts: int,
            num_removed: int) -> dict:
    """CleanResult.counts."""
    stages = {k: decided.info[k] for k in ("removed_by_stage1", "removed_by_stage2_only")}
    counts = base_counts(scene, removal, decided.outlier, far, stages)
    counts["observations_after"] = int(scene.num_observations - num_removed)  # --refine removes more
    return {
        **counts, "unsolved_points": int(stage1.unsolved_points.sum()), "components": num_parts,
        "skipped_components": sum(c.get("status") != "solved" for c in stage1.components),
        "frames_without_observations": int(degenerate.frames_without_observations(scene).sum()),
        "repeated_in_image": degenerate.repeated_in_image(scene),
    }


def _log_leftovers(counts: dict, far: np.ndarray, options: CleanOptions, stage: str) -> None:
    if counts["unsolved_points"]:
        logger.warning("%d points in %d skipped component(s) were left as they were (see the report's components)",
                       counts["unsolved_points"], counts["skipped_components"])
    if far.any():
        logger.info("%d points below %.2f deg triangulation angle were %s", int(far.sum()),
                    options.min_triangulation_angle,
                    "dropped" if options.far_points == "drop" else
                    "kept out of the LP, left in place"
                    + (" and their observations tested" if stage == "refit" else ""))


# ---------------------------------------------------------------------------
# on model folders


def checked_paths(input_path, output_path, fmt: str | None, overwrite: bool) -> tuple[Path, Path, str]:
    """(source, destination, input format): refuses an output that exists, is or holds the input, a bad format."""
    src, dst = Path(input_path), Path(output_path)
    in_fmt = colmap_io.detect_format(src)
    colmap_io.check_output_path(src, dst, overwrite)  # not the input, not inside it, not containing it
    if dst.exists() and not overwrite:
        raise InputError(f"output folder {str(dst)!r} exists (use --overwrite to replace it)")
    if fmt not in (None, "bin", "txt"):
        raise InputError("format must be 'bin' or 'txt'")
    return src, dst, in_fmt


def on_folders(run, input_path, output_path, options: CleanOptions, fmt: str | None, overwrite: bool) -> CleanResult:
    """Read a model folder, ``run(reconstruction)`` it, write the result (atomically) to ``output_path``."""
    src, dst, in_fmt = checked_paths(input_path, output_path, fmt, overwrite)
    t0 = time.perf_counter()
    with progress.stage("reading model"):
        rec = colmap_io.read_reconstruction(src, quiet=options.quiet_colmap)
    t_read = time.perf_counter() - t0
    with progress.stage("cleaning"):
        result = run(rec)
    t1 = time.perf_counter()
    with progress.stage("writing model"):
        colmap_io.write_reconstruction(result.reconstruction, dst, fmt or in_fmt, overwrite=overwrite,
                                       quiet=options.quiet_colmap)
    result.timings = {"read": t_read, **result.timings, "write": time.perf_counter() - t1}
    result.timings["total"] = result.timings["read"] + result.timings["total"] + result.timings["write"]
    return result


def clean_model(input_path, output_path, options: CleanOptions | None = None, fmt: str | None = None,
                overwrite: bool = False, executor=None) -> CleanResult:
    """Read a model folder, clean it (:func:`clean`), write the result (atomically) to ``output_path``."""
    options = options or CleanOptions()
    validate(options)  # before reading: a refused option costs nothing
    return on_folders(lambda rec: clean(rec, options, executor), input_path, output_path, options, fmt, overwrite)
