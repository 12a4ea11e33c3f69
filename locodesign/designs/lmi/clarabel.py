"""Affine LMIs handed to Clarabel directly, without a modelling layer.

An LMI design is a few small matrix-valued functions that are *affine* in
the unknowns (Q, W, t).  Evaluating the same numpy builders that the
certificate uses (:func:`.lmi.region_blocks`) at zero and at every basis
vector gives each block's exact coefficients ``F(x) = F0 + sum_i x_i F_i``,
which is Clarabel's conic form ``s = b - A x`` in the scaled upper-triangle
(``svec``) PSD cone.  This is what CVXPY does in general; doing it for our
one structure takes a few milliseconds instead of CVXPY's ~40 ms of
compilation, and ``tests/test_lmi.py`` checks that both reach the same optimum.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

SQRT2 = np.sqrt(2.0)


def svec(M: np.ndarray) -> np.ndarray:
    """Upper triangle by columns, off-diagonals times sqrt(2) (Clarabel's PSDTriangleCone)."""
    d = M.shape[0]
    rows, cols = np.triu_indices(d)
    order = np.lexsort((rows, cols))          # column-major over the upper triangle
    r, c = rows[order], cols[order]
    return M[r, c] * np.where(r == c, 1.0, SQRT2)


class AffineLmiProblem:
    """``min c'x`` s.t. ``blocks_k(x) >= shift_k I`` (PSD), x = [svec-free vec(Q), vec(W), t]."""

    def __init__(self, n: int, m: int, with_t: bool):
        self.n, self.m, self.with_t = n, m, with_t
        self.iu = np.triu_indices(n)
        self.n_q = len(self.iu[0])
        self.n_x = self.n_q + m * n + (1 if with_t else 0)
        self._A, self._b, self._cones = [], [], []

    def unpack(self, x):
        Q = np.zeros((self.n, self.n))
        Q[self.iu] = x[: self.n_q]
        Q = Q + np.triu(Q, 1).T
        W = x[self.n_q: self.n_q + self.m * self.n].reshape(self.m, self.n)
        t = x[-1] if self.with_t else 0.0
        return Q, W, t

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(Q, W, t) - shift I`` to be positive semidefinite (fn affine)."""
        zero = np.zeros(self.n_x)
        F0 = fn(*self.unpack(zero))
        d = F0.shape[0]
        columns = []
        for i in range(self.n_x):
            e = zero.copy()
            e[i] = 1.0
            columns.append(svec(fn(*self.unpack(e)) - F0))
        # s = b - A x = svec(F(x) - shift I)  ->  b = svec(F0 - shift I), A = -[svec(F_i)]
        self._A.append(-np.column_stack(columns))
        self._b.append(svec(F0 - shift * np.eye(d)))
        self._cones.append(d)

    def solve(self, cost: np.ndarray, tol: float = 1e-8):
        import clarabel

        A = sparse.csc_matrix(np.vstack(self._A))
        b = np.concatenate(self._b)
        P = sparse.csc_matrix((self.n_x, self.n_x))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
        solver = clarabel.DefaultSolver(P, np.asarray(cost, dtype=float), A, b,
                                        [clarabel.PSDTriangleConeT(d) for d in self._cones], settings)
        return solver.solve()


STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
          "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
          "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit", "MaxTime": "user_limit",
          "NumericalError": "solver_error", "InsufficientProgress": "solver_error"}
