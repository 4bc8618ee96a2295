#!/usr/bin/env python
"""Speed benchmark: ``colmap-linf clean`` against pycolmap's default bundle adjustment, whole processes.

For every case, ``--pairs`` (default 3) alternating runs, each in a fresh
process, in this order::

    clean, BA, [clean --sigma 2,] clean, BA, [clean --sigma 2,] ...

* ``clean``: ``python -m colmap_linf.cli clean MODEL -o OUT``, no other
  option (the summary printed, as a user sees it; the phase timings are read
  from its ``seconds:`` line): the default pipeline (the l1 LP on the ``fast`` solver, then
  the refit decision stage), the output written. ``--sigma2`` adds a third run
  per round with ``--sigma 2``.
* ``BA``: ``colmap_linf.benchmarks.ba_timing.default_ba_roundtrip``: read the
  model with pycolmap, ``pycolmap.bundle_adjustment`` with
  ``BundleAdjustmentOptions()`` as constructed (pycolmap's defaults), write it.

Each run's wall time is taken around the whole process (interpreter start-up
and imports included) and its peak memory is the child's own ``ru_maxrss``
(``os.wait4``). The table gives the medians and the median of the per-round
ratios clean / BA (and their range): the machine is shared, so a ratio of two
runs taken back to back is steadier than either time. The load average is
recorded before every run.

Cases: ``synthetic-45k`` (30 frames x 1,500 points, every point in every frame,
5% gross errors, SIMPLE_RADIAL, seed 0: issue 15's scene), every COLMAP model
under the shared data folder (``*/sparse/0``), ``synthetic-1M`` (100 x 10,000,
5%). ``--quick``: ``synthetic-10k`` (20 x 500) and one round only.

Writes ``speed.json`` and ``speed.md`` into ``--out`` (default
``results/speed/<UTC date>``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# name -> make_scene arguments (every point in every frame, seed 0); 5% gross errors, SIMPLE_RADIAL unless given
SYNTHETIC = {
    "synthetic-10k": {"num_frames": 20, "num_points": 500},
    "synthetic-45k": {"num_frames": 30, "num_points": 1500},
    "synthetic-1M": {"num_frames": 100, "num_points": 10_000},
    # the 45k scene of the speed table up to 2026-12-12 (150 frames x 300 points, 10%, OPENCV): not in the default
    # list, for --table-ba (why that table's BA took 6.36 s)
    "table-45k": {"num_frames": 150, "num_points": 300, "outlier_ratio": 0.10, "camera_model": "OPENCV"},
}
OUTLIER_RATIO = 0.05
TARGETS = {"synthetic-45k": 1.0, "synthetic-1M": None}  # clean / BA; real models: REAL_TARGET
REAL_TARGET = 1.5
TARGET_1M_S, TARGET_1M_MB = 30.0, 2000.0


def data_dir() -> Path | None:
    for d in (ROOT / ".." / "shared" / "data", Path("/work/shared/data")):
        if d.exists():
            return d.resolve()
    return None


def real_models() -> dict[str, Path]:
    data = data_dir()
    if data is None:
        return {}
    out = {}
    for d in sorted(data.iterdir()):
        m = d / "sparse" / "0"
        if any((m / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            out[d.name] = m
    return out


def synthetic_model(work: Path, name: str) -> Path:
    kw = {"outlier_ratio": OUTLIER_RATIO, "seed": 0, **SYNTHETIC[name]}
    path = work / f"{name}_{kw['num_frames']}x{kw['num_points']}"
    if not (path / "points3D.bin").exists():
        from colmap_linf.colmap_io import write_reconstruction
        from colmap_linf.datasets.synthetic import make_scene

        syn = make_scene(**kw)
        write_reconstruction(syn.reconstruction, path, "bin", overwrite=True)
    return path


def run_process(cmd: list[str]) -> dict:
    """Run ``cmd``; wall seconds, the child's own peak RSS (MB) and CPU, exit code, its stdout, last stderr line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    # bytecode as an installed package has it: PYTHONDONTWRITEBYTECODE (set in this workplace's shells) made every
    # child compile colmap_linf's modules from source, 0.1-0.2 s per process (session 11)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    load = os.getloadavg()[0]
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=ROOT, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    out.seek(0)
    err.seek(0)
    tail = err.read().decode(errors="replace").strip().splitlines()
    return {"wall_s": wall, "peak_mb": usage.ru_maxrss / 1024.0, "cpu_s": usage.ru_utime + usage.ru_stime,
            "rc": proc.returncode, "load1": load, "stderr_tail": tail[-1] if tail else "",
            "stdout": out.read().decode(errors="replace")}


def parse_summary(text: str) -> dict:
    """The figures of the summary ``clean`` prints: the ``seconds:`` line and the observation counts."""
    out: dict = {}
    for line in text.splitlines():
        if line.startswith("seconds:"):
            out["timings"] = {k: float(v) for k, v in (item.strip().split(" ") for item in line[8:].split(","))}
        cells = [c.strip() for c in line.replace("\u2502", "|").split("|") if c.strip()]
        if len(cells) == 3 and cells[0] == "observations":
            out["observations"], out["removed"] = int(cells[1]), int(cells[1]) - int(cells[2])
    return out


def run_clean(model: Path, work: Path, extra: list[str]) -> dict:
    """``colmap-linf clean MODEL -o OUT`` as a user runs it (summary printed, no report); figures from the summary."""
    out = work / "clean_out"
    shutil.rmtree(out, ignore_errors=True)
    r = run_process([sys.executable, "-m", "colmap_linf.cli", "clean", str(model), "-o", str(out), *extra])
    r.update(parse_summary(r.pop("stdout")))
    t = r.get("timings", {})
    r["in_process_s"] = t.get("total")
    r["outside_s"] = r["wall_s"] - t["total"] if "total" in t else None  # start-up, imports, summary
    return r


def run_ba(model: Path, work: Path, table_options: bool = False) -> dict:
    out = work / "ba_out"
    shutil.rmtree(out, ignore_errors=True)
    r = run_process([sys.executable, __file__, "--child-ba", str(model), str(out)]
                    + (["--table-options"] if table_options else []))
    r.pop("stdout")  # Ceres' summary (print_summary is on by default)
    line = work / "ba_phases.json"
    if line.exists():
        r["phases"] = json.loads(line.read_text())
        line.unlink()
    return r


def child_ba(src: str, dst: str, table_options: bool = False) -> int:
    from colmap_linf.benchmarks.ba_timing import default_ba_roundtrip

    phases = default_ba_roundtrip(src, dst, table_options=table_options)
    (Path(dst).parent / "ba_phases.json").write_text(json.dumps(phases))
    return 0


def median(xs):
    xs = [x for x in xs if isinstance(x, (int, float))]
    return statistics.median(xs) if xs else None


def summarize(case: dict) -> dict:
    rounds = case["rounds"]
    s = {}
    for kind in ("clean", "ba", "sigma2", "table_ba"):
        runs = [r[kind] for r in rounds if kind in r and r[kind].get("rc") == 0]
        if not runs:
            continue
        s[kind] = {"wall_s": median([r["wall_s"] for r in runs]), "peak_mb": max(r["peak_mb"] for r in runs),
                   "runs": len(runs)}
        if kind == "table_ba":
            s[kind]["ba_s"] = median([r.get("phases", {}).get("ba_s") for r in runs])
        if kind not in ("ba", "table_ba"):
            s[kind]["outside_s"] = median([r.get("outside_s") for r in runs])
            for phase in ("read", "unpack", "build", "solve", "decision", "apply", "write"):
                s[kind][phase] = median([r.get("timings", {}).get(phase) for r in runs])
            s[kind]["removed"] = runs[0].get("removed")
            s[kind]["observations"] = runs[0].get("observations")
            ratios = [r[kind]["wall_s"] / r["ba"]["wall_s"] for r in rounds
                      if kind in r and "ba" in r and r[kind].get("rc") == 0 and r["ba"].get("rc") == 0]
            if ratios:
                s[kind]["ratio"] = statistics.median(ratios)
                s[kind]["ratio_range"] = [min(ratios), max(ratios)]
    s["load1"] = [r[k]["load1"] for r in rounds for k in r]
    return s


def fmt(x, f="{:.2f}"):
    return f.format(x) if isinstance(x, (int, float)) else "-"


def target_for(name: str):
    if name in TARGETS:
        return TARGETS[name]
    return None if name in SYNTHETIC else REAL_TARGET


def table(cases: list[dict]) -> str:
    head = ("| case | obs | clean s | default BA s | clean / BA (range) | target | met | clean peak MB | BA peak MB "
            "| outside s | read | unpack | build | solve | decision | write | removed "
            "| `--sigma 2` s | `--sigma 2` / BA | load |")
    lines = [head, "|" + "---|" * 20]
    for c in cases:
        s = c["summary"]
        cl, ba, s2 = s.get("clean", {}), s.get("ba", {}), s.get("sigma2", {})
        tgt = target_for(c["name"])
        ratio = cl.get("ratio")
        if c["name"] == "synthetic-1M":
            met = ("yes" if (cl.get("wall_s") or 1e9) <= TARGET_1M_S and cl.get("peak_mb", 1e9) <= TARGET_1M_MB
                   else f"no: {fmt(cl.get('wall_s'), '{:.1f}')} s / {TARGET_1M_S:.0f} s, "
                        f"{fmt(cl.get('peak_mb'), '{:.0f}')} / {TARGET_1M_MB:.0f} MB")
            tgt_s = f"<= {TARGET_1M_S:.0f} s, <= {TARGET_1M_MB / 1000:.0f} GB"
        elif tgt is not None and ratio is not None:
            met = "yes" if ratio <= tgt else f"no: {ratio / tgt:.2f}x the target"
            tgt_s = f"<= {tgt:.1f}x"
        else:
            met, tgt_s = "-", "-"
        rr = cl.get("ratio_range")
        loads = s.get("load1") or []
        lines.append(
            f"| {c['name']} | {cl.get('observations', '-')} | {fmt(cl.get('wall_s'))} | {fmt(ba.get('wall_s'))} "
            f"| {fmt(ratio)} ({fmt(rr[0]) if rr else '-'}-{fmt(rr[1]) if rr else '-'}) | {tgt_s} | {met} "
            f"| {fmt(cl.get('peak_mb'), '{:.0f}')} | {fmt(ba.get('peak_mb'), '{:.0f}')} | {fmt(cl.get('outside_s'))} "
            f"| {fmt(cl.get('read'))} | {fmt(cl.get('unpack'))} | {fmt(cl.get('build'))} | {fmt(cl.get('solve'))} "
            f"| {fmt(cl.get('decision'))} | {fmt(cl.get('write'))} | {cl.get('removed', '-')} "
            f"| {fmt(s2.get('wall_s'))} | {fmt(s2.get('ratio'))} "
            f"| {fmt(min(loads), '{:.1f}') if loads else '-'}-{fmt(max(loads), '{:.1f}') if loads else '-'} |")
    return "\n".join(lines)


def machine() -> dict:
    from colmap_linf.colmap_io import get_pycolmap

    pycolmap = get_pycolmap()
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "pycolmap": getattr(pycolmap, "__version__", "?")}
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:
        info["numba"] = None
    try:
        info["cpu"] = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return info


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default results/speed/<UTC date>)")
    ap.add_argument("--quick", action="store_true", help="synthetic-10k and one round only (about 10 s)")
    ap.add_argument("--cases", default=None,
                    help="comma-separated subset of: " + ", ".join(list(SYNTHETIC) + list(real_models())))
    ap.add_argument("--pairs", type=int, default=3, help="alternating rounds per case (default 3)")
    ap.add_argument("--sigma2", action="store_true", help="also time `clean --sigma 2` in every round")
    ap.add_argument("--table-ba", action="store_true",
                    help="also time the BA with the options of the speed table up to 2026-12-12 (intrinsics fixed)")
    ap.add_argument("--table-options", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", default=None, help="folder for generated models and outputs (default: a temp folder)")
    ap.add_argument("--child-ba", nargs=2, metavar=("SRC", "DST"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_ba:
        return child_ba(*args.child_ba, table_options=args.table_options)

    reals = real_models()
    if args.quick:
        names, pairs = ["synthetic-10k"], 1
    else:
        names = args.cases.split(",") if args.cases else ["synthetic-45k", *reals, "synthetic-1M"]
        pairs = args.pairs
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    out = Path(args.out) if args.out else ROOT / "results" / "speed" / date
    out.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="bench_speed_")
    work = Path(args.work) if args.work else Path(tmp)
    work.mkdir(parents=True, exist_ok=True)
    meta = {"date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": machine(), "pairs": pairs, "ba_options": "pycolmap.BundleAdjustmentOptions() defaults",
            "clean_command": "python -m colmap_linf.cli clean MODEL -o OUT"}
    cases = []
    try:
        for name in names:
            if name in SYNTHETIC:
                model = synthetic_model(work, name)
            elif name in reals:
                model = reals[name]
            else:
                print(f"{name}: unknown case or data not found, skipped", flush=True)
                continue
            case = {"name": name, "model": str(model), "rounds": []}
            for k in range(pairs):
                rnd = {"clean": run_clean(model, work, [])}
                rnd["ba"] = run_ba(model, work)
                if args.sigma2:
                    rnd["sigma2"] = run_clean(model, work, ["--sigma", "2"])
                if args.table_ba:
                    rnd["table_ba"] = run_ba(model, work, table_options=True)
                case["rounds"].append(rnd)
                print(f"{name} round {k + 1}: " + ", ".join(
                    f"{kind} {r['wall_s']:.2f} s (rc {r['rc']}, load {r['load1']:.1f})" for kind, r in rnd.items()),
                    flush=True)
            case["summary"] = summarize(case)
            cases.append(case)
            (out / "speed.json").write_text(json.dumps({"meta": meta, "cases": cases}, indent=1))
    finally:
        if not args.work:
            shutil.rmtree(tmp, ignore_errors=True)
    md = table(cases)
    extra = [c for c in cases if "table_ba" in c["summary"]]
    if extra:
        md += ("\n\nBA options: pycolmap's defaults vs the speed table's up to 2026-12-12 (`ba_options()`: focal "
               "length, extra parameters and sensor offsets fixed), whole process / `bundle_adjustment` alone, s:\n\n"
               "| case | default BA process | default BA alone | table-options BA process | table-options BA alone |\n"
               "|---|---|---|---|---|\n")
        for c in extra:
            s = c["summary"]
            alone = median([r["ba"].get("phases", {}).get("ba_s") for r in c["rounds"] if "ba" in r])
            md += (f"| {c['name']} | {fmt(s['ba']['wall_s'])} | {fmt(alone)} | {fmt(s['table_ba']['wall_s'])} "
                   f"| {fmt(s['table_ba'].get('ba_s'))} |\n")
    m = meta["machine"]
    header = (f"# Speed: `clean` (default pipeline) vs pycolmap's default bundle adjustment\n\n"
              f"{meta['date_utc']}, {m.get('cpu', '?')}, {m['cpus']} CPUs, Python {m['python']}, pycolmap "
              f"{m['pycolmap']}, numba {m['numba']}; median of {pairs} alternating round(s) per case, whole "
              f"processes; `load` is the 1-minute load average before the runs (min-max). `outside s`: wall time "
              f"not in the summary's `seconds:` total (interpreter start-up, imports, the printed summary; numba's "
              f"kernel loading is inside `solve`).\n\n")
    (out / "speed.md").write_text(header + md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
