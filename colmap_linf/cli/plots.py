"""Diagnostic plots of a ``clean`` run (matplotlib, PNG), written by ``clean --plots DIR``."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError


@dataclass
class CleanPlotData:
    """The numbers behind the plots (plain numpy)."""

    errors_before: np.ndarray  # (N,) per-observation reprojection error of the input, px (inf: behind)
    errors_after: np.ndarray  # (N',) the same for the cleaned model
    image_ids: np.ndarray  # (I,) image ids of the input's registered images
    removed_per_image: np.ndarray  # (I,) removed observations per image
    center_shift: np.ndarray  # (I,) camera-centre shift per image, scene units (nan: not in the output)


def clean_plot_data(before, after, errors_before: np.ndarray, errors_after: np.ndarray,
                    removed_image_ids: np.ndarray) -> CleanPlotData:
    """The plot numbers from :class:`~colmap_linf.colmap_io.model_view.ModelView` records of the input and output.

    ``removed_image_ids`` (K,): the image id of every removed observation.
    """
    ids = before.image_ids
    order = np.argsort(ids)
    pos = order[np.searchsorted(ids, removed_image_ids, sorter=order)]
    per_image = np.bincount(pos, minlength=len(ids)) if len(pos) else np.zeros(len(ids), int)
    shift = np.full(len(ids), np.nan)
    both = np.isin(ids, after.image_ids)
    order_a = np.argsort(after.image_ids)
    idx = order_a[np.searchsorted(after.image_ids, ids[both], sorter=order_a)]
    shift[both] = np.linalg.norm(before.centers()[both] - after.centers()[idx], axis=1)
    return CleanPlotData(errors_before=np.asarray(errors_before), errors_after=np.asarray(errors_after),
                         image_ids=ids, removed_per_image=per_image, center_shift=shift)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plots needs matplotlib: pip install matplotlib") from None
    return plt


def write_plots(out_dir: str | os.PathLike, data: CleanPlotData, dpi: int = 100) -> dict[str, str]:
    """Write reprojection_errors.png, removed_per_image.png, camera_shift.png; returns {name: path}."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}

    eb = data.errors_before[np.isfinite(data.errors_before)]
    ea = data.errors_after[np.isfinite(data.errors_after)]
    both = np.concatenate([eb, ea])
    both = both[both > 0]
    lo = max(float(both.min()) if len(both) else 1e-3, 1e-6)
    hi = max(float(both.max()) if len(both) else 1.0, lo * 10)
    bins = np.logspace(np.log10(lo), np.log10(hi), 50)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.hist(np.maximum(eb, lo), bins=bins, alpha=0.6, label=f"before ({len(eb)} obs.)", color="tab:gray")
    ax.hist(np.maximum(ea, lo), bins=bins, alpha=0.6, label=f"after ({len(ea)} obs.)", color="tab:blue")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("reprojection error per observation [px]")
    ax.set_ylabel("observations")
    ax.set_title("Reprojection error before and after cleaning")
    ax.legend()
    fig.tight_layout()
    paths["reprojection_errors"] = str(out / "reprojection_errors.png")
    fig.savefig(paths["reprojection_errors"], dpi=dpi)
    plt.close(fig)

    x = np.arange(len(data.image_ids))
    labels = [str(i) for i in data.image_ids]
    step = max(1, len(x) // 30)
    for name, values, ylabel, title, color in (
        ("removed_per_image", data.removed_per_image, "removed observations", "Removed observations per image",
         "tab:red"),
        ("camera_shift", data.center_shift, "camera-centre shift [scene units]", "Camera-centre shift per image",
         "tab:purple"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.bar(x, np.nan_to_num(values, nan=0.0), color=color, width=0.8)
        ax.set_xticks(x[::step], labels[::step], rotation=90 if len(x) > 15 else 0)
        ax.set_xlabel("image id")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        fig.tight_layout()
        paths[name] = str(out / f"{name}.png")
        fig.savefig(paths[name], dpi=dpi)
        plt.close(fig)
    return paths
