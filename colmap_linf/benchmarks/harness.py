"""The benchmark harness: data paths, estimator lists, result tables and files, metrics."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ..colmap_io import get_pycolmap

# every estimator the project plans; the ones not registered yet are skipped with a note
ALL_ESTIMATORS = ("l1", "dk", "irlp", "sh", "kk", "olsson", "linf")


def data_root(explicit: str | os.PathLike | None = None) -> Path:
    """The shared data folder: ``explicit``, ``../shared/data`` from the project root, or /work/shared/data."""
    if explicit:
        return Path(explicit)
    here = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
    for cand in (Path("../shared/data"), here, Path("/work/shared/data")):
        if cand.is_dir():
            return cand
    return Path("../shared/data")


def split_estimators(names) -> tuple[list[str], list[str]]:
    """(available, missing) among ``names``, by the registry ``colmap_linf.estimators.names()``."""
    from ..estimators import names as registered

    names, known = list(names), set(registered())
    return [n for n in names if n in known], [n for n in names if n not in known]


def machine() -> dict:
    """A short description of the machine the numbers come from."""
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
        with open("/proc/meminfo") as f:
            info["memory_gb"] = round(int(f.readline().split()[1]) / 2**20, 1)
    except OSError:
        pass
    try:
        info["pycolmap"] = get_pycolmap().__version__
    except ImportError:
        pass
    return info


def fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "-" if np.isnan(v) else str(v)
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 100:
            return f"{v:.1f}"
        if abs(v) >= 1:
            return f"{v:.2f}"
        if v == 0 or abs(v) >= 1e-3:
            return f"{v:.3f}"
        return f"{v:.1e}"
    return str(v)


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(v) for v in r) + " |")
    return "\n".join(lines)


def to_jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


def write_outputs(out_dir: str | os.PathLike, name: str, data: dict, markdown: str, quiet: bool = False) -> None:
    """``<out>/<name>.json`` and ``<out>/<name>.md``; prints the markdown."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = {"benchmark": name, "machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S"), **data}
    (out / f"{name}.json").write_text(json.dumps(to_jsonable(data), indent=1))
    (out / f"{name}.md").write_text(markdown.rstrip() + "\n")
    if not quiet:
        print(markdown)


def camera_accuracy(est_centers: np.ndarray, true_centers: np.ndarray, align: bool = False) -> float:
    """The accuracy of Dalalyan & Keriven (section 7.2): largest centre error, both sets centred, unit mean distance.

    Both sets are centred and scaled so that the mean distance to the origin
    is one; with ``align`` the estimate is first rotated onto the truth
    (orthogonal Procrustes, proper rotation) for frames that do not share one.
    """
    def norm(c):
        c = c - c.mean(axis=0)
        return c / np.mean(np.linalg.norm(c, axis=1))

    e, t = norm(np.asarray(est_centers, float)), norm(np.asarray(true_centers, float))
    if align:
        u, _, vt = np.linalg.svd(t.T @ e)
        d = np.sign(np.linalg.det(u @ vt))
        R = u @ np.diag([1.0, 1.0, d]) @ vt
        e = e @ R.T
    return float(np.max(np.linalg.norm(e - t, axis=1)))


def mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None], float)
    if len(v) == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
