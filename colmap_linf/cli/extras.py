"""The extras of ``clean``: ``--plots DIR`` (:mod:`.plots`) and ``--export-ply DIR`` (:mod:`.ply`).

:func:`check_output_dirs` refuses a folder that cannot be created before any
work; :func:`clean_extras` writes both after the model, each folder complete
or not at all (:func:`colmap_linf.interrupt.staged_folder`).
"""

from __future__ import annotations

from pathlib import Path

from .. import progress
from ..errors import InputError


def check_output_dirs(*dirs) -> None:
    """Fail before any work if an output folder cannot be created (nothing is written on bad input)."""
    for d in dirs:
        if d is None:
            continue
        d = Path(d)
        if d.exists() and not d.is_dir():
            raise InputError(f"{str(d)!r} exists and is not a folder")
        missing = []
        probe = d
        while not probe.exists():
            missing.append(probe)
            probe = probe.parent
        try:  # create and remove again what did not exist: proves it can be created
            d.mkdir(parents=True, exist_ok=True)
            for m in missing:
                m.rmdir()
        except OSError as exc:
            raise InputError(f"cannot create {str(d)!r}: {exc.strerror or exc}") from None


def clean_extras(result, model_dir, plots_dir=None, ply_dir=None, quiet_colmap: bool = True) -> dict:
    """Write ``clean --plots`` and ``--export-ply`` outputs; returns what was written (for the report)."""
    if plots_dir is None and ply_dir is None:
        return {}
    try:
        return _clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap)
    except OSError as exc:
        raise InputError(f"cannot write {exc.filename or 'the output'}: {exc.strerror or exc}") from None


def _clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap) -> dict:
    """Read the input again, then write the PLY files and the plots (each folder staged, then committed)."""
    from .. import colmap_io, interrupt
    from ..colmap_io.model_view import model_view, observation_errors

    def moved(path, tmp, target) -> str:  # a path written in the staging folder, as it is after the commit
        return str(Path(target) / Path(path).relative_to(tmp))

    out: dict = {}
    with progress.stage("reading the input again"):
        before_rec = colmap_io.read_reconstruction(model_dir, quiet=quiet_colmap)
    before, after = model_view(before_rec), model_view(result.reconstruction)
    if ply_dir is not None:
        from .ply import export_clean_ply

        with progress.stage("writing PLY files"), interrupt.staged_folder(ply_dir) as tmp:
            written = export_clean_ply(tmp, before, after)
        out["ply"] = {k: {"path": moved(p, tmp, ply_dir), "points": n} for k, (p, n) in written.items()}
    if plots_dir is not None:
        from .plots import clean_plot_data, write_plots

        data = clean_plot_data(before, after, observation_errors(before_rec),
                               observation_errors(result.reconstruction), result.removed[:, 0])
        with progress.stage("writing plots"), interrupt.staged_folder(plots_dir) as tmp:
            plots = write_plots(tmp, data)
        out["plots"] = {k: moved(p, tmp, plots_dir) for k, p in plots.items()}
    return out
