"""The library entry point: ``clean(reconstruction, options) -> CleanResult``.

The recipe: unpack the model into numpy; choose sigma; set aside points the
LP cannot place (near infinity); split the frame-point graph into connected
components; for each component fix the gauge (one reference frame at the
origin, depths >= 1), build the residual model, run the estimator, and map the
estimate back to the input frame with the scale and translation that best
align its camera centres to the input ones; then delete the outlier
observations and the points left with too short tracks, and write the result
into a copy of the input reconstruction.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import colmap_io, degenerate, limits
from .errors import InputError
from .estimators import ESTIMATORS, OPTIONS
from .log import logger
from .problem import build_residual_model
from .scene import Scene, connected_components, subset
from .solvers import SolverOptions, get_backend

REASONS = ("outlier", "short_track", "far_point")


@dataclass
class CleanOptions:
    """Options of :func:`clean`; every field has a default."""

    sigma: float | str = "auto"  # inlier threshold in pixels, or "auto" (from the input's residuals)
    estimator: str = "l1"  # name in colmap_linf.estimators.ESTIMATORS
    solver: str = "clarabel"  # LP backend: "clarabel" or "highs"
    outlier_factor: float = 0.25  # outlier when slack/depth > factor*sigma (paper: 1/4)
    depth_weighted: bool = False  # second L1 pass weighted by 1/depth (section 4.3)
    norm: str = "inf"  # per-observation residual norm: "inf" or "1"
    min_track_length: int = 2  # delete points left with fewer observations
    min_triangulation_angle: float = 0.5  # degrees; points below are kept out of the LP
    far_points: str = "keep"  # points below the angle: "keep" (unchanged) or "drop"
    time_limit: float | None = None  # seconds per LP solve; None = no limit
    max_memory: int | str | None = None  # bytes (or "8G") one LP may need; None = 80% of physical memory, 0 = no check
    quiet_colmap: bool = True  # hide COLMAP's own log output
    estimator_options: dict = field(default_factory=dict)  # extra fields for the estimator's options


@dataclass
class ReprojectionStats:
    """Pixel reprojection errors of a set of observations (full camera model)."""

    count: int
    median: float
    mean: float
    p95: float
    max: float
    behind_camera: int

    @classmethod
    def of(cls, errors: np.ndarray) -> ReprojectionStats:
        e = errors[~np.isnan(errors)]
        finite = e[np.isfinite(e)]
        if len(finite) == 0:
            return cls(len(e), float("nan"), float("nan"), float("nan"), float("nan"), int(len(e)))
        return cls(int(len(e)), float(np.median(finite)), float(finite.mean()),
                   float(np.percentile(finite, 95)), float(finite.max()), int(np.sum(~np.isfinite(e))))


@dataclass
class CleanResult:
    """What :func:`clean` returns. The input reconstruction is never modified."""

    reconstruction: object  # the cleaned pycolmap.Reconstruction (a new object)
    removed: np.ndarray  # (K, 3) int64: image_id, point2D_idx, point3D_id of every removed observation
    removed_reason: np.ndarray  # (K,) index into REASONS
    removed_point_ids: np.ndarray  # point3D ids deleted from the model
    sigma_px: float  # threshold used, pixels
    sigma_auto: bool  # True if estimated from the input
    noise_px: float  # robust inlier noise level of the input (1.4826 x MAD of residual coordinates)
    counts: dict  # observations / points before and after
    before: ReprojectionStats
    after: ReprojectionStats
    timings: dict  # seconds per stage
    components: list  # per component: frames, observations, status
    far_point_ids: np.ndarray  # points kept out of the LP (triangulation angle too small)
    estimator: str = "l1"
    estimator_info: dict = field(default_factory=dict)

    @property
    def num_removed_outliers(self) -> int:
        return int(np.sum(self.removed_reason == REASONS.index("outlier")))

    def report(self, include_removed: bool = True) -> dict:
        """A JSON-ready dict of every figure (and, optionally, the removed observations)."""
        out = {
            "estimator": self.estimator,
            "sigma_px": self.sigma_px,
            "sigma_auto": self.sigma_auto,
            "noise_px": self.noise_px,
            "counts": self.counts,
            "reprojection_error_px": {"before": asdict(self.before), "after": asdict(self.after)},
            "timings_s": self.timings,
            "components": self.components,
            "far_points": {"count": int(len(self.far_point_ids))},
            "estimator_info": self.estimator_info,
            "removed_counts": {r: int(np.sum(self.removed_reason == i)) for i, r in enumerate(REASONS)},
        }
        if include_removed:
            out["removed_observations"] = [
                {"image_id": int(a), "point2D_idx": int(b), "point3D_id": int(c), "reason": REASONS[r]}
                for (a, b, c), r in zip(self.removed.tolist(), self.removed_reason.tolist())
            ]
            out["removed_point3D_ids"] = [int(p) for p in self.removed_point_ids]
        return out


def noise_level(scene: Scene, errors_px: np.ndarray | None = None) -> float:
    """Robust per-coordinate noise level v (pixels): 1.4826 x median |residual coordinate|."""
    r, z = scene.normalized_residuals()
    r_px = r / scene.obs_norm_per_px[:, None]
    r_px = r_px[(z > 0)]
    r_px = r_px[np.all(np.isfinite(r_px), axis=1)]
    if len(r_px) == 0:
        raise InputError("no observation lies in front of its camera: cannot estimate sigma")
    return float(1.4826 * np.median(np.abs(r_px)))


def auto_sigma(noise_px: float, num_measurements: int) -> float:
    """sigma = v sqrt(4 log N) (Dalalyan & Keriven, section 5.2, Gaussian noise)."""
    return float(noise_px * np.sqrt(4.0 * np.log(max(num_measurements, 2))))


def align_scale_translation(est: np.ndarray, ref: np.ndarray, fixed_scale: bool = False) -> tuple[float, np.ndarray]:
    """(s, T) minimising sum ||s est + T - ref||^2. Rotations are shared, so no rotation.

    ``fixed_scale``: s = 1 (a rig with known sensor offsets fixes the scale; rescaling would break it).
    """
    me, mr = est.mean(axis=0), ref.mean(axis=0)
    if fixed_scale:
        return 1.0, mr - me
    de, dr = est - me, ref - mr
    denom = float(np.sum(de * de))
    if denom <= 1e-300:
        raise InputError("all estimated camera centres coincide: the scale cannot be recovered")
    s = float(np.sum(de * dr)) / denom
    return s, mr - s * me


def _check_options(options: CleanOptions) -> None:
    if options.estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {options.estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    if options.sigma != "auto":
        try:
            sigma = float(options.sigma)
        except (TypeError, ValueError):
            raise InputError(f"sigma must be a positive number of pixels or 'auto', not {options.sigma!r}") from None
        if not np.isfinite(sigma) or sigma <= 0:
            raise InputError(f"sigma must be a positive number of pixels, not {options.sigma!r}")
    if int(options.min_track_length) < 2:
        raise InputError("min_track_length must be at least 2")
    if options.far_points not in ("keep", "drop"):
        raise InputError("far_points must be 'keep' or 'drop'")
    if options.norm not in ("inf", "1"):
        raise InputError("norm must be 'inf' or '1'")
    if not options.outlier_factor > 0:
        raise InputError("outlier_factor must be positive")
    if options.time_limit is not None and not options.time_limit > 0:
        raise InputError("time_limit must be positive")
    limits.resolve_limit(options.max_memory)  # raises on a malformed size


def _estimator_options(options: CleanOptions):
    cls = OPTIONS[options.estimator]
    kwargs = {}
    for name in ("outlier_factor", "depth_weighted", "norm"):
        if name in cls.__dataclass_fields__:
            kwargs[name] = getattr(options, name)
    kwargs.update(options.estimator_options)
    unknown = set(kwargs) - set(cls.__dataclass_fields__)
    if unknown:
        raise InputError(f"estimator {options.estimator!r} has no option(s) {sorted(unknown)}")
    return cls(**kwargs)


def clean(reconstruction, options: CleanOptions | None = None) -> CleanResult:
    """Clean a ``pycolmap.Reconstruction``; returns a :class:`CleanResult` with a cleaned copy."""
    options = options or CleanOptions()
    _check_options(options)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    # 1. unpack and check the input
    scene = colmap_io.scene_from_reconstruction(reconstruction)
    if scene.num_frames < 2:
        raise InputError(f"the model has {scene.num_frames} registered frame(s); at least 2 are needed")
    errors_before = colmap_io.pixel_errors(reconstruction, scene)
    timings["unpack"] = time.perf_counter() - t0

    # 2. the threshold
    noise_px = noise_level(scene)
    if options.sigma == "auto":
        sigma_px = auto_sigma(noise_px, 2 * scene.num_observations)
        if not sigma_px > 0:
            raise InputError("the input's residuals are all zero: give --sigma explicitly")
    else:
        sigma_px = float(options.sigma)
    logger.info("sigma = %.3f px%s (input noise level %.3f px)", sigma_px,
                " (auto)" if options.sigma == "auto" else "", noise_px)
    sigma_obs = sigma_px * scene.obs_norm_per_px

    # 3. points the LP cannot place
    angles = np.degrees(scene.triangulation_angles())
    far = angles < options.min_triangulation_angle
    in_lp = ~far[scene.obs_point]

    # 4. solve each connected component in its own gauge
    backend = get_backend(options.solver)
    solver_options = SolverOptions(time_limit=options.time_limit)
    est_options = _estimator_options(options)
    estimate = ESTIMATORS[options.estimator]
    new_t = scene.frame_translations.copy()
    new_X = scene.points.copy()
    outlier = np.zeros(scene.num_observations, bool)
    unsolved_points = np.zeros(scene.num_points, bool)
    n_comp, labels = connected_components(scene, in_lp)
    components, infos = [], []
    build_s = solve_s = 0.0
    parts = [subset(scene, in_lp & (labels[scene.obs_frame] == comp)) for comp in range(n_comp)]
    for comp, part in enumerate(parts):  # refuse before building anything if one LP would not fit
        if part.scene.num_frames >= 2:
            limits.check_memory(part.scene.num_observations, part.scene.num_frames, part.scene.num_points,
                                options.solver, options.max_memory, what=f"component {comp} of the model")
    scale = degenerate.scene_scale(scene)
    for part in parts:
        sub = part.scene
        record = {"frames": sub.num_frames, "points": sub.num_points, "observations": sub.num_observations}
        layout = degenerate.camera_layout(sub.frame_centers(), scale) if sub.num_frames >= 2 else "single"
        record["camera_layout"] = layout
        if sub.num_frames < 2 or layout == "coincident":
            record["status"] = ("skipped: one frame, no baseline" if sub.num_frames < 2 else
                                "skipped: camera centres coincide (pure rotation), translations unidentifiable")
            record["frame_ids"] = [int(f) for f in sub.frame_ids]
            unsolved_points[part.points] = True
            components.append(record)
            continue
        tb = time.perf_counter()
        ref = int(np.argmax(np.bincount(sub.obs_frame, minlength=sub.num_frames)))
        fixed = np.zeros(sub.num_frames, bool)
        fixed[ref] = True
        model = build_residual_model(sub, fixed, np.zeros((sub.num_frames, 3)))
        ts = time.perf_counter()
        build_s += ts - tb
        res = estimate(model, sigma_obs[part.observations], est_options, backend, solver_options)
        solve_s += time.perf_counter() - ts
        t_est, X_est = model.layout.split(res.theta, model.fixed_translations)
        # back to the input frame: scale + translation of the centres (rotations are the input's)
        C_est = sub.frame_centers(t_est)
        try:
            s, T = align_scale_translation(C_est, sub.frame_centers(),
                                           fixed_scale=bool(np.any(sub.sensor_translations != 0)))
            if not s > 0:
                raise InputError("the estimate is mirrored against the input (negative scale)")
        except InputError as exc:  # this component cannot be mapped back: leave it as it was
            record.update(status=f"skipped: {exc}", frame_ids=[int(f) for f in sub.frame_ids])
            unsolved_points[part.points] = True
            components.append(record)
            continue
        C_out = s * C_est + T
        new_t[part.frames] = -np.einsum("fab,fb->fa", sub.frame_rotations, C_out)
        new_X[part.points] = s * X_est + T
        outlier[part.observations] = res.outliers
        record.update(status="solved", reference_frame_id=int(sub.frame_ids[ref]), scale=s,
                      outliers=int(res.outliers.sum()), objective=res.objective,
                      solver_seconds=float(sum(r.seconds for r in res.solves)),
                      iterations=int(sum(r.iterations for r in res.solves)))
        record.update({k: v for k, v in res.info.items() if np.isscalar(v)})
        components.append(record)
        infos.append(res.info)
    timings["build"] = build_s
    timings["solve"] = solve_s
    if not any(c.get("status") == "solved" for c in components):
        raise InputError(degenerate.why_nothing_solvable(scene, far, options.min_triangulation_angle, components))

    # 5. decide what goes
    t2 = time.perf_counter()
    drop_far = far & (options.far_points == "drop")
    kept = ~outlier & ~drop_far[scene.obs_point]
    track_after = np.bincount(scene.obs_point[kept], minlength=scene.num_points)
    remove_points = (track_after < int(options.min_track_length)) | drop_far
    remove_obs = ~kept | remove_points[scene.obs_point]
    reason = np.where(outlier, 0, np.where(drop_far[scene.obs_point], 2, 1))
    out = colmap_io.apply_solution(reconstruction, scene, new_t, new_X, remove_obs, remove_points)
    errors_after = colmap_io.pixel_errors(out, scene, new_t, new_X, obs_mask=~remove_obs)
    timings["apply"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0

    removed_idx = np.nonzero(remove_obs)[0]
    removed = np.stack([scene.image_ids[scene.obs_image[removed_idx]],
                        scene.obs_point2D_idx[removed_idx],
                        scene.point_ids[scene.obs_point[removed_idx]]], axis=1).astype(np.int64)
    counts = {
        "images": scene.num_images, "frames": scene.num_frames,
        "observations_before": scene.num_observations, "points_before": scene.num_points,
        "observations_after": int((~remove_obs).sum()), "points_after": int((~remove_points).sum()),
        "removed_outliers": int(outlier.sum()), "removed_points": int(remove_points.sum()),
        "far_points": int(far.sum()), "unsolved_points": int(unsolved_points.sum()),
        "components": n_comp, "skipped_components": sum(c.get("status") != "solved" for c in components),
        "frames_without_observations": int(degenerate.frames_without_observations(scene).sum()),
        "repeated_in_image": degenerate.repeated_in_image(scene),
    }
    if unsolved_points.any():
        logger.warning("%d points in %d skipped component(s) were left as they were (see the report's components)",
                       int(unsolved_points.sum()), counts["skipped_components"])
    if far.any():
        logger.info("%d points below %.2f deg triangulation angle were %s", int(far.sum()),
                    options.min_triangulation_angle,
                    "dropped" if options.far_points == "drop" else "kept out of the LP and left unchanged")
    return CleanResult(
        reconstruction=out, removed=removed, removed_reason=reason[removed_idx],
        removed_point_ids=scene.point_ids[remove_points], sigma_px=sigma_px,
        sigma_auto=options.sigma == "auto", noise_px=noise_px, counts=counts,
        before=ReprojectionStats.of(errors_before), after=ReprojectionStats.of(errors_after),
        timings=timings, components=components, far_point_ids=scene.point_ids[far],
        estimator=options.estimator, estimator_info=infos[0] if len(infos) == 1 else {"components": len(infos)},
    )


def clean_model(input_path, output_path, options: CleanOptions | None = None, fmt: str | None = None,
                overwrite: bool = False) -> CleanResult:
    """Read a model folder, clean it, write the result (atomically) to ``output_path``."""
    from pathlib import Path

    options = options or CleanOptions()
    src, dst = Path(input_path), Path(output_path)
    in_fmt = colmap_io.detect_format(src)
    colmap_io.check_output_path(src, dst, overwrite)
    if dst.exists() and not overwrite:
        raise InputError(f"output folder {str(dst)!r} exists (use --overwrite to replace it)")
    if fmt not in (None, "bin", "txt"):
        raise InputError("format must be 'bin' or 'txt'")
    t0 = time.perf_counter()
    rec = colmap_io.read_reconstruction(src, quiet=options.quiet_colmap)
    t_read = time.perf_counter() - t0
    result = clean(rec, options)
    t1 = time.perf_counter()
    colmap_io.write_reconstruction(result.reconstruction, dst, fmt or in_fmt, overwrite=overwrite,
                                   quiet=options.quiet_colmap)
    result.timings = {"read": t_read, **result.timings, "write": time.perf_counter() - t1}
    result.timings["total"] = result.timings["read"] + result.timings["total"] + result.timings["write"]
    return result
