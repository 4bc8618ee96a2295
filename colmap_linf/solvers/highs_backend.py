"""HiGHS interior point (``solver='ipm'``), model passed with ``passModel`` from CSC arrays.

Never the simplex or PDLP paths: on these LPs they are 10-100x slower. Crossover "choose": only where the
interior point ends imprecise (with crossover off HiGHS then reports "Unknown": the sample scene's sixth L-inf
level, dual residual 2.6e-5 relative, failed `linf --solver highs`; with "choose" it ends optimal in one run).
With "choose" IPX also holds every LP to its crossover-start tolerance (1e-8), which "off" switches off: the
sample scene's other levels took 34-38 iterations against 34-37 with "off", and the golden record's HiGHS case
kept its bits.
"""

from __future__ import annotations

import time

import numpy as np

from ..problem.lp import LinearProgram
from .base import BackendCapabilities, SolverBackend, SolverOptions, SolverResult, SolverStatus


class HighsBackend(SolverBackend):
    name = "highs"
    capabilities = BackendCapabilities()

    def _import(self):
        import highspy

        return highspy

    def _status(self, highspy, status) -> SolverStatus:
        M = highspy.HighsModelStatus
        table = {
            M.kOptimal: SolverStatus.OPTIMAL,
            M.kInfeasible: SolverStatus.INFEASIBLE,
            M.kUnbounded: SolverStatus.UNBOUNDED,
            M.kUnboundedOrInfeasible: SolverStatus.INFEASIBLE,
            M.kTimeLimit: SolverStatus.TIME_LIMIT,
            M.kIterationLimit: SolverStatus.ITERATION_LIMIT,
        }
        return table.get(status, SolverStatus.UNKNOWN)

    def _solve(self, lp: LinearProgram, options: SolverOptions) -> SolverResult:
        highspy = self._import()
        h = highspy.Highs()
        h.setOptionValue("output_flag", bool(options.verbose))
        h.setOptionValue("solver", "ipm")
        h.setOptionValue("run_crossover", "choose")  # only after an imprecise interior point (module docstring)
        h.setOptionValue("presolve", "on")
        h.setOptionValue("ipm_optimality_tolerance", max(options.tolerance, 1e-12))
        h.setOptionValue("primal_feasibility_tolerance", max(options.tolerance, 1e-10))
        h.setOptionValue("dual_feasibility_tolerance", max(options.tolerance, 1e-10))
        h.setOptionValue("ipm_iteration_limit", int(options.max_iterations))
        h.setOptionValue("threads", 1)
        if options.time_limit is not None:
            h.setOptionValue("time_limit", float(options.time_limit))
        inf = highspy.kHighsInf
        A = lp.A_ub.tocsc()
        m, n = A.shape
        model = highspy.HighsLp()
        model.num_col_ = n
        model.num_row_ = m
        model.col_cost_ = np.asarray(lp.c, float)
        model.col_lower_ = np.where(np.isfinite(lp.lb), lp.lb, -inf)
        model.col_upper_ = np.where(np.isfinite(lp.ub), lp.ub, inf)
        model.row_lower_ = np.full(m, -inf)
        model.row_upper_ = np.asarray(lp.b_ub, float)
        model.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        model.a_matrix_.start_ = A.indptr.astype(np.int32)
        model.a_matrix_.index_ = A.indices.astype(np.int32)
        model.a_matrix_.value_ = A.data.astype(float)
        h.passModel(model)
        t0 = time.perf_counter()
        h.run()
        seconds = time.perf_counter() - t0
        status = self._status(highspy, h.getModelStatus())
        info = h.getInfo()
        x = None
        if status.ok:
            x = np.asarray(h.getSolution().col_value, float)
        obj = float(lp.c @ x) if x is not None else float("nan")
        message = h.modelStatusToString(h.getModelStatus())
        if int(info.crossover_iteration_count) > 0:
            message += f" (after {int(info.crossover_iteration_count)} crossover iterations)"
        return SolverResult(x, obj, status, self.name, int(info.ipm_iteration_count), seconds, message)
