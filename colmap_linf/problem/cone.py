"""Cone programs: a linear program plus optional second-order cones and a quadratic objective.

A :class:`ConeProgram` is::

    min  c.x + 1/2 x'Px
    s.t. A_ub x <= b_ub,  lb <= x <= ub,
         soc_b[3k:3k+3] - soc_A[3k:3k+3] x  in  SOC(3)   for every cone k

(``SOC(3) = {(u, v, w): ||(v, w)||_2 <= u}``). It is the record behind the
SOCPs of the p = 2 residual norm and the QPs of IR-QP; a plain LP stays a
:class:`~colmap_linf.problem.lp.LinearProgram` so that every LP backend can
take it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .lp import LinearProgram


@dataclass
class ConeProgram:
    """min c.x + x'Px/2 s.t. linear rows, bounds and 3-dimensional second-order cones."""

    c: np.ndarray
    A_ub: sp.csr_matrix
    b_ub: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    soc_A: sp.csr_matrix | None = None  # (3K, n): rows 3k..3k+2 form cone k
    soc_b: np.ndarray | None = None  # (3K,)
    P: sp.csc_matrix | None = None  # (n, n) symmetric positive semidefinite, or None
    info: dict = field(default_factory=dict)

    @property
    def num_variables(self) -> int:
        return len(self.c)

    @property
    def num_constraints(self) -> int:
        return self.A_ub.shape[0] + (0 if self.soc_A is None else self.soc_A.shape[0])

    @property
    def num_cones(self) -> int:
        return 0 if self.soc_A is None else self.soc_A.shape[0] // 3

    @property
    def is_linear(self) -> bool:
        return self.num_cones == 0 and (self.P is None or self.P.nnz == 0)

    def as_lp(self) -> LinearProgram:
        if not self.is_linear:
            raise ValueError("the cone program has cones or a quadratic term: it is not an LP")
        return LinearProgram(self.c, self.A_ub, self.b_ub, self.lb, self.ub, info=self.info)

    def objective(self, x: np.ndarray) -> float:
        quad = 0.0 if self.P is None else 0.5 * float(x @ (self.P @ x))
        return float(self.c @ x) + quad
