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
from .options import CleanOptions, CleanResult, ReprojectionStats, estimator_options, outlier_factor, validate
from .removal import Removal, base_counts, decide_removal, write_back
from .threshold import choose_threshold


def clean(reconstruction, options: CleanOptions | None = None, executor=None) -> CleanResult:
    """Clean a ``pycolmap.Reconstruction``; returns a :class:`CleanResult` with a cleaned copy.

    ``executor`` runs the parts as tasks: None (serial) or a
    :class:`~colmap_linf.parallel.DaskExecutor`.
    """
    options = options or CleanOptions()
    validate(options)
    t0 = time.perf_counter()
    scene = colmap_io.scene_from_reconstruction(reconstruction)
    errors_before = colmap_io.pixel_errors(reconstruction, scene)
    timings = {"unpack": time.perf_counter() - t0}

    threshold, sigma_obs = _threshold(scene, options)
    far = np.degrees(scene.triangulation_angles()) < options.min_triangulation_angle  # the LP cannot place them
    parts = split_components(scene, ~far[scene.obs_point], options)
    est_options = estimator_options(options)
    get_backend(options.solver)  # fail early on an unknown or missing backend
    stage1 = solve_components(reconstruction, scene, parts, sigma_obs, options, est_options, executor)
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
        out, refine_info, removed, removed_reason, errors_after = _refine(out, scene, removal, removed,
                                                                          removed_reason, threshold, options)
        timings["refine"] = refine_info["seconds"]
    timings["total"] = time.perf_counter() - t0

    counts = _counts(scene, removal, decided, far, stage1, len(parts.parts), len(removed_reason))
    _log_leftovers(counts, far, options, decided.stage)
    return CleanResult(
        reconstruction=out, removed=removed, removed_reason=removed_reason,
        removed_point_ids=scene.point_ids[removal.points], sigma_px=threshold.sigma_px,
        sigma_auto=options.sigma == "auto", noise_px=threshold.noise_px, counts=counts,
        before=ReprojectionStats.of(errors_before), after=ReprojectionStats.of(errors_after),
        timings=timings, components=stage1.components, far_point_ids=scene.point_ids[far],
        estimator=options.estimator,
        estimator_info=stage1.infos[0] if len(stage1.infos) == 1 else {"components": len(stage1.infos)},
        refine=refine_info, decision=decided.info,
    )


# ---------------------------------------------------------------------------
# the steps of clean


@dataclass
class _Threshold:
    """The outlier threshold in force and the LP band."""

    rule: object  # decision.Threshold: tau_px (N,) and its record
    sigma_px: float  # the LP band, pixels (the median over cameras with sigma auto)
    noise_px: float  # the input's robust noise level, pixels
    false_alarm: float
    mapper_max_error: float
    factor: float  # the outlier factor in force

    @property
    def tau_px(self) -> np.ndarray:
        return self.rule.tau_px


def _threshold(scene: Scene, options: CleanOptions) -> tuple[_Threshold, np.ndarray]:
    """The threshold of every observation, and the LP band sigma (N,) in normalized units."""
    factor = outlier_factor(options)
    false_alarm = 1e-4 if options.false_alarm is None else float(options.false_alarm)
    mapper_max_error = 4.0 if options.mapper_max_error is None else float(options.mapper_max_error)
    rule, sigma_px, noise_px = choose_threshold(scene, options.sigma, factor, false_alarm, mapper_max_error)
    logger.info("sigma = %.3f px%s (the LP band); outlier threshold %.3f-%.3f px, %s; input noise level %.3f px",
                sigma_px, " (auto)" if options.sigma == "auto" else "", float(rule.tau_px.min()),
                float(rule.tau_px.max()), rule.rule, noise_px)
    sigma_obs = rule.tau_px / (1.0 + factor) * scene.obs_norm_per_px
    return _Threshold(rule, sigma_px, noise_px, false_alarm, mapper_max_error, factor), sigma_obs


@dataclass
class _Decided:
    """The final outlier decision and the geometry it was made under."""

    stage: str  # "refit" or "estimator"
    outlier: np.ndarray  # (N,) bool
    frame_translations: np.ndarray  # (F, 3)
    points: np.ndarray  # (P, 3)
    info: dict  # CleanResult.decision


def _decide(scene: Scene, stage1: Stage1, far: np.ndarray, threshold: _Threshold, options: CleanOptions) -> _Decided:
    """Stage 2 (decision "refit", the default): every observation decided against a fit that does not include it."""
    stage = options.decision or "refit"
    info = {"stage": stage, "threshold": threshold.rule.record()}
    outlier, t, X = stage1.outlier, stage1.frame_translations, stage1.points
    if stage == "refit":
        release_freed_memory()  # the solver's arrays, before the decision stage allocates its own
        recal = (decision.DecisionOptions(false_alarm=threshold.false_alarm,
                                          mapper_max_error_px=threshold.mapper_max_error)
                 if options.sigma == "auto" else None)
        refit = decision.refit_stage(scene, stage1.solved_obs, stage1.outlier, t, X, threshold.tau_px,
                                     options.decision_cameras or "auto", recal)
        outlier, t, X = refit.outlier, refit.frame_translations, refit.points
        info.update(refit.info)
        if options.far_points == "keep" and far.any():  # kept out of the LP, but not out of the test
            outlier, info["far_point_outliers"] = decision.far_point_outliers(scene, far, stage1.solved_obs,
                                                                              outlier, t, refit.tau_px)
    info["removed_by_stage1"] = int(np.sum(outlier & stage1.outlier))
    info["removed_by_stage2_only"] = int(np.sum(outlier & ~stage1.outlier))
    info["readmitted_by_stage2"] = int(np.sum(stage1.outlier & ~outlier))
    return _Decided(stage, outlier, t, X, info)


def _refine(out, scene: Scene, removal: Removal, removed: np.ndarray, removed_reason: np.ndarray,
            threshold: _Threshold, options: CleanOptions):
    """``--refine``: BA of the cleaned model, the outlier rule once more; the removals of both steps."""
    from .refine import refine_cleaned

    refined = refine_cleaned(out, threshold.sigma_px, threshold.factor, options.norm or "inf",
                             options.min_track_length, options.refine_intrinsics, quiet=options.quiet_colmap)
    removal.points |= ~np.isin(scene.point_ids, list(refined.reconstruction.point3D_ids()))
    info = refined.info
    logger.info("refine: mean error of kept observations %.3f -> %.3f px, %d more observations removed",
                info["error_px_before_ba"]["mean"], info["error_px_final"]["mean"], len(refined.removed))
    return (refined.reconstruction, info, np.concatenate([removed, refined.removed]),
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
