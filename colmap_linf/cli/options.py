"""The options of the ``colmap-linf`` commands, defined once.

``clean``, ``clean-many`` and ``clean-partitioned`` apply the decorator
lists they offer (:func:`clean_options`) and turn the parsed keywords into
:class:`~colmap_linf.pipeline.options.CleanOptions` with :func:`build_clean_options`.
Options whose meaning depends on the estimator (``--outlier-factor``,
``--depth-weighted``, ``--norm`` and every estimator flag) default to None,
"not given": only what the user gave is passed on, so a default never
triggers the library's refusal of an option the chosen estimator does not
use. The options every command spells the same way (``-o``, ``--format``,
``-q``, ``-v``, ...) are the decorators below :func:`clean_options`.

Building the options (and so ``--help``) imports neither the estimators nor
the solvers (numpy, scipy): tests/test_startup.py checks it.
"""

from __future__ import annotations

from pathlib import Path

import click

from .. import estimators
from ..errors import InputError


def sigma_value(ctx, param, value) -> float | str:
    """``--sigma``: a positive number of pixels or ``auto``."""
    if str(value).strip().lower() == "auto":
        return "auto"
    try:
        sigma = float(value)
    except ValueError:
        raise click.BadParameter(f"{value!r} is neither a number of pixels nor 'auto'") from None
    if not 0 < sigma < float("inf"):
        raise click.BadParameter(f"must be a positive number of pixels, not {value}")
    return sigma


# The solver choices, spelled out so that building the commands (and ``--help``) does not import the solvers
# (numpy, scipy); tests/test_startup.py checks them against the registry. The estimator names come from the
# estimator registry itself, which is light.
SOLVER_NAMES = ("clarabel", "fast", "highs")


def estimator_names() -> list[str]:
    """The ``--estimator`` choices, sorted (the registry's names)."""
    return estimators.names()


def solver_names() -> list[str]:
    """The ``--solver`` choices, sorted."""
    return sorted(SOLVER_NAMES)


# ----------------------------------------------------------------------------- the estimator flags
# The flags are declared where each estimator registers (colmap_linf.estimators.options); the registry is light
# (no numpy at import), so --help can list them.


def _estimator_flags() -> list:
    """A click option for every estimator flag (each once; a value not given is None)."""
    out = []
    for f in sorted(estimators.cli_flags(), key=lambda f: f.flag):
        if f.type is bool:
            out.append(click.option(f.flag, f.dest, is_flag=True, default=None, help=f.help + "."))
        else:
            out.append(click.option(f.flag, f.dest, type=f.click_type(), default=None, help=f.help + "."))
    return out


def _estimator_options(estimator: str, kw: dict) -> dict:
    """``CleanOptions.estimator_options`` from the parsed keywords; refuses a flag ``estimator`` does not use."""
    return estimators.options_from_flags(estimator, {f.flag: kw.get(f.dest) for f in estimators.cli_flags()})


# ----------------------------------------------------------------------------- the options of the clean commands


def _core() -> list:
    """Every command: the estimator, its threshold and the estimator-dependent options."""
    return [
        click.option("--sigma", default="auto", show_default=True, callback=sigma_value,
                     help="LP band in pixels (outlier threshold (1 + outlier factor) x sigma), or 'auto': the "
                          "threshold from the robust noise level of each camera at --false-alarm, never below "
                          "--mapper-max-error."),
        click.option("--false-alarm", default=None, type=click.FloatRange(min=0, max=1, min_open=True, max_open=True),
                     help="--sigma auto: false-alarm level of one observation under Gaussian noise "
                          "[default: 1e-4, 4.29 x the noise level]."),
        click.option("--mapper-max-error", default=None, type=click.FloatRange(min=0),
                     help="--sigma auto: the mapper's own filter in px; the threshold never goes below it "
                          "[default: 4, COLMAP's and GLOMAP's; 0 = no floor]."),
        click.option("--estimator", default="l1", show_default=True, type=click.Choice(estimator_names()),
                     help="Estimator (see README)."),
        click.option("--solver", default=None, type=click.Choice(solver_names()),
                     help="LP backend [default: the library default]."),
        click.option("--min-track-length", default=2, show_default=True, type=click.IntRange(min=2),
                     help="Delete points left with fewer observations."),
        click.option("--outlier-factor", default=None, type=click.FloatRange(min=0, min_open=True),
                     help="l1, dk, irlp, irqp: outlier when slack/depth > factor x sigma [default: 0.25, the "
                          "paper's 1/4]."),
        click.option("--depth-weighted", is_flag=True, default=None,
                     help="l1, dk: second L1 pass weighted by 1/depth (paper section 4.3)."),
        click.option("--norm", default=None, type=click.Choice(["inf", "1", "2"]),
                     help="Residual norm of one observation (2: second-order cone programs; prox: its p) "
                          "[default: inf]."),
        click.option("--min-tri-angle", default=0.5, show_default=True, type=click.FloatRange(min=0),
                     help="Degrees; points with a smaller triangulation angle are kept out of the LP."),
        click.option("--far-points", default="keep", show_default=True, type=click.Choice(["keep", "drop"]),
                     help="Points below --min-tri-angle: keep them in place (the refit stage still removes their "
                          "observations above the threshold) or drop them."),
        click.option("--time-limit", default=None, type=click.FloatRange(min=0, min_open=True),
                     help="Seconds allowed per solver call."),
        *_estimator_flags(),
    ]


def _whole_model() -> list:
    """``clean`` and ``clean-many`` (one LP per component of a whole model), not ``clean-partitioned``."""
    return [
        click.option("--decision", default=None, type=click.Choice(["refit", "estimator"]),
                     help="Who decides each observation: 'refit' re-triangulates from the estimator's inliers and "
                          "tests every observation by its studentized residual; 'estimator': the estimator's own "
                          "rule (the papers') [default: refit]."),
        click.option("--decision-cameras", default=None, type=click.Choice(["auto", "input", "estimate"]),
                     help="--decision refit: the cameras it tests with: the input's, the estimator's, or 'auto', "
                          "the set more stage-1 inliers fit [default: auto]."),
        click.option("--fix-cameras", is_flag=True,
                     help="Triangulation only: keep every pose, re-estimate and clean points."),
        click.option("--refine", is_flag=True,
                     help="Bundle-adjust the inliers afterwards (pycolmap), then re-apply the outlier rule once."),
        click.option("--refine-intrinsics", is_flag=True,
                     help="With --refine (implies it): refine focal length and distortion too."),
        click.option("--max-memory", default=None,
                     help="Refuse models whose LP would need more memory, e.g. 8G [default: 80% of physical "
                          "memory; 0 = no check]."),
    ]


def _run() -> list:
    """Every command: where it runs, what it prints, whether it may replace outputs."""
    return [
        click.option("--workers", type=click.IntRange(min=0), default=None,
                     help="Workers of a local Dask cluster (0: one per core) [default: clean serial; clean-many and "
                          "clean-partitioned one per core]."),
        click.option("--scheduler", default=None,
                     help="Address of a running Dask scheduler (e.g. tcp://10.0.0.5:8786) instead of a local "
                          "cluster."),
        click.option("--overwrite", is_flag=True,
                     help="Replace existing outputs (each only once its replacement is complete)."),
        quiet_option(),
        verbose_option(),
    ]


def clean_options(command: str):
    """The decorator adding the shared options of ``command`` (clean, clean-many or clean-partitioned)."""
    return _apply(_core() + (_whole_model() if command in ("clean", "clean-many") else []) + _run())


def _apply(options: list):
    """One decorator applying ``options`` in order (the first is listed first by ``--help``)."""

    def deco(fn):
        for opt in reversed(options):
            fn = opt(fn)
        return fn

    return deco


def build_clean_options(**kw):
    """:class:`CleanOptions` from the parsed keywords of :func:`clean_options` (others are ignored).

    The options are built in one go and checked before anything runs (before
    a cluster starts or a model is read). The runtime executor is not one of
    them: the command passes it separately.

    Raises
    ------
    InputError
        An estimator flag the chosen estimator does not use, ``--solver`` or
        ``--time-limit`` with an estimator that solves no LP, or any option
        the library refuses (:func:`colmap_linf.pipeline.options.validate`:
        ``outlier_factor``, ``depth_weighted`` and ``norm`` included).
    """
    from ..pipeline.options import CleanOptions, validate

    estimator = kw["estimator"]
    estimator_options = _estimator_options(estimator, kw)
    _refuse_lp_options(estimator, kw)
    refine_intrinsics = bool(kw.get("refine_intrinsics"))
    opts = CleanOptions(
        sigma=kw["sigma"], estimator=estimator, min_track_length=kw["min_track_length"],
        outlier_factor=kw["outlier_factor"], depth_weighted=kw["depth_weighted"], norm=kw["norm"],
        min_triangulation_angle=kw["min_tri_angle"], far_points=kw["far_points"], time_limit=kw["time_limit"],
        quiet_colmap=not kw["verbose"], estimator_options=estimator_options,
        false_alarm=kw.get("false_alarm"), mapper_max_error=kw.get("mapper_max_error"),
        decision=kw.get("decision"), decision_cameras=kw.get("decision_cameras"),
        fix_cameras=bool(kw.get("fix_cameras")), refine=bool(kw.get("refine")) or refine_intrinsics,
        refine_intrinsics=refine_intrinsics, max_memory=kw.get("max_memory"),
        **({"solver": kw["solver"]} if kw.get("solver") else {}),  # not given: the library default
    )
    validate(opts)
    return opts


def _refuse_lp_options(estimator: str, kw: dict) -> None:
    """``--solver`` and ``--time-limit`` mean nothing to proximal splitting (bundle adjustment, no LP)."""
    if estimators.get(estimator).uses_solver:
        return
    for name, flag in (("solver", "--solver"), ("time_limit", "--time-limit")):
        if kw.get(name) is not None:
            raise InputError(f"{flag} does not apply to estimator {estimator!r} (it solves no LP or cone program)")


# ----------------------------------------------------------------------------- options of several commands


def output_option():
    """``-o/--output`` of ``clean`` and ``clean-partitioned``: the cleaned model's folder."""
    return click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
                        help="Folder for the cleaned model (must not exist unless --overwrite).")


def report_option(help_text: str):
    """``--report FILE``: the JSON report."""
    return click.option("--report", type=click.Path(dir_okay=False, path_type=Path), help=help_text)


def format_option():
    """``--format bin|txt`` of the written model."""
    return click.option("--format", "fmt", type=click.Choice(["bin", "txt"]), default=None,
                        help="Output format [default: the input's].")


def json_option(what: str):
    """``--json``: print ``what`` as JSON on stdout and nothing else."""
    return click.option("--json", "as_json", is_flag=True, help=f"Print {what} as JSON on stdout (nothing else).")


def quiet_option():
    """``-q/--quiet``."""
    return click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors.")


def verbose_option(own_output: str = "COLMAP's own log output"):
    """``-v/--verbose``: debug logging and the libraries' own output (hidden otherwise)."""
    return click.option("-v", "--verbose", is_flag=True, help=f"Debug logging, and {own_output}.")

