"""The support-set certificate of certified L-inf (``SlackLevels.support_certificate``) by size, on the blind
dinosaur: the bisection on ``fast``, then each size alone at the certified lower end, against Clarabel on the
whole slack LP there. ``python scripts/bench_support_sizes.py > results/linf_levels/<date>/support_sizes.md``"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from est_helpers import sfm_model  # noqa: E402

import colmap_linf.estimators.linf as linf  # noqa: E402
from colmap_linf.benchmarks.harness import data_root  # noqa: E402
from colmap_linf.datasets import vgg  # noqa: E402
from colmap_linf.problem import build_slack_lp  # noqa: E402
from colmap_linf.solvers import SolverOptions, get_backend  # noqa: E402


def main():
    imp = vgg.import_vgg(vgg.read_dinosaur(data_root(None) / "vgg_dinosaur"), points="dlt")
    model, px, _ = sfm_model(imp.reconstruction)
    scaled, _ = linf.linf_units(model, px)
    sol = linf.minimize_max_residual(scaled, "inf", "bisection", 1e-3, backend=get_backend("fast"))
    support = [r for r in sol.solves if r.backend != "fast"]
    print(f"bracket [{sol.gamma_lower:.9g}, {sol.gamma_upper:.9g}] px; counts {sol.counts}")
    for r in support:
        print(f"support LP in the search: {r.seconds:.3f} s, {r.iterations} iterations, objective {r.objective:.4g}")
    levels = linf.SlackLevels(scaled, "inf", 1.0, get_backend("fast"), SolverOptions())
    g = sol.gamma_lower
    t = time.perf_counter()
    lp = build_slack_lp(levels.model, g * levels.k, None, "inf", 1.0)
    whole = get_backend("clarabel").solve(lp, SolverOptions())
    print(f"whole slack LP at {g:.9g} on Clarabel: objective {whole.objective:.4g}, {time.perf_counter() - t:.2f} s, "
          f"{whole.iterations} iterations\n")
    print("| observations | support LP objective | seconds |\n|---|---|---|")
    for size in (16, 32, 64, 128, 256, 512, 1024, 2048, 4096):
        linf.SUPPORT_SIZES = (size,)
        t = time.perf_counter()
        d = levels.support_certificate(g, sol.theta)
        dt = time.perf_counter() - t
        print(f"| {size} | {f'{d.result.objective:.4g}' if d.result else 'not above the margin'} | {dt:.3f} |")


if __name__ == "__main__":
    main()
