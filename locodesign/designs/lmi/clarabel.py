"""Affine LMIs handed to Clarabel directly, without a modelling layer.

An LMI design is a few small matrix-valued functions that are *affine* in
the unknowns (Q, W, t for a state feedback; X, Y, A_hat, B_hat, C_hat and a
bound for an output feedback).  Evaluating the same numpy builders that the
certificate uses (:mod:`.blocks`) at zero and at every basis vector gives each
block's exact coefficients ``F(x) = F0 + sum_i x_i F_i``, which is Clarabel's
conic form ``s = b - A x`` in the scaled upper-triangle (``svec``) PSD cone.
This is what CVXPY does in general; doing it for our few structures takes a few
milliseconds instead of CVXPY's ~40 ms of compilation, and ``tests/test_lmi.py``
checks that both reach the same optimum.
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


class AffineLmi:
    """``min c'x`` s.t. ``F_k(x) >= shift_k I`` (PSD), over named matrix unknowns.

    Parameters
    ----------
    shapes : dict
        Name -> shape of every unknown, in the order they take in x: ``(r, c)`` for a
        matrix, ``()`` for a scalar.
    symmetric : iterable of str
        Names of the square unknowns that are symmetric (their upper triangle, row by
        row, is in x).

    Examples
    --------
    >>> lp = AffineLmi({"P": (2, 2), "t": ()}, symmetric=("P",))
    >>> lp.add_psd(lambda P, t: P - np.eye(2))
    >>> lp.add_psd(lambda P, t: t - P[0, 0] - P[1, 1])
    >>> round(float(lp.unknowns(np.asarray(lp.solve(lp.linear(lambda P, t: t)).x))["t"]), 6)
    2.0
    """

    def __init__(self, shapes: dict, symmetric=()):
        self.shapes = dict(shapes)
        self.symmetric = set(symmetric)
        self._slices = {}
        start = 0
        for name, shape in self.shapes.items():
            if name in self.symmetric:
                size = shape[0] * (shape[0] + 1) // 2
            else:
                size = int(np.prod(shape, dtype=int))
            self._slices[name] = slice(start, start + size)
            start += size
        self.n_x = start
        self._A, self._b, self._cones = [], [], []

    def unknowns(self, x) -> dict:
        """The unknowns of the vector ``x``: name -> array (a float for a scalar)."""
        out = {}
        for name, shape in self.shapes.items():
            values = x[self._slices[name]]
            if name in self.symmetric:
                M = np.zeros(shape)
                M[np.triu_indices(shape[0])] = values
                out[name] = M + np.triu(M, 1).T
            elif shape == ():
                out[name] = values[0]
            else:
                out[name] = values.reshape(shape)
        return out

    def _basis(self):
        zero = np.zeros(self.n_x)
        yield self.unknowns(zero)
        for i in range(self.n_x):
            e = zero.copy()
            e[i] = 1.0
            yield self.unknowns(e)

    def linear(self, fn) -> np.ndarray:
        """The cost vector c of an affine scalar ``fn(**unknowns)`` (its constant dropped)."""
        values = [float(fn(**v)) for v in self._basis()]
        return np.asarray(values[1:]) - values[0]

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(**unknowns) - shift I`` to be positive semidefinite (fn affine, symmetric)."""
        basis = self._basis()
        F0 = np.atleast_2d(fn(**next(basis)))
        d = F0.shape[0]
        columns = [svec(np.atleast_2d(fn(**v)) - F0) for v in basis]
        # s = b - A x = svec(F(x) - shift I)  ->  b = svec(F0 - shift I), A = -[svec(F_i)]
        self._A.append(-np.column_stack(columns))
        self._b.append(svec(F0 - shift * np.eye(d)))
        self._cones.append(d)

    def solve(self, cost: np.ndarray, tol: float = 1e-8, max_iter: int = 200):
        """Clarabel's solution object (``x``, ``status``, ``iterations``, ``solve_time``)."""
        import clarabel

        A = sparse.csc_matrix(np.vstack(self._A))
        b = np.concatenate(self._b)
        P = sparse.csc_matrix((self.n_x, self.n_x))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = max_iter
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
        solver = clarabel.DefaultSolver(P, np.asarray(cost, dtype=float), A, b,
                                        [clarabel.PSDTriangleConeT(d) for d in self._cones], settings)
        return solver.solve()




class AffineLmiProblem(AffineLmi):
    """The state-feedback unknowns, ``x = [upper triangle of Q, vec(W), t]``; blocks are ``fn(Q, W, t)``."""

    def __init__(self, n: int, m: int, with_t: bool):
        super().__init__({"Q": (n, n), "W": (m, n)} | ({"t": ()} if with_t else {}), symmetric=("Q",))
        self.n, self.m, self.with_t = n, m, with_t

    def unpack(self, x):
        """``(Q, W, t)`` of the vector ``x`` (t = 0 without it)."""
        v = self.unknowns(x)
        return v["Q"], v["W"], v.get("t", 0.0)

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(Q, W, t) - shift I`` to be positive semidefinite (fn affine)."""
        super().add_psd(lambda Q, W, t=0.0: fn(Q, W, t), shift)


STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
          "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
          "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit", "MaxTime": "user_limit",
          "NumericalError": "solver_error", "InsufficientProgress": "solver_error"}
