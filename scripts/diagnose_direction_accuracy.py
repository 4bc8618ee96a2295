"""How exactly fast's Newton directions solve their equations, iteration by iteration, on one model.

``python scripts/diagnose_direction_accuracy.py MODEL_DIR``: runs ``clean`` (default options) with
``fast_ipm._direction`` wrapped; for each corrector direction it prints the largest residual of the dual
equations ``A_theta' dy = -rd_t`` and ``A_s' dy - dys = -rd_s`` and of the primal ``A dx + dz = -rp``, next to
the iterate's own dual residual ``rd_t``. Findings: results/fast_solver/2026-12-18-cup-crop-session9.md.
"""

import sys

import numpy as np
import pycolmap

from colmap_linf.pipeline.clean import clean
from colmap_linf.solvers import fast_ipm

calls = []
real_dir = fast_ipm._direction


def checked(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs):
    d = real_dir(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs)
    # the Newton system's rows: the dual equations A'dy - dys = -rd (theta and slack parts), with dy, dys from d
    gt, gs = B.rows_t(d.y)
    res_t = gt + rd_t            # theta part: A_theta' dy = -rd_t
    res_s = gs - d.ys + rd_s     # slack part: A_s' dy - dys = -rd_s
    # primal: A dx + dz = -rp
    res_p = B.rows(d.theta, d.s) + d.z + rp
    calls.append((float(np.abs(res_t).max()), float(np.abs(res_s).max()), float(np.abs(res_p).max()),
                  float(np.abs(rd_t).max()), float(np.abs(d.theta).max())))
    return d


fast_ipm._direction = checked
r = clean(pycolmap.Reconstruction(sys.argv[1]))
# two directions per iteration (predictor, corrector): print the corrector's per iteration
for k in range(0, len(calls), 2):
    it = k // 2 + 1
    if k + 1 < len(calls):
        c = calls[k + 1]
        print(f"it {it:3d}: dual eq residual theta {c[0]:.2e} slack {c[1]:.2e}, primal {c[2]:.2e}; "
              f"|rd_t| {c[3]:.2e}, |dtheta| {c[4]:.2e}")
