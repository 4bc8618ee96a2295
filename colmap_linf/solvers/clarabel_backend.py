"""Clarabel (interior point, direct KKT solve) called with scipy CSC matrices."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..problem.lp import LinearProgram
from .base import SolverBackend, SolverOptions, SolverResult, SolverStatus


class ClarabelBackend(SolverBackend):
    name = "clarabel"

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
        clarabel = self._import()
        n = lp.num_variables
        # bounds become rows of the nonnegative cone:  -x <= -lb,  x <= ub
        has_lb = np.isfinite(lp.lb)
        has_ub = np.isfinite(lp.ub)
        eye = sp.identity(n, format="csr")
        blocks = [lp.A_ub]
        rhs = [lp.b_ub]
        if has_lb.any():
            blocks.append(-eye[has_lb])
            rhs.append(-lp.lb[has_lb])
        if has_ub.any():
            blocks.append(eye[has_ub])
            rhs.append(lp.ub[has_ub])
        A = sp.vstack(blocks, format="csc")
        b = np.concatenate(rhs)
        P = sp.csc_matrix((n, n))
        settings = clarabel.DefaultSettings()
        settings.verbose = options.verbose
        settings.max_iter = options.max_iterations
        settings.tol_gap_abs = options.tolerance
        settings.tol_gap_rel = options.tolerance
        settings.tol_feas = options.tolerance
        if options.time_limit is not None:
            settings.time_limit = float(options.time_limit)
        cones = [clarabel.NonnegativeConeT(A.shape[0])]
        t0 = time.perf_counter()
        solver = clarabel.DefaultSolver(P, lp.c, A, b, cones, settings)
        sol = solver.solve()
        seconds = time.perf_counter() - t0
        status = self._status(clarabel, sol.status)
        x = np.asarray(sol.x) if status.ok else None
        obj = float(lp.c @ x) if x is not None else float("nan")
        return SolverResult(x, obj, status, self.name, int(sol.iterations), seconds, str(sol.status))
