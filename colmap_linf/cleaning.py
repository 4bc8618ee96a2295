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
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from . import colmap_io, decision, degenerate, estimators, limits, progress
from .errors import InputError
from .estimators.subproblems import estimate_in_chunks
from .log import logger
from .memory import release_freed_memory
from .parallel import SerialExecutor
from .problem import build_residual_model
from .scene import Scene, connected_components, point_groups, subset
from .solvers import SolverOptions, get_backend

REASONS = ("outlier", "short_track", "far_point", "refine_outlier", "refit_outlier")
# outlier: flagged by the estimator (stage 1) and, with decision="refit", confirmed by stage 2;
# refit_outlier: kept by the estimator, removed by the refit stage (stage 2)


@dataclass
class CleanOptions:
    """Options of :func:`clean`; every field has a default."""

    sigma: float | str = "auto"  # inlier threshold in pixels, or "auto" (from the input's residuals)
    estimator: str = "l1"  # name in colmap_linf.estimators.names()
    solver: str = "fast"  # LP backend: "fast" (structure-exploiting IPM), "clarabel" or "highs"
    # None = the estimator's default; a value the chosen estimator does not use is refused (InputError)
    outlier_factor: float | None = None  # outlier when slack/depth > factor*sigma (paper and default: 1/4)
    depth_weighted: bool | None = None  # second L1 pass weighted by 1/depth (section 4.3); default off
    norm: str | None = None  # per-observation residual norm: "inf" (default), "1" or "2" (SOCP)
    fix_cameras: bool = False  # triangulation only: keep every pose exactly, re-estimate and clean the points
    points_per_task: int = 2000  # with fix_cameras: points per independent task (serial or Dask)
    min_track_length: int = 2  # delete points left with fewer observations
    min_triangulation_angle: float = 0.5  # degrees; points below are kept out of the LP
    far_points: str = "keep"  # points below the angle: "keep" (in place; stage 2 tests their observations) or "drop"
    time_limit: float | None = None  # seconds per LP solve; None = no limit
    max_memory: int | str | None = None  # bytes (or "8G") one LP may need; None = 80% of physical memory, 0 = no check
    quiet_colmap: bool = True  # hide COLMAP's own log output
    refine: bool = False  # bundle-adjust the inliers afterwards, then re-apply the outlier rule once
    refine_intrinsics: bool = False  # with refine: refine focal length and distortion too
    estimator_options: dict = field(default_factory=dict)  # extra fields for the estimator's options
    decision: str | None = None  # who decides: "refit" (None; stage 2, colmap_linf.decision) or "estimator"
    false_alarm: float | None = None  # sigma auto: per-observation false-alarm level of the threshold (None: 1e-4)
    mapper_max_error: float | None = None  # sigma auto: the mapper's own filter, px; tau never below it (None: 4)
    decision_cameras: str | None = None  # refit: stage 2's start cameras: "auto" (None), "input" or "estimate"
    executor: object = None  # runs the components: None = serial; a colmap_linf.parallel.DaskExecutor for Dask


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
    refine: dict = field(default_factory=dict)  # figures of the --refine step (empty without it)
    decision: dict = field(default_factory=dict)  # the threshold and what each stage removed

    @property
    def num_removed_outliers(self) -> int:
        return int(np.sum(np.isin(self.removed_reason, [REASONS.index("outlier"), REASONS.index("refit_outlier")])))

    def removal_line(self) -> str:
        """One line: what was removed, by which stage, at which threshold."""
        c, d = self.counts, self.decision or {}
        thr = d.get("threshold", {})
        lo, hi = thr.get("threshold_px_min"), thr.get("threshold_px_max")
        tau = "" if lo is None else (f"threshold {lo:.3f} px" if lo == hi else f"threshold {lo:.3f}-{hi:.3f} px")
        stages = ""
        if d.get("stage") == "refit":
            stages = (f" ({c.get('removed_by_stage1', 0)} by {self.estimator} and the refit stage, "
                      f"{c.get('removed_by_stage2_only', 0)} by the refit stage alone, "
                      f"{d.get('readmitted_by_stage2', 0)} readmitted)")
        return (f"removed: {c['removed_outliers']} outlier observations{stages}, {c['removed_points']} points "
                f"({tau}{', auto' if self.sigma_auto else ''}; LP sigma {self.sigma_px:.3f} px; "
                f"estimator {self.estimator})")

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
        if self.decision:
            out["decision"] = self.decision
        if self.refine:
            out["refine"] = self.refine
        if include_removed:
            out["removed_observations"] = [
                {"image_id": int(a), "point2D_idx": int(b), "point3D_id": int(c), "reason": REASONS[r]}
                for (a, b, c), r in zip(self.removed.tolist(), self.removed_reason.tolist())
            ]
            out["removed_point3D_ids"] = [int(p) for p in self.removed_point_ids]
        return out


def noise_level(scene: Scene, errors_px: np.ndarray | None = None) -> float:
    """Robust per-coordinate noise level v (pixels): 1.4826 x median |residual coordinate|."""
    r_px, valid = input_residuals_px(scene)
    if not valid.any():
        raise InputError("no observation lies in front of its camera: cannot estimate sigma")
    return decision.robust_noise(r_px[valid])


def auto_sigma(noise_px: float, num_measurements: int) -> float:
    """sigma = v sqrt(4 log N) (Dalalyan & Keriven, section 5.2, Gaussian noise)."""
    return float(noise_px * np.sqrt(4.0 * np.log(max(num_measurements, 2))))


def input_residuals_px(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) residuals of the input in pixels (local pixel scale) and (N,) bool: in front of the camera."""
    r, z = scene.normalized_residuals()
    r_px = r / scene.obs_norm_per_px[:, None]
    return r_px, (z > 0) & np.all(np.isfinite(r_px), axis=1)


def choose_threshold(scene: Scene, sigma: float | str, outlier_factor: float = 0.25,
                     false_alarm: float = 1e-4,
                     mapper_max_error: float = 4.0) -> tuple[decision.Threshold, float, float]:
    """The outlier threshold of every observation, the LP band sigma and the input's noise level (pixels).

    ``sigma="auto"``: the calibrated threshold of :func:`colmap_linf.decision.calibrated_threshold`
    (robust noise per camera, Gaussian quantile at ``false_alarm``, never below the mapper's
    ``mapper_max_error``); the LP band is then tau / (1 + outlier_factor), so that the
    estimator's own rule (residual > (1 + factor) sigma) flags exactly what exceeds tau.
    A number: sigma as given, tau = (1 + outlier_factor) sigma.
    """
    r_px, valid = input_residuals_px(scene)
    if not valid.any():
        raise InputError("no observation lies in front of its camera: cannot estimate sigma")
    noise_px = decision.robust_noise(r_px[valid])
    if sigma != "auto":
        return (decision.fixed_threshold((1.0 + outlier_factor) * float(sigma), scene.num_observations),
                float(sigma), noise_px)
    opts = decision.DecisionOptions(false_alarm=false_alarm, mapper_max_error_px=mapper_max_error)
    thr = decision.calibrated_threshold(r_px, scene.image_camera_ids[scene.obs_image], opts, valid)
    if not np.all(thr.tau_px > 0):
        raise InputError("the input's residuals are all zero: give --sigma explicitly")
    return thr, float(np.median(thr.tau_px)) / (1.0 + outlier_factor), noise_px


def choose_sigma(scene: Scene, sigma: float | str) -> tuple[float, float]:
    """(LP band sigma in pixels, the input's noise level in pixels); ``sigma`` is a number or ``"auto"``."""
    _, sigma_px, noise_px = choose_threshold(scene, sigma)
    return sigma_px, noise_px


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
    estimators.get(options.estimator)  # raises InputError on an unknown name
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
    if options.norm not in (None, "inf", "1", "2"):
        raise InputError("norm must be 'inf', '1' or '2'")
    if not _outlier_factor(options) > 0:
        raise InputError("outlier_factor must be positive")
    if options.norm == "2" and options.solver == "highs":
        raise InputError("--norm 2 needs second-order cone programs, which HiGHS does not solve: "
                         "use --solver clarabel or fast (fast hands them to Clarabel)")
    if options.fix_cameras and (options.refine or options.refine_intrinsics):
        raise InputError("--refine does not apply with --fix-cameras (bundle adjustment would move the poses "
                         "that --fix-cameras keeps)")
    if options.decision not in (None, "refit", "estimator"):
        raise InputError(f"decision must be 'refit' or 'estimator', not {options.decision!r}")
    if options.decision_cameras not in (None, "auto", "input", "estimate"):
        raise InputError(f"decision_cameras must be 'auto', 'input' or 'estimate', not {options.decision_cameras!r}")
    if options.decision_cameras is not None and options.decision not in (None, "refit"):
        raise InputError("--decision-cameras applies only to --decision refit")
    if options.false_alarm is not None and not 0 < float(options.false_alarm) < 1:
        raise InputError("false_alarm must lie strictly between 0 and 1")
    if options.mapper_max_error is not None and not (np.isfinite(float(options.mapper_max_error))
                                                     and float(options.mapper_max_error) >= 0):
        raise InputError("mapper_max_error must be a non-negative number of pixels")
    for name, flag in (("false_alarm", "--false-alarm"), ("mapper_max_error", "--mapper-max-error")):
        if getattr(options, name) is not None and options.sigma != "auto":
            raise InputError(f"{flag} applies only to --sigma auto (a given sigma is the threshold itself)")
    if options.time_limit is not None and not options.time_limit > 0:
        raise InputError("time_limit must be positive")
    limits.resolve_limit(options.max_memory)  # raises on a malformed size
    _estimator_options(options)  # refuses an option the chosen estimator does not use


def _outlier_factor(options: CleanOptions) -> float:
    """The outlier factor in force (None: the paper's 1/4)."""
    return 0.25 if options.outlier_factor is None else float(options.outlier_factor)


def _estimator_options(options: CleanOptions):
    """The chosen estimator's options dataclass; a given option it does not use raises InputError."""
    shared = {f.field: getattr(options, f.field) for f in estimators.SHARED_FLAGS}  # None = the estimator's default
    return estimators.make_options(options.estimator, shared, options.estimator_options)


def _estimate_context(reconstruction, sub: Scene, model, ref: int, est_options, quiet: bool):
    """What the prox estimators need beyond the model: the input as theta, pixel scale, the BA x-step."""
    from .colmap_io.refine import make_ba_x_step
    from .estimators import EstimateContext
    from .estimators.proximal_splitting import input_theta

    x_step = None
    if getattr(est_options, "x_step", None) == "pycolmap":
        x_step = make_ba_x_step(reconstruction, sub, model, ref, est_options.x_step_iterations, quiet)
    return EstimateContext(initial_theta=input_theta(sub, model, ref), norm_per_px=sub.obs_norm_per_px,
                           x_step=x_step)


@dataclass
class ComponentSolution:
    """What :func:`solve_component` returns: plain numpy, in the input's coordinate frame."""

    frame_translations: np.ndarray  # (F', 3) rig_from_world translations
    points: np.ndarray  # (P', 3)
    outliers: np.ndarray  # (N',) bool
    record: dict  # status, reference frame, scale, outliers, objective, solver figures
    info: dict  # the estimator's info
    build_seconds: float = 0.0
    solve_seconds: float = 0.0


def _backends_used(solves) -> str | dict | None:
    """The backend that produced a component's programs (``SolverResult.backend``: "clarabel" when
    ``fast`` handed a program over), or ``{name: programs}`` when they were mixed; None without programs."""
    counts: dict[str, int] = {}
    for r in solves:
        counts[r.backend] = counts.get(r.backend, 0) + 1
    if not counts:
        return None
    return next(iter(counts)) if len(counts) == 1 else dict(sorted(counts.items()))


def solve_component(item: tuple[Scene, np.ndarray], estimator: str, est_options, solver: str,
                    solver_options: SolverOptions, fix_cameras: bool = False,
                    context_factory=None) -> ComponentSolution:
    """Solve one connected component ``(sub_scene, sigma_obs)`` (>= 2 frames) in its own gauge.

    Fixes the most observed frame at the origin (or, with ``fix_cameras``,
    every frame at its input pose: the points then decouple and need no
    alignment), runs the estimator, and maps the estimate back to the input
    frame with the scale and translation that best align its camera centres to
    the input ones. Plain numpy in and out, so it can run as a task on any
    worker. ``context_factory(sub, model, ref, options)`` builds the extra
    input of estimators registered with ``needs_context`` (prox); it needs the pycolmap
    model, so those run in this process.
    """
    sub, sigma = item
    tb = time.perf_counter()
    ref = int(np.argmax(np.bincount(sub.obs_frame, minlength=sub.num_frames)))
    fixed = np.zeros(sub.num_frames, bool)
    fixed[ref] = True
    comp_options = est_options
    rig = bool(np.any(sub.sensor_translations != 0))
    if fix_cameras:
        model = build_residual_model(sub, np.ones(sub.num_frames, bool), sub.frame_translations)
    else:  # a rig's sensor offsets get a free scale lambda: the problem stays homogeneous
        model = build_residual_model(sub, fixed, np.zeros((sub.num_frames, 3)), rig_scale=rig)
    if fix_cameras and "min_depth" in type(est_options).__dataclass_fields__:
        # the input poses fix the scale: depth >= 1 would be a real constraint, not a gauge.
        # Cheirality only: depth >= 1e-3 x the median input depth.
        z = sub.normalized_residuals()[1]
        comp_options = replace(est_options, min_depth=1e-3 * float(np.median(z[z > 0])) if np.any(z > 0) else 1e-6)
    ts = time.perf_counter()
    spec = estimators.get(estimator)
    px_per_norm = 1.0 / sub.obs_norm_per_px
    context = None
    if spec.needs_context and context_factory is not None:
        context = context_factory(sub, model, ref, comp_options)
    if fix_cameras and context is None:  # independent points: chunks (faster than one batched program)
        res = estimate_in_chunks(spec.estimate, model, sub.obs_point, sigma, comp_options, get_backend(solver),
                                 solver_options, px_per_norm=px_per_norm)
    else:
        res = spec.estimate(model, sigma, comp_options, get_backend(solver), solver_options, px_per_norm=px_per_norm,
                            context=context)
    te = time.perf_counter()
    theta = res.theta
    if model.layout.scale_column >= 0:  # back to metric units: the sensor offsets at their true length
        lam = float(theta[model.layout.scale_column])
        if not lam > 1e-12 * max(1.0, float(np.abs(theta).max())):
            return ComponentSolution(sub.frame_translations, sub.points, np.zeros(sub.num_observations, bool),
                                     record={"status": "skipped: the rig's sensor offsets collapse (lambda <= 0)",
                                             "frame_ids": [int(f) for f in sub.frame_ids]},
                                     info=res.info, build_seconds=ts - tb, solve_seconds=te - ts)
        theta = theta / lam
    t_est, X_est = model.layout.split(theta, model.fixed_translations)
    if fix_cameras:
        t_out, X_out, s = sub.frame_translations, X_est, 1.0
    else:
        # back to the input frame: scale + translation of the centres (rotations are the input's)
        C_est = sub.frame_centers(t_est)
        try:
            s, T = align_scale_translation(C_est, sub.frame_centers(),
                                           fixed_scale=bool(np.any(sub.sensor_translations != 0)))
            if not s > 0:
                raise InputError("the estimate is mirrored against the input (negative scale)")
        except InputError as exc:  # this component cannot be mapped back: the caller leaves it as it was
            return ComponentSolution(sub.frame_translations, sub.points, np.zeros(sub.num_observations, bool),
                                     record={"status": f"skipped: {exc}",
                                             "frame_ids": [int(f) for f in sub.frame_ids]},
                                     info=res.info, build_seconds=ts - tb, solve_seconds=te - ts)
        t_out = -np.einsum("fab,fb->fa", sub.frame_rotations, s * C_est + T)
        X_out = s * X_est + T
    record = dict(status="solved", reference_frame_id=int(sub.frame_ids[ref]), scale=s,
                  outliers=int(res.outliers.sum()), objective=res.objective,
                  solver_seconds=float(sum(r.seconds for r in res.solves)),
                  iterations=int(sum(r.iterations for r in res.solves)),
                  backend=_backends_used(res.solves))
    record.update({k: v for k, v in res.info.items() if np.isscalar(v)})
    return ComponentSolution(frame_translations=t_out, points=X_out, outliers=np.asarray(res.outliers, bool),
                             record=record, info=res.info, build_seconds=ts - tb, solve_seconds=te - ts)


def clean(reconstruction, options: CleanOptions | None = None) -> CleanResult:
    """Clean a ``pycolmap.Reconstruction``; returns a :class:`CleanResult` with a cleaned copy."""
    options = options or CleanOptions()
    _check_options(options)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    # 1. unpack and check the input
    scene = colmap_io.scene_from_reconstruction(reconstruction)
    errors_before = colmap_io.pixel_errors(reconstruction, scene)
    timings["unpack"] = time.perf_counter() - t0

    # 2. the threshold (per observation) and the LP band
    factor = _outlier_factor(options)
    threshold_options = (1e-4 if options.false_alarm is None else float(options.false_alarm),
                         4.0 if options.mapper_max_error is None else float(options.mapper_max_error))
    threshold, sigma_px, noise_px = choose_threshold(scene, options.sigma, factor, *threshold_options)
    logger.info("sigma = %.3f px%s (the LP band); outlier threshold %.3f-%.3f px, %s; input noise level %.3f px",
                sigma_px, " (auto)" if options.sigma == "auto" else "", float(threshold.tau_px.min()),
                float(threshold.tau_px.max()), threshold.rule, noise_px)
    sigma_obs = threshold.tau_px / (1.0 + factor) * scene.obs_norm_per_px

    # 3. points the LP cannot place
    angles = np.degrees(scene.triangulation_angles())
    far = angles < options.min_triangulation_angle
    in_lp = ~far[scene.obs_point]

    # 4. solve each connected component in its own gauge (as tasks of options.executor)
    solver_options = SolverOptions(time_limit=options.time_limit)
    est_options = _estimator_options(options)
    get_backend(options.solver)  # fail early on an unknown or missing backend
    new_t = scene.frame_translations.copy()
    new_X = scene.points.copy()
    outlier = np.zeros(scene.num_observations, bool)
    solved_obs = np.zeros(scene.num_observations, bool)
    unsolved_points = np.zeros(scene.num_points, bool)
    if options.fix_cameras:  # every pose kept: the points decouple, groups of them are independent tasks
        parts = point_groups(scene, in_lp, options.points_per_task)
    else:
        n_comp, labels = connected_components(scene, in_lp)
        parts = [subset(scene, in_lp & (labels[scene.obs_frame] == comp)) for comp in range(n_comp)]
    for comp, part in enumerate(parts):  # refuse before building anything if one LP would not fit
        if part.scene.num_frames >= 2:
            limits.check_memory(part.scene.num_observations, part.scene.num_frames, part.scene.num_points,
                                options.solver, options.max_memory, what=f"component {comp} of the model")
    scale = degenerate.scene_scale(scene)
    layouts = [degenerate.camera_layout(part.scene.frame_centers(), scale) if part.scene.num_frames >= 2
               else "single" for part in parts]
    todo = [part for part, layout in zip(parts, layouts) if part.scene.num_frames >= 2 and layout != "coincident"]
    executor = options.executor or SerialExecutor()
    release_freed_memory()  # what unpacking and the threshold freed, before the solver allocates (memory.py)
    context_factory = None
    if estimators.get(options.estimator).needs_context:
        # prox needs the pycolmap model for its BA x-step: solved here, not on workers
        executor = SerialExecutor()

        def context_factory(sub, model, ref, comp_options):
            return _estimate_context(reconstruction, sub, model, ref, comp_options, options.quiet_colmap)

    solutions = iter(executor.map(solve_component, [(part.scene, sigma_obs[part.observations]) for part in todo],
                                  estimator=options.estimator, est_options=est_options, solver=options.solver,
                                  solver_options=solver_options, fix_cameras=options.fix_cameras,
                                  context_factory=context_factory))
    components, infos = [], []
    build_s = solve_s = 0.0
    for part, layout in zip(parts, layouts):
        sub = part.scene
        record = {"frames": sub.num_frames, "points": sub.num_points, "observations": sub.num_observations}
        record["camera_layout"] = layout
        if sub.num_frames < 2 or layout == "coincident":
            record["status"] = ("skipped: one frame, no baseline" if sub.num_frames < 2 else
                                "skipped: camera centres coincide (pure rotation), translations unidentifiable")
            record["frame_ids"] = [int(f) for f in sub.frame_ids]
            unsolved_points[part.points] = True
            components.append(record)
            continue
        sol = next(solutions)
        if sol.record.get("status") != "solved":  # could not be mapped back to the input frame
            record.update(sol.record)
            unsolved_points[part.points] = True
            components.append(record)
            continue
        new_t[part.frames] = sol.frame_translations
        new_X[part.points] = sol.points
        outlier[part.observations] = sol.outliers
        solved_obs[part.observations] = True
        build_s += sol.build_seconds
        solve_s += sol.solve_seconds
        record.update(sol.record)
        components.append(record)
        infos.append(sol.info)
    timings["build"] = build_s
    timings["solve"] = solve_s
    if not any(c.get("status") == "solved" for c in components):
        raise InputError(degenerate.why_nothing_solvable(scene, far, options.min_triangulation_angle, components))

    # 5. stage 2: every observation decided against a fit that does not include it
    stage1_outlier = outlier
    stage = options.decision or "refit"
    decision_info = {"stage": stage, "threshold": threshold.record()}
    if stage == "refit":
        release_freed_memory()  # the solver's arrays, before the decision stage allocates its own
        t1 = time.perf_counter()
        recal = (decision.DecisionOptions(false_alarm=threshold_options[0], mapper_max_error_px=threshold_options[1])
                 if options.sigma == "auto" else None)
        outlier, new_t, new_X, tau_final, refit_info = refit_stage(
            scene, solved_obs, stage1_outlier, new_t, new_X, threshold.tau_px, options.decision_cameras or "auto",
            recal)
        if options.far_points == "keep" and far.any():  # kept out of the LP, but not out of the test
            outlier, refit_info["far_point_outliers"] = far_point_outliers(scene, far, solved_obs, outlier, new_t,
                                                                           tau_final)
        decision_info.update(refit_info)
        timings["decision"] = time.perf_counter() - t1

    # 6. decide what goes
    t2 = time.perf_counter()
    drop_far = far & (options.far_points == "drop")
    kept = ~outlier & ~drop_far[scene.obs_point]
    track_after = np.bincount(scene.obs_point[kept], minlength=scene.num_points)
    remove_points = (track_after < int(options.min_track_length)) | drop_far
    remove_obs = ~kept | remove_points[scene.obs_point]
    reason = np.where(outlier, np.where(stage1_outlier, REASONS.index("outlier"), REASONS.index("refit_outlier")),
                      np.where(drop_far[scene.obs_point], REASONS.index("far_point"), REASONS.index("short_track")))
    decision_info["removed_by_stage1"] = int(np.sum(outlier & stage1_outlier))
    decision_info["removed_by_stage2_only"] = int(np.sum(outlier & ~stage1_outlier))
    decision_info["readmitted_by_stage2"] = int(np.sum(stage1_outlier & ~outlier))
    out = colmap_io.apply_solution(reconstruction, scene, new_t, new_X, remove_obs, remove_points)
    errors_after = colmap_io.pixel_errors(out, scene, new_t, new_X, obs_mask=~remove_obs)
    timings["apply"] = time.perf_counter() - t2

    removed_idx = np.nonzero(remove_obs)[0]
    removed = np.stack([scene.image_ids[scene.obs_image[removed_idx]],
                        scene.obs_point2D_idx[removed_idx],
                        scene.point_ids[scene.obs_point[removed_idx]]], axis=1).astype(np.int64)
    removed_reason = reason[removed_idx]
    refine_info = {}
    if options.refine:  # 7. bundle adjustment of the inliers, then the outlier rule once more
        from .refinement import refine_cleaned

        out, refine_info, rows, why, errors_after = refine_cleaned(
            out, sigma_px, factor, options.norm or "inf", options.min_track_length,
            options.refine_intrinsics, quiet=options.quiet_colmap)
        removed = np.concatenate([removed, rows])
        removed_reason = np.concatenate([removed_reason, [REASONS.index(w) for w in why]]).astype(np.int64)
        remove_points = remove_points | ~np.isin(scene.point_ids, list(out.point3D_ids()))
        timings["refine"] = refine_info["seconds"]
        logger.info("refine: mean error of kept observations %.3f -> %.3f px, %d more observations removed",
                    refine_info["error_px_before_ba"]["mean"], refine_info["error_px_final"]["mean"],
                    len(rows))
    timings["total"] = time.perf_counter() - t0
    counts = {
        "images": scene.num_images, "frames": scene.num_frames,
        "observations_before": scene.num_observations, "points_before": scene.num_points,
        "observations_after": int(scene.num_observations - len(removed_reason)),
        "points_after": int((~remove_points).sum()),
        "removed_outliers": int(outlier.sum()),
        "removed_by_stage1": decision_info["removed_by_stage1"],
        "removed_by_stage2_only": decision_info["removed_by_stage2_only"], "removed_points": int(remove_points.sum()),
        "far_points": int(far.sum()), "unsolved_points": int(unsolved_points.sum()),
        "components": len(parts), "skipped_components": sum(c.get("status") != "solved" for c in components),
        "frames_without_observations": int(degenerate.frames_without_observations(scene).sum()),
        "repeated_in_image": degenerate.repeated_in_image(scene),
    }
    if unsolved_points.any():
        logger.warning("%d points in %d skipped component(s) were left as they were (see the report's components)",
                       int(unsolved_points.sum()), counts["skipped_components"])
    if far.any():
        logger.info("%d points below %.2f deg triangulation angle were %s", int(far.sum()),
                    options.min_triangulation_angle,
                    "dropped" if options.far_points == "drop" else
                    "kept out of the LP, left in place"
                    + (" and their observations tested" if stage == "refit" else ""))
    return CleanResult(
        reconstruction=out, removed=removed, removed_reason=removed_reason,
        removed_point_ids=scene.point_ids[remove_points], sigma_px=sigma_px,
        sigma_auto=options.sigma == "auto", noise_px=noise_px, counts=counts,
        before=ReprojectionStats.of(errors_before), after=ReprojectionStats.of(errors_after),
        timings=timings, components=components, far_point_ids=scene.point_ids[far],
        estimator=options.estimator, estimator_info=infos[0] if len(infos) == 1 else {"components": len(infos)},
        refine=refine_info, decision=decision_info,
    )


def refit_stage(scene: Scene, solved: np.ndarray, stage1_outlier: np.ndarray, t_est: np.ndarray, X_est: np.ndarray,
                tau_px: np.ndarray, cameras: str = "auto", recalibrate: decision.DecisionOptions | None = None):
    """Stage 2 on the observations ``solved`` (N,): see :mod:`colmap_linf.decision`.

    ``recalibrate`` (the threshold was calibrated, not given): after the first
    decision the noise is estimated again from the residuals under the refit
    geometry, and where that threshold is lower the test runs once more with it
    (a bundle adjustment that absorbed the errors inflates the input's residuals,
    hence its noise estimate).

    Returns ``(outlier (N,), frame_translations (F, 3), points (P, 3), tau_px (N,), info)``;
    outside ``solved`` the stage-1 values are returned unchanged.
    """
    outlier, t_out, X_out, tau_out = stage1_outlier.copy(), t_est.copy(), X_est.copy(), tau_px.copy()
    if not solved.any():
        return outlier, t_out, X_out, tau_out, {"cameras": None}
    part = subset(scene, solved)
    sub, tau = part.scene, tau_px[part.observations]
    kept1 = ~stage1_outlier[part.observations]
    candidates = {"input": (sub.frame_translations, sub.points), "estimate": (t_est[part.frames], X_est[part.points])}
    if cameras not in candidates and cameras != "auto":
        raise InputError(f"decision_cameras must be 'auto', 'input' or 'estimate', not {cameras!r}")
    name, quality = decision.choose_cameras(sub, candidates, kept1, tau, cameras)
    t_c, X_c = candidates[name]
    r, z = decision.pixel_residuals(sub, t_c, X_c)
    near = (np.linalg.norm(r, axis=1) <= tau) & (z > 0)
    start = kept1 & near
    # a point that the input's BA pulled towards its errors keeps few observations within tau: there the
    # start is, per point, the larger consensus of the chosen geometry's set and stage 1's (ties: geometry)
    n_start = np.bincount(sub.obs_point[start], minlength=sub.num_points)
    n_kept = np.bincount(sub.obs_point[kept1], minlength=sub.num_points)
    pulled = (n_start < np.maximum(2, 0.5 * n_kept))[sub.obs_point]
    if pulled.any():  # on the pulled points' observations only (a few percent)
        pp = subset(sub, pulled)
        start = start.copy()
        start[pp.observations] = decision.point_consensus(
            pp.scene, t_c[pp.frames], X_c[pp.points], [start[pp.observations], near[pp.observations],
                                                       kept1[pp.observations]], tau[pp.observations])
    res = decision.refit_decide(sub, t_c, X_c, start, tau)
    info = {"cameras": name, "camera_fit": quality, **res.record}
    if recalibrate is not None:
        r2, z2 = decision.pixel_residuals(sub, t_c, res.points)
        thr2 = decision.calibrated_threshold(r2, sub.image_camera_ids[sub.obs_image], recalibrate, z2 > 0)
        tau2 = np.minimum(thr2.tau_px, tau)
        info["recalibrated"] = {"noise_px": thr2.noise_px, "threshold_px_min": float(tau2.min()),
                                "threshold_px_max": float(tau2.max()), "lowered": int(np.sum(tau2 < tau))}
        if np.any(tau2 < tau):
            res = decision.refit_decide(sub, t_c, res.points, res.inliers, tau2, recalibrate)
            info.update({k: v for k, v in res.record.items() if k != "start_inliers"})
        tau = tau2
    outlier[part.observations] = ~res.inliers
    t_out[part.frames] = t_c
    X_out[part.points] = res.points
    tau_out[part.observations] = tau
    return outlier, t_out, X_out, tau_out, info


def far_point_outliers(scene: Scene, far: np.ndarray, solved: np.ndarray, outlier: np.ndarray,
                       frame_translations: np.ndarray, tau_px: np.ndarray) -> tuple[np.ndarray, int]:
    """Points kept out of the LP (``far`` (P,)) keep their position; an observation of theirs whose residual
    exceeds ``tau_px`` under the stage-2 cameras (or that lies behind its camera) is an outlier.

    Only points all of whose frames were solved are tested. Returns the updated (N,) outlier mask and how
    many observations it added. A bundle adjustment can push a point far away to absorb an error (its
    parallax then drops below the angle): without this test its wrong observations were never judged.
    """
    frame_solved = np.zeros(scene.num_frames, bool)
    frame_solved[scene.obs_frame[solved]] = True
    ok = far.copy()
    np.logical_and.at(ok, scene.obs_point, frame_solved[scene.obs_frame])
    test = ok[scene.obs_point]
    if not test.any():
        return outlier, 0
    part = subset(scene, test)
    r, z = decision.pixel_residuals(part.scene, frame_translations[part.frames], part.scene.points)
    bad = (np.linalg.norm(r, axis=1) > tau_px[part.observations]) | (z <= 0)
    out = outlier.copy()
    out[part.observations[bad]] = True
    return out, int(np.sum(bad & ~outlier[part.observations]))


def clean_model(input_path, output_path, options: CleanOptions | None = None, fmt: str | None = None,
                overwrite: bool = False) -> CleanResult:
    """Read a model folder, clean it, write the result (atomically) to ``output_path``."""
    from pathlib import Path

    options = options or CleanOptions()
    _check_options(options)  # before reading: a refused option costs nothing
    src, dst = Path(input_path), Path(output_path)
    in_fmt = colmap_io.detect_format(src)
    colmap_io.check_output_path(src, dst, overwrite)
    if dst.exists() and not overwrite:
        raise InputError(f"output folder {str(dst)!r} exists (use --overwrite to replace it)")
    if fmt not in (None, "bin", "txt"):
        raise InputError("format must be 'bin' or 'txt'")
    t0 = time.perf_counter()
    with progress.stage("reading model"):
        rec = colmap_io.read_reconstruction(src, quiet=options.quiet_colmap)
    t_read = time.perf_counter() - t0
    with progress.stage("cleaning"):
        result = clean(rec, options)
    t1 = time.perf_counter()
    with progress.stage("writing model"):
        colmap_io.write_reconstruction(result.reconstruction, dst, fmt or in_fmt, overwrite=overwrite,
                                       quiet=options.quiet_colmap)
    result.timings = {"read": t_read, **result.timings, "write": time.perf_counter() - t1}
    result.timings["total"] = result.timings["read"] + result.timings["total"] + result.timings["write"]
    return result
