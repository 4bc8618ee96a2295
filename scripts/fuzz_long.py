"""Long fuzz run, outside CI: N cases of the generator of tests/test_fuzz.py, with a JSON summary.

    nice -n 15 python scripts/fuzz_long.py                      # 10 000 cases, seed 0
    python scripts/fuzz_long.py --cases 300 --seed 7 --out results/fuzz/try.json
    python scripts/fuzz_long.py --replay results/fuzz/long_seed0.json --failure 0

It imports ``tests/test_fuzz.py`` and runs its two hypothesis tests, ``test_corrupted_real_models`` and
``test_random_degenerate_scenes``, with their own strategies, sources and outcome contract (``run_case``),
so it checks exactly what the test file checks, whatever version of it is in the tree. Only two things
are added, through hypothesis' documented ``.hypothesis.inner_test`` hook: a case that fails (any
exception: a traceback, a broken contract) is recorded and the run goes on, instead of stopping and
shrinking; and every value a case draws is recorded, so that a failure can be replayed exactly
(``--replay``: the same draws are fed back to the same test body).

Cases run in batches of three hypothesis runs of 100 examples: two of corrupted models (hypothesis seeds
``S * 1000 + 2b`` and ``S * 1000 + 2b + 1`` for batch ``b`` of a run with ``--seed S``) and one of
degenerate scenes (seed ``S * 1000 + 2b``), the bounded CI run's ratio (100 + 50). After every case
the summary is rewritten (atomically) to ``--out`` (default ``results/fuzz/long_seed{S}.json``): cases
run (and how many of them distinct: runs with other seeds can repeat a simple case), clean results,
clean errors by kind (the test's outcome string, digits replaced by ``#``; also per source model or scene
format, with the draws of two examples of each), failures
with their draws, exception and traceback tail, seconds, and the case in progress (so a crash or a
stopped run still leaves a usable partial summary).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN = 100  # examples per hypothesis run; a batch is two runs of corrupted models and one of scenes


class Factory:
    """The two methods of pytest's ``tmp_path_factory`` the fuzz tests use."""

    def __init__(self, base: Path):
        self.base = base

    def mktemp(self, name: str) -> Path:
        return Path(tempfile.mkdtemp(prefix=name, dir=self.base))

    def getbasetemp(self) -> Path:
        return self.base


class Recorder:
    """Stands in for hypothesis' ``data`` object: draws through it and remembers (label, value)."""

    def __init__(self, data):
        self.data, self.draws = data, []

    def draw(self, strategy, label=None):
        value = self.data.draw(strategy, label=label)
        self.draws.append([label, value])
        return value


class Replayer:
    """Feeds recorded draws back, in order (``--replay``)."""

    def __init__(self, draws):
        self.draws = list(draws)

    def draw(self, strategy, label=None):
        rec_label, value = self.draws.pop(0)
        assert rec_label == label, (rec_label, label)
        return value


def jsonable(v):
    if isinstance(v, (bytes, bytearray)):
        return {"bytes_hex": bytes(v).hex()}
    raise TypeError(f"not JSON serializable: {type(v).__name__}")


def unjson(v):
    if isinstance(v, dict) and "bytes_hex" in v:
        return bytes.fromhex(v["bytes_hex"])
    if isinstance(v, list):
        return [unjson(x) for x in v]
    return v


def kind_of(outcome: str) -> str:
    return re.sub(r"\d+", "#", outcome)


def import_fuzz(examples: int):
    os.environ["COLMAP_LINF_FUZZ_EXAMPLES"] = str(examples)  # read by test_fuzz at import: random, not derandomized
    os.environ.pop("COLMAP_LINF_FUZZ_LOG", None)
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT))
    import test_fuzz

    return test_fuzz


def make_sources(tf, factory: Factory):
    """The ``sources`` fixture of test_fuzz (a generator fixture): its value, and the generator to close."""
    gen = tf.sources._get_wrapped_function()(factory)
    return next(gen), gen


def write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=jsonable) + "\n")
    os.replace(tmp, path)


def run(args) -> int:
    from _pytest.outcomes import OutcomeException
    from hypothesis import seed as hseed
    from hypothesis.errors import StopTest, UnsatisfiedAssumption

    tf = import_fuzz(RUN)
    out = Path(args.out or ROOT / "results" / "fuzz" / f"long_seed{args.seed}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    base = Path(tempfile.mkdtemp(prefix="fuzz_long_"))
    factory = Factory(base)
    sources, sources_gen = make_sources(tf, factory)
    summary = {
        "command": " ".join(sys.argv), "seed": args.seed, "cases_requested": args.cases,
        "started": time.strftime("%Y-%m-%d %H:%M:%S"), "finished": None, "complete": False,
        "cases": 0, "distinct_cases": 0, "clean_results": 0, "clean_errors": 0, "not_run": 0, "failures": [],
        "by_test": {}, "clean_errors_by_kind": {}, "clean_results_by_kind": {}, "clean_errors_by_source": {},
        "error_examples": {},
        "seconds": 0.0,
        "mean_seconds_per_case": None, "slowest_case": None, "in_progress": None,
    }
    errors, results, by_source = Counter(), Counter(), {}
    seen = set()  # the draws of every case run: hypothesis runs with other seeds may repeat a case
    t0 = time.perf_counter()
    slowest = [0.0, None]

    def record(test: str, details: dict, body):
        if summary["cases"] >= args.cases:  # past the last case: draw as usual (hypothesis insists), run nothing
            tf.run_case = lambda model, label: "not run"
            body()
            return
        summary["in_progress"] = {"test": test, **details}
        write_json(out, summary)
        before = Counter(tf.OUTCOMES)
        t = time.perf_counter()
        failure = None
        try:
            body()
        except (StopTest, UnsatisfiedAssumption):  # hypothesis' own control flow: not a case
            raise
        except (Exception, OutcomeException) as exc:  # a failure: anything but a clean outcome
            failure = {"exception": f"{type(exc).__name__}: {exc}"[:2000],
                       "traceback_tail": traceback.format_exc().splitlines()[-12:]}
        dt = time.perf_counter() - t
        new = list((Counter(tf.OUTCOMES) - before).elements())
        summary["cases"] += 1
        seen.add(json.dumps([test, {k: v for k, v in details.items() if k != "batch"}], default=jsonable))
        summary["distinct_cases"] = len(seen)
        by = summary["by_test"].setdefault(test, {"cases": 0, "clean_results": 0, "clean_errors": 0, "failures": 0,
                                                   "not_run": 0})
        by["cases"] += 1
        if failure is not None:
            summary["failures"].append({"test": test, **details, "seconds": round(dt, 3), **failure})
            by["failures"] += 1
        elif not new:  # the scene could not be written (a clean ColmapLinfError before run_case)
            summary["not_run"] += 1
            by["not_run"] += 1
        elif new[0].startswith("error"):
            summary["clean_errors"] += 1
            by["clean_errors"] += 1
            errors[kind_of(new[0])] += 1
            src = details["draws"][0][1] if "draws" in details else f"scene_{details['args']['fmt']}"
            by_source.setdefault(src, Counter())[kind_of(new[0])] += 1
            examples = summary["error_examples"].setdefault(f"{src}: {kind_of(new[0])}", [])
            if len(examples) < 2:
                examples.append({k: v for k, v in details.items() if k != "batch"})
        else:
            summary["clean_results"] += 1
            by["clean_results"] += 1
            results[kind_of(new[0])] += 1
        if dt > slowest[0]:
            slowest[:] = [dt, {"test": test, **details, "seconds": round(dt, 3)}]
        summary["seconds"] = round(time.perf_counter() - t0, 1)
        summary["mean_seconds_per_case"] = round(summary["seconds"] / summary["cases"], 4)
        summary["slowest_case"] = slowest[1]
        summary["clean_errors_by_kind"] = dict(errors.most_common())
        summary["clean_results_by_kind"] = dict(results.most_common())
        summary["clean_errors_by_source"] = {k: dict(c.most_common()) for k, c in sorted(by_source.items())}
        summary["in_progress"] = None
        write_json(out, summary)

    corrupted, scenes = tf.test_corrupted_real_models, tf.test_random_degenerate_scenes
    inner_c, inner_s = corrupted.hypothesis.inner_test, scenes.hypothesis.inner_test
    batch = [0]

    def wrapped_c(sources, data, tmp_path_factory):
        rec = Recorder(data)
        record("corrupted_real_models", {"batch": batch[0], "draws": rec.draws},
               lambda: inner_c(sources=sources, data=rec, tmp_path_factory=tmp_path_factory))

    def wrapped_s(**kw):
        args_ = {k: v for k, v in kw.items() if k != "tmp_path_factory"}
        record("random_degenerate_scenes", {"batch": batch[0], "args": args_}, lambda: inner_s(**kw))

    corrupted.hypothesis.inner_test, scenes.hypothesis.inner_test = wrapped_c, wrapped_s
    try:
        while summary["cases"] < args.cases:
            s = args.seed * 1000 + 2 * batch[0]
            hseed(s)(corrupted)(sources=sources, tmp_path_factory=factory)
            hseed(s + 1)(corrupted)(sources=sources, tmp_path_factory=factory)
            hseed(s)(scenes)(tmp_path_factory=factory)
            batch[0] += 1
    finally:
        summary["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
        summary["complete"] = summary["cases"] >= args.cases
        write_json(out, summary)
        try:
            next(sources_gen)  # the fixture's teardown: the shared models are unchanged
        except StopIteration:
            pass
        import shutil

        shutil.rmtree(base, ignore_errors=True)
    print(json.dumps({k: summary[k] for k in ("cases", "clean_results", "clean_errors", "not_run", "seconds")}),
          f"failures={len(summary['failures'])}", f"-> {out}")
    return 1 if summary["failures"] else 0


def replay(args) -> int:
    summary = json.loads(Path(args.replay).read_text())
    case = summary["failures"][args.failure] if args.failure is not None else summary["in_progress"]
    tf = import_fuzz(1)
    base = Path(tempfile.mkdtemp(prefix="fuzz_replay_"))
    factory = Factory(base)
    print(json.dumps({k: v for k, v in case.items() if k != "traceback_tail"})[:2000])
    if case["test"] == "corrupted_real_models":
        sources, _ = make_sources(tf, factory)
        draws = [(label, unjson(v)) for label, v in case["draws"]]
        tf.test_corrupted_real_models.hypothesis.inner_test(sources=sources, data=Replayer(draws),
                                                           tmp_path_factory=factory)
    else:
        tf.test_random_degenerate_scenes.hypothesis.inner_test(**case["args"], tmp_path_factory=factory)
    print("replayed without failure:", dict(tf.OUTCOMES))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="number of cases (default 10000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="summary JSON (default results/fuzz/long_seed{SEED}.json)")
    ap.add_argument("--replay", help="a summary JSON: rerun one of its failures (or its case in progress)")
    ap.add_argument("--failure", type=int, help="with --replay: index into its failures (default: in_progress)")
    args = ap.parse_args()
    return replay(args) if args.replay else run(args)


if __name__ == "__main__":
    sys.exit(main())
