"""The estimator registry: :func:`register`, :func:`get`, :func:`names`, and the command line's view of it.

Light on purpose (no numpy, scipy or click at import): ``colmap-linf --help``
lists the names and flags from here. An estimator's function is imported on
the first call of :meth:`EstimatorSpec.estimate`. The contract an estimator
follows is in :mod:`colmap_linf.estimators.base`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class CliFlag:
    """One command-line flag of an estimator: ``--flag VALUE`` sets ``options.<field>``.

    ``type`` is ``bool`` (an on/off flag), ``int``, ``float`` or ``str``; ``choices`` restricts a ``str``.
    """

    flag: str
    field: str
    type: type
    help: str
    choices: tuple[str, ...] | None = None

    @property
    def dest(self) -> str:
        """The click parameter name: ``--num-outliers`` -> ``est_num_outliers``."""
        return "est_" + self.flag.lstrip("-").replace("-", "_")

    def click_type(self):
        """The ``type=`` of the click option (``click.Choice`` for choices); imports click."""
        if self.choices is None:
            return self.type
        import click

        return click.Choice(list(self.choices))


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator as registered: its name, options, function and what it needs from the caller.

    ``target`` is ``"module:function"`` inside :mod:`colmap_linf.estimators`, imported on first use.
    ``needs_context``: gets an :class:`~colmap_linf.estimators.base.EstimateContext` (keyword ``context``).
    ``pixel_units``: gets the pixel scale (keyword ``px_per_norm``) and works and reports in pixels.
    ``uses_solver``: solves LPs or cone programs with the backend (``--solver``, ``--time-limit``).
    ``cli_flags``: its flags. ``aliases``: ``(shared field, own field)`` pairs, e.g. ``("norm", "p")``.
    """

    name: str
    options_type: type
    target: str
    needs_context: bool = False
    pixel_units: bool = False
    uses_solver: bool = True
    cli_flags: tuple[CliFlag, ...] = ()
    aliases: tuple[tuple[str, str], ...] = ()

    @property
    def function(self):
        """The estimator's function (imports its module)."""
        module, name = self.target.split(":")
        return getattr(importlib.import_module(f"{__package__}.{module}"), name)

    def estimate(self, model, sigma, options, backend=None, solver_options=None, *, px_per_norm=None,
                 context=None):
        """Run the estimator; ``px_per_norm`` and ``context`` are passed on only if it declared them.

        Returns the function's :class:`~colmap_linf.estimators.base.EstimateResult`.
        """
        kwargs = {}
        if self.pixel_units:
            kwargs["px_per_norm"] = px_per_norm
        if self.needs_context:
            kwargs["context"] = context
        return self.function(model, sigma, options, backend, solver_options, **kwargs)

    @property
    def fields(self) -> tuple[str, ...]:
        """The fields of ``options_type``."""
        return tuple(self.options_type.__dataclass_fields__)

    def field_for(self, name: str) -> str | None:
        """The field of ``options_type`` that takes the shared option ``name`` (directly or by alias), or None."""
        if name in self.options_type.__dataclass_fields__:
            return name
        alias = dict(self.aliases).get(name)
        return alias if alias in self.options_type.__dataclass_fields__ else None


_REGISTRY: dict[str, EstimatorSpec] = {}


def register(name: str, options_type: type, target: str, *, needs_context: bool = False, pixel_units: bool = False,
             uses_solver: bool = True, cli_flags=(), aliases=()) -> EstimatorSpec:
    """Declare the estimator ``name``; see :class:`EstimatorSpec`. Returns the spec.

    Refuses a name registered twice, a flag whose field ``options_type`` lacks, and a flag another
    estimator declares with another type or choices.
    """
    if name in _REGISTRY:
        raise ValueError(f"estimator {name!r} is registered twice")
    spec = EstimatorSpec(name, options_type, target, needs_context, pixel_units, uses_solver, tuple(cli_flags),
                         tuple(aliases))
    known = {f.flag: f for s in _REGISTRY.values() for f in s.cli_flags}
    for f in spec.cli_flags:
        if f.field not in spec.fields:
            raise ValueError(f"{name}: flag {f.flag} sets {f.field!r}, not a field of {options_type.__name__}")
        other = known.get(f.flag)
        if other is not None and (other.type, other.choices) != (f.type, f.choices):
            raise ValueError(f"{name}: flag {f.flag} is declared with another type by another estimator")
    _REGISTRY[name] = spec
    return spec


def _load() -> dict[str, EstimatorSpec]:
    # filled when the package is imported: colmap_linf/estimators/__init__.py imports .options, which registers
    # every estimator, before any submodule (this one included) can be used
    return _REGISTRY


def get(name: str) -> EstimatorSpec:
    """The spec of estimator ``name``; an unknown name raises :class:`InputError`."""
    try:
        return _load()[name]
    except KeyError:
        raise InputError(f"unknown estimator {name!r}; choose one of {', '.join(names())}") from None


def names() -> list[str]:
    """Every estimator name, sorted."""
    return sorted(_load())


def specs() -> list[EstimatorSpec]:
    """Every spec, in registration order."""
    return list(_load().values())


# ---------------------------------------------------------------------------------------------------------------------
# the command line's view


# Fields of CleanOptions that go to the chosen estimator's options when it has them (directly or by alias):
# None = the estimator's default; a value given for an estimator without the field is refused.
SHARED_FLAGS: tuple[CliFlag, ...] = (
    CliFlag("--outlier-factor", "outlier_factor", float, "outlier when slack/depth > factor x sigma"),
    CliFlag("--depth-weighted", "depth_weighted", bool, "second L1 pass weighted by 1/depth"),
    CliFlag("--norm", "norm", str, "per-observation residual norm: inf, 1 (LPs) or 2 (SOCPs, Clarabel)"),
)


def cli_flags() -> list[CliFlag]:
    """Every estimator flag once, in registration order (a flag shared by several estimators: its first declaration)."""
    seen: dict[str, CliFlag] = {}
    for spec in specs():
        for f in spec.cli_flags:
            seen.setdefault(f.flag, f)
    return list(seen.values())


def flag_users(flag: str) -> list[str]:
    """The estimators that declare ``flag``."""
    return sorted(s.name for s in specs() if any(f.flag == flag for f in s.cli_flags))


def not_applicable(what: str, estimator: str, users: list[str]) -> InputError:
    """The one-line refusal of an option the chosen estimator does not use."""
    where = f"it is used by: {', '.join(users)}" if users else "no estimator uses it"
    return InputError(f"{what} does not apply to estimator {estimator!r} ({where})")


def options_from_flags(estimator: str, values: dict) -> dict:
    """``{field: value}`` for the chosen estimator from ``{flag: value or None}`` of every parsed flag.

    A flag given (not None) that ``estimator`` does not declare raises :class:`InputError`.
    """
    fields = {f.flag: f.field for f in get(estimator).cli_flags}
    out = {}
    for flag, value in values.items():
        if value is None:
            continue
        if flag not in fields:
            raise not_applicable(flag, estimator, flag_users(flag))
        out[fields[flag]] = value
    return out


def make_options(estimator: str, shared: dict, extra: dict):
    """The chosen estimator's options dataclass from shared fields (:data:`SHARED_FLAGS`) and its own fields.

    ``shared``: ``{field: value or None}`` (None = the estimator's default); ``extra``: ``{field: value}``
    of the estimator's own options. A value the estimator does not take raises :class:`InputError`.
    """
    spec = get(estimator)
    kwargs = {}
    for f in SHARED_FLAGS:
        value = shared.get(f.field)
        if value is None:
            continue
        target = spec.field_for(f.field)
        if target is None:
            raise not_applicable(f"{f.field} ({f.flag})", estimator,
                                 sorted(s.name for s in specs() if s.field_for(f.field) is not None))
        kwargs[target] = value
    for name in extra:
        if name not in spec.fields:
            raise not_applicable(f"option {name!r}", estimator, sorted(s.name for s in specs() if name in s.fields))
    kwargs.update(extra)
    return spec.options_type(**kwargs)
