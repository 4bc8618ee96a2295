"""The frame-point graph split into independent parts, each solved in its own gauge and mapped back.

A part is a connected component of the frame-point graph (or, with
``fix_cameras``, a group of points: every pose is fixed, so the points
decouple). :func:`solve_component` fixes the gauge of one part (its most
observed frame at the origin, depths >= 1), builds the residual model, runs
the estimator and maps the estimate back to the input frame with the scale
and translation that best align its camera centres to the input ones
(:func:`align_to_input`). :func:`solve_components` runs every part as a task
of an executor and gathers the results on the whole scene.

Plain numpy in and out: the one exception is the context of estimators that
need the model itself (prox: its bundle-adjustment x-step), built through the
adapter in this process.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import estimators
from ..errors import InputError
from ..estimators.subproblems import estimate_in_chunks
from ..log import logger
from ..memory import release_freed_memory
from ..parallel import SerialExecutor
from ..problem import build_residual_model
from ..problem.residuals import input_theta
from ..scene import Scene, connected_components, point_groups, subset
from ..solvers import SolverOptions, get_backend
from . import degenerate, limits
from .options import CleanOptions

# ---------------------------------------------------------------------------
# the estimator contract (colmap_linf.estimators.registry), in one place


def needs_context(estimator: str) -> bool:
    """True if the estimator needs the pycolmap model (:func:`estimate_context`): it runs in this process."""
    return estimators.get(estimator).needs_context


def run_estimator(estimator: str, model, sigma: np.ndarray, est_options, solver: str, solver_options: SolverOptions,
                  px_per_norm: np.ndarray, context=None, chunk_points: np.ndarray | None = None):
    """Run ``estimator`` on the residual model; ``chunk_points`` (N,): independent points, solved in chunks."""
    spec = estimators.get(estimator)
    if chunk_points is not None:  # independent points: chunks (faster than one batched program)
        return estimate_in_chunks(spec.estimate, model, chunk_points, sigma, est_options, get_backend(solver),
                                  solver_options, px_per_norm=px_per_norm)
    return spec.estimate(model, sigma, est_options, get_backend(solver), solver_options, px_per_norm=px_per_norm,
                         context=context)


def estimate_context(reconstruction, sub: Scene, model, ref: int, est_options, quiet: bool):
    """What the prox estimators need beyond the model: the input as theta, pixel scale, the BA x-step."""
    from ..colmap_io.bundle_adjustment import make_ba_x_step
    from ..estimators import EstimateContext
    x_step = None
    if getattr(est_options, "x_step", None) == "pycolmap":
        x_step = make_ba_x_step(reconstruction, sub, model, ref, est_options.x_step_iterations, quiet)
    # the input in the model's own gauge (_gauge): with --fix-cameras the world frame, not input_theta's shift
    return EstimateContext(initial_theta=model.theta_input, norm_per_px=sub.obs_norm_per_px,
                           x_step=x_step)


# ---------------------------------------------------------------------------
# back to the input frame


@dataclass(frozen=True)
class Alignment:
    """``x -> scale x + shift``: an estimate's camera centres onto the input's (rotations are shared)."""

    scale: float
    shift: np.ndarray  # (3,)

    def points(self, X: np.ndarray) -> np.ndarray:
        return self.scale * X + self.shift

    def translations(self, rotations: np.ndarray, centers: np.ndarray) -> np.ndarray:
        """rig_from_world translations of frames with these rotations and (unaligned) centres."""
        return -np.einsum("fab,fb->fa", rotations, self.points(centers))


def align_to_input(est: np.ndarray, ref: np.ndarray, fixed_scale: bool = False,
                   allow_mirror: bool = False) -> Alignment:
    """The (s, T) minimising sum ||s est + T - ref||^2 over camera centres. Rotations are shared, so no rotation.

    ``fixed_scale``: s = 1 (a rig with known sensor offsets fixes the scale; rescaling would break it).
    Raises :class:`InputError` when the centres coincide, or when the estimate is mirrored (s <= 0)
    unless ``allow_mirror``.
    """
    me, mr = est.mean(axis=0), ref.mean(axis=0)
    if fixed_scale:
        return Alignment(1.0, mr - me)
    de, dr = est - me, ref - mr
    denom = float(np.sum(de * de))
    if denom <= 1e-300:
        raise InputError("all estimated camera centres coincide: the scale cannot be recovered")
    s = float(np.sum(de * dr)) / denom
    if not s > 0 and not allow_mirror:
        raise InputError("the estimate is mirrored against the input (negative scale)")
    return Alignment(s, mr - s * me)


# ---------------------------------------------------------------------------
# one component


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


def _gauge(sub: Scene, est_options, fix_cameras: bool):
    """(residual model, reference frame, the estimator's options for it) of one component; the model carries
    the input placement in its gauge (``theta_input``)."""
    ref = int(np.argmax(np.bincount(sub.obs_frame, minlength=sub.num_frames)))
    if not fix_cameras:  # a rig's sensor offsets get a free scale lambda: the problem stays homogeneous
        fixed = np.zeros(sub.num_frames, bool)
        fixed[ref] = True
        rig = bool(np.any(sub.sensor_translations != 0))
        model = build_residual_model(sub, fixed, np.zeros((sub.num_frames, 3)), rig_scale=rig)
        model.theta_input = input_theta(sub, model, ref)
        return model, ref, est_options
    model = build_residual_model(sub, np.ones(sub.num_frames, bool), sub.frame_translations)
    model.theta_input = model.layout.join(sub.frame_translations, sub.points)  # every frame fixed: the points
    if "min_depth" in type(est_options).__dataclass_fields__:
        # the input poses fix the scale: depth >= 1 would be a real constraint, not a gauge.
        # Cheirality only: depth >= 1e-3 x the median input depth.
        z = sub.normalized_residuals()[1]
        est_options = replace(est_options, min_depth=1e-3 * float(np.median(z[z > 0])) if np.any(z > 0) else 1e-6)
    return model, ref, est_options


def _unchanged(sub: Scene, status: str, info: dict, build_s: float, solve_s: float) -> ComponentSolution:
    """A component that cannot be mapped back: the caller leaves it as it was."""
    return ComponentSolution(sub.frame_translations, sub.points, np.zeros(sub.num_observations, bool),
                             record={"status": status, "frame_ids": [int(f) for f in sub.frame_ids]},
                             info=info, build_seconds=build_s, solve_seconds=solve_s)


def solve_component(item: tuple[Scene, np.ndarray], estimator: str, est_options, solver: str,
                    solver_options: SolverOptions, fix_cameras: bool = False,
                    context_factory=None) -> ComponentSolution:
    """Solve one connected component ``(sub_scene, sigma_obs)`` (>= 2 frames) in its own gauge.

    Fixes the most observed frame at the origin (or, with ``fix_cameras``,
    every frame at its input pose: the points then decouple and need no
    alignment), runs the estimator, and maps the estimate back to the input
    frame (:func:`align_to_input`). Plain numpy in and out, so it can run as
    a task on any worker. ``context_factory(sub, model, ref, options)`` builds
    the extra input of estimators that need the model (:func:`needs_context`);
    those run in this process.
    """
    sub, sigma = item
    tb = time.perf_counter()
    model, ref, comp_options = _gauge(sub, est_options, fix_cameras)
    ts = time.perf_counter()
    context = (context_factory(sub, model, ref, comp_options)
               if needs_context(estimator) and context_factory is not None else None)
    chunks = sub.obs_point if fix_cameras and context is None and counts_over_the_model(est_options) is None \
        else None
    res = run_estimator(estimator, model, sigma, comp_options, solver, solver_options, 1.0 / sub.obs_norm_per_px,
                        context, chunks)
    te = time.perf_counter()
    theta = res.theta
    if model.layout.scale_column >= 0:  # back to metric units: the sensor offsets at their true length
        lam = float(theta[model.layout.scale_column])
        if not lam > 1e-12 * max(1.0, float(np.abs(theta).max())):
            return _unchanged(sub, "skipped: the rig's sensor offsets collapse (lambda <= 0)", res.info,
                              ts - tb, te - ts)
        theta = theta / lam
    t_est, X_est = model.layout.split(theta, model.fixed_translations)
    if fix_cameras:
        t_out, X_out, s = sub.frame_translations, X_est, 1.0
    else:  # back to the input frame: scale + translation of the centres (rotations are the input's)
        C_est = sub.frame_centers(t_est)
        try:
            align = align_to_input(C_est, sub.frame_centers(), fixed_scale=bool(np.any(sub.sensor_translations != 0)))
        except InputError as exc:
            return _unchanged(sub, f"skipped: {exc}", res.info, ts - tb, te - ts)
        t_out, X_out, s = align.translations(sub.frame_rotations, C_est), align.points(X_est), align.scale
    record = dict(status="solved", reference_frame_id=int(sub.frame_ids[ref]), scale=s,
                  outliers=int(res.outliers.sum()), objective=res.objective,
                  solver_seconds=float(sum(r.seconds for r in res.solves)),
                  iterations=int(sum(r.iterations for r in res.solves)),
                  backend=_backends_used(res.solves))
    record.update({k: v for k, v in res.info.items() if np.isscalar(v)})
    return ComponentSolution(frame_translations=t_out, points=X_out, outliers=np.asarray(res.outliers, bool),
                             record=record, info=res.info, build_seconds=ts - tb, solve_seconds=te - ts)


# ---------------------------------------------------------------------------
# every component of a scene


@dataclass
class Parts:
    """The independent parts of a scene (``Subset``s), and the camera layout of each."""

    parts: list
    layouts: list  # degenerate.camera_layout of each part, or "single"

    def solvable(self, k: int) -> bool:
        return self.parts[k].scene.num_frames >= 2 and self.layouts[k] != "coincident"


def counts_over_the_model(est_options) -> str | None:
    """The option of the estimator's options that counts over the whole problem (kk's ``num_outliers`` > 0,
    sh's ``max_removed``), as "field (--flag)", or None: with every pose fixed its points are then solved as
    one problem, not in groups or chunks, each of which would get the whole count (``kk --num-outliers 29
    --fix-cameras`` removed 58). (sh-prox's ``max_removed`` is a fraction, the same for every part.)"""
    from ..estimators.options import KKOptions, SHOptions

    if isinstance(est_options, KKOptions) and est_options.num_outliers > 0:
        return "num_outliers (--num-outliers)"
    if isinstance(est_options, SHOptions) and est_options.max_removed is not None:
        return "max_removed (--max-removed)"
    return None


def split_components(scene: Scene, in_lp: np.ndarray, options: CleanOptions, est_options=None) -> Parts:
    """The parts of the observations ``in_lp``: connected components, or with fix_cameras groups of points
    (one group when the estimator's options count over the whole problem, :func:`counts_over_the_model`).

    Refuses (:class:`InputError`) before anything is built if one part's LP would not fit in memory.
    """
    count = None if est_options is None else counts_over_the_model(est_options)
    if options.fix_cameras:  # every pose kept: the points decouple, groups of them are independent tasks
        if count is not None:
            logger.info("%s counts over the whole model: its points are solved as one problem (not in groups of "
                        "%d points, nor in chunks)", count, options.points_per_task)
        parts = point_groups(scene, in_lp, options.points_per_task if count is None else max(scene.num_points, 1))
    else:
        n_comp, labels = connected_components(scene, in_lp)
        parts = [subset(scene, in_lp & (labels[scene.obs_frame] == comp)) for comp in range(n_comp)]
    for comp, part in enumerate(parts):
        if part.scene.num_frames >= 2:
            limits.check_memory(part.scene.num_observations, part.scene.num_frames, part.scene.num_points,
                                options.solver, options.max_memory, what=f"component {comp} of the model")
    scale = degenerate.scene_scale(scene)
    layouts = [degenerate.camera_layout(part.scene.frame_centers(), scale) if part.scene.num_frames >= 2
               else "single" for part in parts]
    out = Parts(parts, layouts)
    solvable = sum(out.solvable(k) for k in range(len(parts)))
    if count is not None and solvable > 1:
        sizes = ", ".join(str(out.parts[k].scene.num_observations) for k in range(len(parts)) if out.solvable(k))
        raise InputError(f"{count} counts over the whole model, but its {solvable} connected components ({sizes} "
                         "observations) are solved one by one, each with the whole count: drop the count (e.g. "
                         "give --sigma) or clean each component on its own")
    return out


@dataclass
class Stage1:
    """Every part solved, on the whole scene (the input's values where a part was not solved)."""

    frame_translations: np.ndarray  # (F, 3)
    points: np.ndarray  # (P, 3)
    outlier: np.ndarray  # (N,) bool: the estimator's decision
    solved_obs: np.ndarray  # (N,) bool: observations of solved parts
    unsolved_points: np.ndarray  # (P,) bool: points of skipped parts
    components: list  # one record per part
    infos: list = field(default_factory=list)  # the estimator's info of each solved part
    build_seconds: float = 0.0
    solve_seconds: float = 0.0


def _skip_status(sub: Scene) -> str:
    return ("skipped: one frame, no baseline" if sub.num_frames < 2 else
            "skipped: camera centres coincide (pure rotation), translations unidentifiable")


def solve_components(reconstruction, scene: Scene, parts: Parts, sigma_obs: np.ndarray, options: CleanOptions,
                     est_options, executor=None) -> Stage1:
    """Solve every solvable part as a task of ``executor`` (None: serial) and gather the results."""
    executor = executor or SerialExecutor()
    release_freed_memory()  # what unpacking and the threshold freed, before the solver allocates (memory.py)
    context_factory = None
    if needs_context(options.estimator):  # prox needs the pycolmap model for its BA x-step: solved here
        executor = SerialExecutor()

        def context_factory(sub, model, ref, comp_options):
            return estimate_context(reconstruction, sub, model, ref, comp_options, options.quiet_colmap)

    todo = [p for k, p in enumerate(parts.parts) if parts.solvable(k)]
    solutions = iter(executor.map(solve_component, [(p.scene, sigma_obs[p.observations]) for p in todo],
                                  estimator=options.estimator, est_options=est_options, solver=options.solver,
                                  solver_options=SolverOptions(time_limit=options.time_limit),
                                  fix_cameras=options.fix_cameras, context_factory=context_factory))
    out = Stage1(scene.frame_translations.copy(), scene.points.copy(), np.zeros(scene.num_observations, bool),
                 np.zeros(scene.num_observations, bool), np.zeros(scene.num_points, bool), [])
    for k, (part, layout) in enumerate(zip(parts.parts, parts.layouts)):  # one per part
        sub = part.scene
        record = {"frames": sub.num_frames, "points": sub.num_points, "observations": sub.num_observations,
                  "camera_layout": layout}
        sol = next(solutions) if parts.solvable(k) else None
        if sol is None or sol.record.get("status") != "solved":  # skipped, or could not be mapped back
            record.update(sol.record if sol is not None else
                          {"status": _skip_status(sub), "frame_ids": [int(f) for f in sub.frame_ids]})
            out.unsolved_points[part.points] = True
            out.components.append(record)
            continue
        out.frame_translations[part.frames] = sol.frame_translations
        out.points[part.points] = sol.points
        out.outlier[part.observations] = sol.outliers
        out.solved_obs[part.observations] = True
        out.build_seconds += sol.build_seconds
        out.solve_seconds += sol.solve_seconds
        record.update(sol.record)
        out.components.append(record)
        out.infos.append(sol.info)
    return out
