"""Clarabel (interior point, direct KKT solve) called with scipy CSC matrices."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..problem.lp import LinearProgram
from .base import BackendCapabilities, SolverBackend, SolverOptions, SolverResult, SolverStatus


class ClarabelBackend(SolverBackend):
    name = "clarabel"
    capabilities = BackendCapabilities(cone_programs=True, threads=True)

    def _import(self):
        import clarabel

        return clarabel

    def _status(self, clarabel, status) -> SolverStatus:
        S = clarabel.SolverStatus
        table = {
            S.Solved: SolverStatus.OPTIMAL,
            S.AlmostSolved: SolverStatus.ALMOST_OPTIMAL,
            S.PrimalInfeasible: SolverStatus.INFEASIBLE,
            S.AlmostPrimalInfeasible: SolverStatus.INFEASIBLE,
            S.DualInfeasible: SolverStatus.UNBOUNDED,
            S.AlmostDualInfeasible: SolverStatus.UNBOUNDED,
            S.MaxIterations: SolverStatus.ITERATION_LIMIT,
            S.MaxTime: SolverStatus.TIME_LIMIT,
            S.NumericalError: SolverStatus.NUMERICAL_ERROR,
            S.InsufficientProgress: SolverStatus.NUMERICAL_ERROR,
        }
        return table.get(status, SolverStatus.UNKNOWN)

    def _solve(self, lp: LinearProgram, options: SolverOptions) -> SolverResult:
        return self._run(lp.c, lp.A_ub, lp.b_ub, lp.lb, lp.ub, None, None, None, options)

    def solve_cone(self, cp, options: SolverOptions | None = None) -> SolverResult:
        """Solve a :class:`~colmap_linf.problem.cone.ConeProgram` (SOCs of dimension 3, optional P)."""
        return self._run(cp.c, cp.A_ub, cp.b_ub, cp.lb, cp.ub, cp.soc_A, cp.soc_b, cp.P,
                         options or SolverOptions())

    def _run(self, c, A_ub, b_ub, lb, ub, soc_A, soc_b, P, options: SolverOptions) -> SolverResult:
        clarabel = self._import()
        n = len(c)
        # bounds become rows of the nonnegative cone:  -x <= -lb,  x <= ub
        has_lb = np.isfinite(lb)
        has_ub = np.isfinite(ub)
        eye = sp.identity(n, format="csr")
        blocks = [A_ub]
        rhs = [b_ub]
        if has_lb.any():
            blocks.append(-eye[has_lb])
            rhs.append(-lb[has_lb])
        if has_ub.any():
            blocks.append(eye[has_ub])
            rhs.append(ub[has_ub])
        num_linear = sum(blk.shape[0] for blk in blocks)
        cones = [clarabel.NonnegativeConeT(num_linear)]
        if soc_A is not None and soc_A.shape[0]:
            blocks.append(soc_A)
            rhs.append(soc_b)
            cones += [clarabel.SecondOrderConeT(3)] * (soc_A.shape[0] // 3)
        A = sp.vstack(blocks, format="csc")
        b = np.concatenate(rhs)
        P = sp.csc_matrix((n, n)) if P is None else sp.triu(P, format="csc")
        settings = clarabel.DefaultSettings()
        settings.verbose = options.verbose
        settings.max_iter = options.max_iterations
        settings.tol_gap_abs = options.tolerance
        settings.tol_gap_rel = options.tolerance
        settings.tol_feas = options.tolerance
        if options.time_limit is not None:
            settings.time_limit = float(options.time_limit)
        t0 = time.perf_counter()
        solver = clarabel.DefaultSolver(P, np.asarray(c, float), A, b, cones, settings)
        sol = solver.solve()
        seconds = time.perf_counter() - t0
        status = self._status(clarabel, sol.status)
        x = np.asarray(sol.x) if status.ok else None
        obj = float("nan")
        if x is not None:
            obj = float(np.asarray(c, float) @ x) + (0.5 * float(x @ (P @ x)) if P.nnz else 0.0)
        return SolverResult(x, obj, status, self.name, int(sol.iterations), seconds, str(sol.status))
