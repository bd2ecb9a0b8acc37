"""The constraint Jacobian and the Lagrangian's Hessian of the calibration NLP, assembled from one step's.

CasADi's own derivatives of this NLP (``expand``, then colouring of the whole SX graph) took 69 s (the
Jacobian) and 15 s (the Hessian) of a 230 s calibration of 11/30: every segment parameter couples all 352
steps, so the colourings need hundreds of colours. But step k's METANET update depends on one short
vector z_k = (states of step k - 1, parameters, boundary values, ramp inputs), each entry of which is one
decision variable times a scale, or a constant; the other rows (TTS, anticipation, outflow) and the
objective are linear, quadratic or in the parameters alone. So

    J_dynamics = [identity on step k's states] - dF/dz(z_k) A_k          (row block k)
    H = H(objective + anticipation rows) + sum_k A_k^T H_step(z_k, lambda_k) A_k

with dF/dz and H_step SX functions of one step (~170 inputs, differentiated once) mapped over the steps,
and the scatter into the NLP's matrices a constant sparse matrix times the mapped nonzeros. The matrices
are the same as CasADi's (tests/corridor/test_calibration_derivatives.py: to 1e-12); only their
construction changes.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def step_hessian(step_fn: Any, n: int) -> tuple[Any, Any]:
    """(h, sparsity): ``h(rho, v, w, theta, demand, rho_down, r, beta, lam_rho, lam_v, lam_w)`` -> the
    nonzeros of the Hessian, in z = (rho, v, w, theta, demand, rho_down, r, beta), of
    -(lam_rho . rho+ + lam_v / 10 . v+ + lam_w w+): one step's part of the Lagrangian (the dynamics rows
    are rho - rho+, (v - v+) / 10 and w - w+)."""
    import casadi as ca

    sizes = (n, n, 1, 6 * n, 1, 1, n, n)
    inputs = [ca.SX.sym(f"z{i}", size) for i, size in enumerate(sizes)]
    lam_rho, lam_v, lam_w = ca.SX.sym("lr", n), ca.SX.sym("lv", n), ca.SX.sym("lw")
    rho_next, v_next, w_next = step_fn(*inputs)
    lagrangian = -(ca.dot(lam_rho, rho_next) + ca.dot(lam_v, v_next) / 10.0 + lam_w * w_next)
    z = ca.vertcat(*inputs)
    hess = ca.hessian(lagrangian, z)[0]
    sp = hess.sparsity()
    h = ca.Function("metanet_step_hessian", [*inputs, lam_rho, lam_v, lam_w], [hess.nz[:]])
    return h, sp


def step_jacobian(step_fn: Any, n: int) -> tuple[Any, Any]:
    """(j, sparsity): ``j(rho, v, w, theta, demand, rho_down, r, beta)`` -> the nonzeros of the Jacobian,
    in z, of -(rho+, v+ / 10, w+): one step's dynamics rows without their identity part."""
    import casadi as ca

    sizes = (n, n, 1, 6 * n, 1, 1, n, n)
    inputs = [ca.SX.sym(f"z{i}", size) for i, size in enumerate(sizes)]
    rho_next, v_next, w_next = step_fn(*inputs)
    jac = ca.jacobian(-ca.vertcat(rho_next, v_next / 10.0, w_next), ca.vertcat(*inputs))
    return ca.Function("metanet_step_jacobian", inputs, [jac.nz[:]]), jac.sparsity()


def jacobian_assembly(local: Any, rows_of: np.ndarray, index: np.ndarray, scale: np.ndarray, nrow: int,
                      ncol: int) -> tuple[Any, Any]:
    """(M, sparsity) with the global Jacobian's nonzeros = M @ vec(local nonzeros per step); ``rows_of``
    (K, local rows) the global row of each local row per step."""
    rows, cols = (np.asarray(v) for v in local.get_triplet())
    nnz_local, steps = rows.size, index.shape[0]
    gi, gj = rows_of[:, rows], index[:, cols]
    keep = gj >= 0
    source = (np.arange(steps)[:, None] * nnz_local + np.arange(nnz_local)[None, :])[keep]
    return _scatter(gi[keep], gj[keep], np.broadcast_to(scale[:, cols], gj.shape)[keep], source, nrow, ncol,
                    steps * nnz_local)


def _scatter(gi: np.ndarray, gj: np.ndarray, weight: np.ndarray, source: np.ndarray, nrow: int, ncol: int,
             nsource: int) -> tuple[Any, Any]:
    """The pattern of the distinct (gi, gj) (column-major, as CasADi stores nonzeros) and the matrix that
    sums each source nonzero, weighted, into its place."""
    import casadi as ca

    key = gj.astype(np.int64) * nrow + gi
    unique, target = np.unique(key, return_inverse=True)
    pattern = ca.Sparsity.triplet(nrow, ncol, (unique % nrow).astype(int).tolist(),
                                  (unique // nrow).astype(int).tolist())
    m = ca.DM.triplet(target.astype(int).tolist(), source.astype(int).tolist(), weight.tolist(), unique.size,
                      nsource)
    return m, pattern


def assembly_matrix(local: Any, index: np.ndarray, scale: np.ndarray, nx: int) -> tuple[Any, Any]:
    """(M, sparsity): the global upper-triangular Hessian's nonzeros = M @ vec(local nonzeros per step).

    ``local`` is the step Hessian's sparsity (full, symmetric, size m); ``index`` (K, m) the decision
    variable of each z entry per step (-1: a constant), ``scale`` (K, m) its factor."""
    rows, cols = local.get_triplet()
    rows, cols = np.asarray(rows), np.asarray(cols)
    nnz_local = rows.size
    steps = index.shape[0]
    gi, gj = index[:, rows], index[:, cols]  # (K, nnz_local)
    weight = scale[:, rows] * scale[:, cols]
    keep = (gi >= 0) & (gj >= 0) & (gi <= gj)
    source = (np.arange(steps)[:, None] * nnz_local + np.arange(nnz_local)[None, :])[keep]
    return _scatter(gi[keep], gj[keep], weight[keep], source, nx, nx, steps * nnz_local)
