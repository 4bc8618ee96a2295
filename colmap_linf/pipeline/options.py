"""What :func:`~colmap_linf.pipeline.clean.clean` takes and returns: the options, their check, the result.

:class:`CleanOptions` is the whole configuration (every field has a default);
:func:`validate` refuses a malformed option, or one the chosen estimator does
not use, before any model is read. :class:`CleanResult` is what a clean
returns, with :class:`RemovalReason` naming why each observation went.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import estimators
from ..errors import InputError
from . import limits


class RemovalReason(enum.IntEnum):
    """Why an observation was removed (the value stored in ``CleanResult.removed_reason``)."""

    OUTLIER = 0  # flagged by the estimator (stage 1) and, with decision="refit", confirmed by stage 2
    SHORT_TRACK = 1  # its point was left with fewer than min_track_length observations
    FAR_POINT = 2  # its point lies below the triangulation angle and far_points="drop"
    REFINE_OUTLIER = 3  # --refine: the outlier rule at the bundle-adjusted estimate, or BA's cheirality filter
    REFIT_OUTLIER = 4  # kept by the estimator, removed by the refit stage (stage 2)

    @property
    def label(self) -> str:
        """The name used in reports: ``"outlier"``, ``"short_track"``, ..."""
        return self.name.lower()


@dataclass
class CleanOptions:
    """Options of :func:`~colmap_linf.pipeline.clean.clean`; every field has a default.

    Configuration only: the executor that runs the components is a separate
    argument of :func:`~colmap_linf.pipeline.clean.clean`.
    """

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
    decision: str | None = None  # who decides: "refit" (None; stage 2, colmap_linf.pipeline.decision) or "estimator"
    false_alarm: float | None = None  # sigma auto: per-observation false-alarm level of the threshold (None: 1e-4)
    mapper_max_error: float | None = None  # sigma auto: the mapper's own filter, px; tau never below it (None: 4)
    decision_cameras: str | None = None  # refit: stage 2's start cameras: "auto" (None), "input" or "estimate"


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
    removed_reason: np.ndarray  # (K,) int64, RemovalReason values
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
        return int(np.sum(np.isin(self.removed_reason, [RemovalReason.OUTLIER, RemovalReason.REFIT_OUTLIER])))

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
        auto = ", auto" if self.sigma_auto else ""
        # clean-partitioned records no threshold (its clusters decide by the estimator's own rule): the band only
        where = f"{tau}{auto}; LP sigma {self.sigma_px:.3f} px" if tau else f"LP sigma {self.sigma_px:.3f} px{auto}"
        return (f"removed: {c['removed_outliers']} outlier observations{stages}, {c['removed_points']} points "
                f"({where}; estimator {self.estimator})")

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
            "removed_counts": {r.label: int(np.sum(self.removed_reason == r)) for r in RemovalReason},
        }
        if self.decision:
            out["decision"] = self.decision
        if self.refine:
            out["refine"] = self.refine
        if include_removed:
            out["removed_observations"] = [
                {"image_id": int(a), "point2D_idx": int(b), "point3D_id": int(c), "reason": RemovalReason(r).label}
                for (a, b, c), r in zip(self.removed.tolist(), self.removed_reason.tolist())
            ]
            out["removed_point3D_ids"] = [int(p) for p in self.removed_point_ids]
        return out



def validate(options: CleanOptions) -> None:
    """Refuse a malformed option, or one the chosen estimator does not use (:class:`InputError`).

    Called before anything is read, so that a refused option costs nothing.
    """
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
    if not outlier_factor(options) > 0:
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
    estimator_options(options)  # refuses an option the chosen estimator does not use


def outlier_factor(options: CleanOptions) -> float:
    """The outlier factor in force (None: the paper's 1/4)."""
    return 0.25 if options.outlier_factor is None else float(options.outlier_factor)


def estimator_options(options: CleanOptions):
    """The chosen estimator's options dataclass; a given option it does not use raises InputError."""
    shared = {f.field: getattr(options, f.field) for f in estimators.SHARED_FLAGS}  # None = the estimator's default
    return estimators.make_options(options.estimator, shared, options.estimator_options)
