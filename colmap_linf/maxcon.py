"""Generic maximum-consensus problems: the estimators beyond structure from motion.

A :class:`MaxConProblem` has one residual per measurement::

    r_p(x) = |a_p.x + b_p| / (c_p.x + d_p),   inlier iff r_p(x) <= eps

(plain linear residuals when ``c = 0``, ``d = 1``: hyperplane fitting, linear
regression...). :func:`estimate` runs any registered estimator (``l1``,
``linf``, ``irlp``, ``irqp``, ``sh``, ``kk``, ``olsson``, ``dk``) on it by
writing it as a :class:`~colmap_linf.problem.ResidualModel` whose second
residual coordinate is identically zero (so every norm of (r, 0) is |r|);
:func:`exact_maxcon` computes the exact maximum consensus of a small problem
by a HiGHS mixed-integer program (big-M over a box ``|x_j| <= box``) as the
reference optimum; :func:`hyperplane_problem` and
:func:`hyperplane_experiment` reproduce the hyperplane-fitting experiment of
Purkait, Zach & Eriksson [1]_, section 6.1.

References
----------
.. [1] P. Purkait, C. Zach and A. Eriksson, "Maximum consensus parameter estimation by reweighted L1
   methods", Energy Minimization Methods in Computer Vision and Pattern Recognition (EMMCVPR), 2017.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import estimators as registry
from .problem import ResidualModel, VariableLayout
from .solvers import SolverOptions, get_backend


@dataclass
class MaxConProblem:
    """Residuals |a_p.x + b_p| / (c_p.x + d_p) with threshold eps."""

    a: np.ndarray  # (n, k)
    b: np.ndarray  # (n,)
    eps: float  # inlier threshold on the residual
    c: np.ndarray | None = None  # (n, k); None: zero (linear residuals)
    d: np.ndarray | None = None  # (n,); None: ones

    @property
    def num_measurements(self) -> int:
        return self.a.shape[0]

    @property
    def dim(self) -> int:
        return self.a.shape[1]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        num = np.abs(self.a @ x + self.b)
        den = self._d() + (0.0 if self.c is None else self.c @ x)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.inf)

    def consensus(self, x: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """(n,) bool: r_p(x) <= eps (1 + tol)."""
        return self.residuals(x) <= self.eps * (1.0 + tol)

    def _d(self) -> np.ndarray:
        return np.ones(self.num_measurements) if self.d is None else np.asarray(self.d, float)

    def residual_model(self) -> ResidualModel:
        """The problem as a ResidualModel (second coordinate of every residual = 0)."""
        n, k = self.a.shape
        A = np.zeros((2 * n, k))
        A[0::2] = self.a
        b = np.zeros(2 * n)
        b[0::2] = self.b
        C = np.zeros((n, k)) if self.c is None else np.asarray(self.c, float)
        layout = VariableLayout(np.zeros(0, np.int64), np.zeros(0, np.int64), k)
        return ResidualModel(sp.csr_matrix(A), b, sp.csr_matrix(C), self._d(), layout, np.zeros((0, 3)))


@dataclass
class MaxConResult:
    x: np.ndarray  # the estimate
    inliers: np.ndarray  # (n,) bool: r_p(x) <= eps
    consensus: int  # inliers.sum()
    seconds: float
    estimate: object = None  # the EstimateResult (estimators) or None (exact)
    info: dict = field(default_factory=dict)


def estimate(problem: MaxConProblem, estimator: str = "irlp", options=None, solver: str = "clarabel",
             solver_options: SolverOptions | None = None, **option_fields) -> MaxConResult:
    """Run a registered estimator on a generic problem; ``option_fields`` fill its options dataclass.

    The depth gauge is ``c_p.x + d_p >= min_depth`` with min_depth = 1e-9 by
    default (positive denominators; no scale gauge: the problem fixes its own
    scale). Units are the problem's (no pixel scale).
    """
    if estimator not in registry.names():
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {', '.join(registry.names())}")
    spec = registry.get(estimator)
    cls = spec.options_type
    if options is None:
        fields = dict(option_fields)
        if "min_depth" in cls.__dataclass_fields__:
            fields.setdefault("min_depth", 1e-9)
        options = cls(**fields)
    model = problem.residual_model()
    sigma = np.full(problem.num_measurements, float(problem.eps))
    t0 = time.perf_counter()
    res = spec.estimate(model, sigma, options, get_backend(solver), solver_options or SolverOptions())
    seconds = time.perf_counter() - t0
    inl = problem.consensus(res.theta)
    return MaxConResult(res.theta, inl, int(inl.sum()), seconds, res, dict(res.info))


def exact_maxcon(problem: MaxConProblem, box: float = 100.0, time_limit: float | None = 300.0,
                 mip_gap: float = 0.0) -> MaxConResult:
    """Exact maximum consensus by a HiGHS MIP (big-M), the parameters restricted to ``|x_j| <= box``.

    ``max sum z_p  s.t.  +-(a_p.x + b_p) - eps (c_p.x + d_p) <= M_p (1 - z_p)``, z binary, with
    ``M_p = max over the box`` of the left-hand side (so z_p = 0 never binds). Exact within the box;
    ``info['optimal']`` says whether HiGHS proved optimality within the time limit.
    """
    import highspy

    a, b, eps = np.asarray(problem.a, float), np.asarray(problem.b, float), float(problem.eps)
    n, k = a.shape
    c = np.zeros((n, k)) if problem.c is None else np.asarray(problem.c, float)
    d = problem._d()
    Mbig = (np.abs(a).sum(1) + eps * np.abs(c).sum(1)) * box + np.abs(b) + eps * np.abs(d)
    Mbig = np.maximum(Mbig, 1.0) * (1 + 1e-6)
    # rows:  s (a x + b) - eps (c x + d) + M z <= M    for s = +1, -1;   variables [x, z]
    rows = []
    rhs = []
    for sgn in (1.0, -1.0):
        rows.append(np.hstack([sgn * a - eps * c, np.diag(Mbig)]))
        rhs.append(Mbig - sgn * b + eps * d)
    A = sp.csc_matrix(np.vstack(rows))
    ub_row = np.concatenate(rhs)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    h.setOptionValue("threads", 1)  # as the LP backend: HiGHS fixes its global thread pool at first use
    if time_limit is not None:
        h.setOptionValue("time_limit", float(time_limit))
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_ = k + n
    lp.num_row_ = 2 * n
    lp.col_cost_ = np.concatenate([np.zeros(k), -np.ones(n)])
    lp.col_lower_ = np.concatenate([np.full(k, -box), np.zeros(n)])
    lp.col_upper_ = np.concatenate([np.full(k, box), np.ones(n)])
    lp.row_lower_ = np.full(2 * n, -inf)
    lp.row_upper_ = ub_row
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr.astype(np.int32)
    lp.a_matrix_.index_ = A.indices.astype(np.int32)
    lp.a_matrix_.value_ = A.data.astype(float)
    lp.integrality_ = [highspy.HighsVarType.kContinuous] * k + [highspy.HighsVarType.kInteger] * n
    h.passModel(lp)
    t0 = time.perf_counter()
    h.run()
    seconds = time.perf_counter() - t0
    status = h.getModelStatus()
    sol = np.asarray(h.getSolution().col_value, float)
    x = sol[:k]
    inl = problem.consensus(x, tol=1e-5)
    info = {"optimal": status == highspy.HighsModelStatus.kOptimal, "status": h.modelStatusToString(status),
            "mip_objective": -float(h.getInfo().objective_function_value),
            "mip_bound": -float(h.getInfo().mip_dual_bound), "box": box}
    return MaxConResult(x, inl, int(inl.sum()), seconds, None, info)


def hyperplane_problem(n: int = 250, dim: int = 8, outlier_ratio: float = 0.5, noise: float = 0.1,
                       outlier_range: float = 10.0, eps: float = 0.3, seed: int = 0):
    """Purkait, Zach & Eriksson (EMMCVPR 2017), section 6.1: n points around a hyperplane with ``dim`` parameters.

    ``y = [u, 1].x_true + N(0, noise^2)`` with u uniform in [-1, 1]^(dim-1); a
    fraction ``outlier_ratio`` of the y get uniform noise in [-range, range].
    Residual |y - [u, 1].x| (a = -[u, 1], b = y). Returns (problem, x_true, outlier mask).
    """
    rng = np.random.default_rng(seed)
    U = np.hstack([rng.uniform(-1, 1, (n, dim - 1)), np.ones((n, 1))])
    x_true = rng.normal(size=dim)
    y = U @ x_true + rng.normal(scale=noise, size=n)
    out = np.zeros(n, bool)
    out[rng.choice(n, size=int(round(outlier_ratio * n)), replace=False)] = True
    y[out] += rng.uniform(-outlier_range, outlier_range, size=int(out.sum()))
    return MaxConProblem(a=-U, b=y, eps=eps), x_true, out


def hyperplane_experiment(ratios=(0.05, 0.2, 0.35, 0.5, 0.65, 0.8), runs: int = 10, n: int = 250, dim: int = 8,
                          estimators=("l1", "irlp", "irqp", "linf", "sh", "olsson"), exact: bool = True,
                          exact_time_limit: float | None = 60.0, seed: int = 0) -> list[dict]:
    """Average consensus size and run time per method and outlier ratio (Purkait, Zach & Eriksson, Fig. 2).

    Returns one dict per (ratio, method): ratio, method, consensus (mean), seconds (mean), runs,
    and for "exact" the number of runs proved optimal. For benchmarks; slow with ``exact`` at n = 250, dim = 8.
    """
    rows = []
    for ratio in ratios:
        acc: dict[str, list] = {}
        for r in range(runs):
            prob, _, _ = hyperplane_problem(n, dim, ratio, seed=seed + 1000 * r + int(ratio * 100))
            for name in estimators:
                res = estimate(prob, name)
                acc.setdefault(name, []).append((res.consensus, res.seconds, True))
            if exact:
                res = exact_maxcon(prob, time_limit=exact_time_limit)
                acc.setdefault("exact", []).append((res.consensus, res.seconds, res.info["optimal"]))
        for name, vals in acc.items():
            v = np.array(vals, float)
            rows.append({"ratio": ratio, "method": name, "consensus": float(v[:, 0].mean()),
                         "seconds": float(v[:, 1].mean()), "runs": len(vals), "optimal_runs": int(v[:, 2].sum())})
    return rows
