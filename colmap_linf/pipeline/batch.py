"""Clean many models, one Dask task each: ``clean_many(inputs, out_root, options, executor)``.

Every model is read, cleaned and written by its task (on the worker, so the
models never travel through the client); the task returns its report, or a
one-line error if the model could not be cleaned. One bad model is reported
and does not stop the others. Per model, ``OUT_ROOT/<name>/report.json``
holds the report (or the error) and ``OUT_ROOT/<name>/sparse`` the cleaned
model; ``OUT_ROOT/summary.json`` and ``OUT_ROOT/summary.md`` hold one row per
model.
"""

from __future__ import annotations

import glob
import json
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from .. import interrupt
from ..errors import ColmapLinfError, InputError
from ..log import logger
from ..parallel import SerialExecutor
from .clean import clean_model
from .options import CleanOptions

MODEL_FILES = ("cameras", "images", "points3D")


@dataclass
class ModelJob:
    """One model of a batch."""

    name: str  # unique name: the output sub-folder
    input: str  # model folder
    output: str  # OUT_ROOT/<name>/sparse
    report: str  # OUT_ROOT/<name>/report.json


@dataclass
class BatchResult:
    """What :func:`clean_many` returns."""

    rows: list = field(default_factory=list)  # one summary row (dict) per model, in input order
    out_root: str = ""

    @property
    def failed(self) -> list:
        return [r for r in self.rows if r["status"] != "ok"]

    @property
    def ok(self) -> list:
        return [r for r in self.rows if r["status"] == "ok"]


def expand_inputs(patterns) -> list[Path]:
    """Model folders from glob patterns (or folders); a folder holding ``sparse/0`` style sub-models is not
    searched: give the glob that names the model folders (e.g. ``'data/*/sparse/0'``)."""
    if isinstance(patterns, (str, Path)):
        patterns = [patterns]
    found: list[Path] = []
    for pat in patterns:
        hits = sorted(glob.glob(str(pat))) if glob.has_magic(str(pat)) else [str(pat)]
        found.extend(Path(h) for h in hits if Path(h).is_dir())
    seen, out = set(), []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def _names(paths: list[Path]) -> list[str]:
    """Short unique names: the shortest path suffix that tells the models apart."""
    parts = [p.resolve().parts for p in paths]
    for depth in range(1, max((len(p) for p in parts), default=1) + 1):
        names = ["_".join(p[-depth:]).strip("/") or "model" for p in parts]
        if len(set(names)) == len(names):
            return names
    return [f"model{k}" for k in range(len(paths))]


def plan(inputs, out_root) -> list[ModelJob]:
    paths = expand_inputs(inputs)
    if not paths:
        raise InputError(f"no model folder matches {inputs!r}")
    root = Path(out_root)
    return [ModelJob(name, str(p), str(root / name / "sparse"), str(root / name / "report.json"))
            for name, p in zip(_names(paths), paths)]


def clean_one(job: ModelJob, options: CleanOptions, overwrite: bool = False) -> dict:
    """The task: clean one model, write its model and report; never raises for a bad model."""
    t0 = time.perf_counter()
    Path(job.report).parent.mkdir(parents=True, exist_ok=True)
    row = {"name": job.name, "input": job.input, "output": job.output}
    try:
        result = clean_model(job.input, job.output, options, overwrite=overwrite)
    except ColmapLinfError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a bug or a native failure: still isolated, but with the traceback in the report
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    else:
        c = result.counts
        row.update(status="ok", sigma_px=result.sigma_px, frames=c["frames"],
                   observations_before=c["observations_before"], observations_after=c["observations_after"],
                   points_before=c["points_before"], points_after=c["points_after"],
                   removed_outliers=c["removed_outliers"], components=len(result.components),
                   error_median_before=result.before.median, error_median_after=result.after.median)
        report = result.report()
        report.update(input=job.input, output=job.output)
    row["seconds"] = time.perf_counter() - t0
    if row["status"] != "ok":
        report = dict(row)
        row.pop("traceback", None)
    interrupt.write_text_atomic(job.report, json.dumps(report, indent=1))  # complete or absent
    return row


def clean_many(inputs, out_root, options: CleanOptions | None = None, executor=None,
               overwrite: bool = False) -> BatchResult:
    """Clean every model folder matched by ``inputs`` (glob pattern(s)) into ``out_root/<name>/``.

    ``executor``: a :class:`~colmap_linf.parallel.DaskExecutor` (one task per
    model) or None (serial). Each model's own components are solved serially
    inside its task.
    """
    options = options or CleanOptions()
    jobs = plan(inputs, out_root)
    root = Path(out_root)
    root.mkdir(parents=True, exist_ok=True)
    executor = executor or SerialExecutor()
    logger.info("cleaning %d models on %s", len(jobs), getattr(executor, "name", "?"))
    outcomes = executor.map_outcomes(clean_one, jobs, options=options, overwrite=overwrite)
    rows = []
    for job, out in zip(jobs, outcomes):
        if isinstance(out, BaseException):  # the task itself died (e.g. its worker crashed)
            first = (str(out).strip().splitlines() or [""])[0]
            out = {"name": job.name, "input": job.input, "output": job.output, "status": "failed",
                   "error": f"task failed: {type(out).__name__}: {first}"}
            interrupt.write_text_atomic(job.report, json.dumps(out, indent=1))
        rows.append(out)
    result = BatchResult(rows=rows, out_root=str(root))
    interrupt.write_text_atomic(root / "summary.md", summary_table(rows) + "\n")
    interrupt.write_text_atomic(root / "summary.json", json.dumps(rows, indent=1))
    return result


def summary_table(rows: list) -> str:
    """A markdown table, one row per model."""
    head = ["model", "status", "frames", "obs before", "obs after", "outliers", "err med px before/after", "s",
            "error"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["status"] == "ok":
            cells = [r["name"], "ok", str(r["frames"]), str(r["observations_before"]), str(r["observations_after"]),
                     str(r["removed_outliers"]), f"{r['error_median_before']:.3f} / {r['error_median_after']:.3f}",
                     f"{r.get('seconds', 0):.1f}", ""]
        else:
            err = str(r.get("error", "")).replace("|", "/")
            cells = [r["name"], "FAILED", "", "", "", "", "", f"{r.get('seconds', 0):.1f}", err]
        lines.append("| " + " | ".join(cells) + " |")
    ok = sum(r["status"] == "ok" for r in rows)
    lines.append("")
    lines.append(f"{ok} of {len(rows)} models cleaned, {len(rows) - ok} failed")
    return "\n".join(lines)
