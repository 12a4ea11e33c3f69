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

from functools import lru_cache

import numpy as np
from scipy import sparse

SQRT2 = np.sqrt(2.0)


def svec(M: np.ndarray) -> np.ndarray:
    """Upper triangle by columns, off-diagonals times sqrt(2) (Clarabel's PSDTriangleCone);
    of every matrix of a stack along the last two axes."""
    r, c, weight = _svec_indices(M.shape[-1])
    return M[..., r, c] * weight


@lru_cache(maxsize=64)
def _svec_indices(d: int):
    rows, cols = np.triu_indices(d)
    order = np.lexsort((rows, cols))          # column-major over the upper triangle
    r, c = rows[order], cols[order]
    return r, c, np.where(r == c, 1.0, SQRT2)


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
    batched : bool
        Evaluate every block function once, on stacks of unknowns (a leading axis: zero,
        then every basis vector; a scalar as shape ``(k, 1, 1)``): the function must then
        broadcast (``@``, ``swapaxes``, :func:`.blocks.stacked_block`).  Otherwise it is
        called once per basis vector on plain arrays.

    Examples
    --------
    >>> lp = AffineLmi({"P": (2, 2), "t": ()}, symmetric=("P",))
    >>> lp.add_psd(lambda P, t: P - np.eye(2))
    >>> lp.add_psd(lambda P, t: t - P[0, 0] - P[1, 1])
    >>> round(float(lp.unknowns(np.asarray(lp.solve(lp.linear(lambda P, t: t)).x))["t"]), 6)
    2.0
    """

    def __init__(self, shapes: dict, symmetric=(), batched: bool = False):
        self.shapes = dict(shapes)
        self.symmetric = set(symmetric)
        self.batched = batched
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
        """The unknowns of ``x`` (one vector, or a stack of them along the last axis): name -> array
        (a float for a scalar of one vector)."""
        x = np.asarray(x, dtype=float)
        lead = x.shape[:-1]
        out = {}
        for name, shape in self.shapes.items():
            values = x[..., self._slices[name]]
            if name in self.symmetric:
                rows, cols = np.triu_indices(shape[0])
                M = np.zeros(lead + shape)
                M[..., rows, cols] = values
                M[..., cols, rows] = values
                out[name] = M
            elif shape == ():
                out[name] = values[..., 0].reshape(lead + (1, 1)) if lead else float(values[0])
            else:
                out[name] = values.reshape(lead + shape)
        return out

    def _basis(self):
        zero = np.zeros(self.n_x)
        yield self.unknowns(zero)
        for i in range(self.n_x):
            e = zero.copy()
            e[i] = 1.0
            yield self.unknowns(e)

    def _evaluate(self, fn):
        """``fn`` at zero and at every basis vector, stacked along a leading axis (a dict of stacks
        when fn returns a dict), batched or one call at a time."""
        if self.batched:
            return fn(**self.unknowns(np.vstack([np.zeros(self.n_x), np.eye(self.n_x)])))
        values = [fn(**v) for v in self._basis()]
        if isinstance(values[0], dict):
            return {name: np.stack([np.atleast_2d(v[name]) for v in values]) for name in values[0]}
        return np.asarray(values, dtype=float)

    def linear(self, fn) -> np.ndarray:
        """The cost vector c of an affine scalar ``fn(**unknowns)`` (its constant dropped)."""
        values = np.reshape(self._evaluate(fn), (self.n_x + 1,))
        return values[1:] - values[0]

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(**unknowns) - shift I`` to be positive semidefinite (fn affine, symmetric)."""
        self.add_psd_blocks(lambda **v: {"block": fn(**v)}, {"block": shift})

    def add_psd_blocks(self, fn, shifts: dict):
        """Require every block ``fn(**unknowns)[name] - shifts[name] I`` to be positive semidefinite:
        one PSD cone each, from one evaluation of ``fn`` per basis vector (or one in all, batched)."""
        for name, F in self._evaluate(fn).items():
            F = np.broadcast_to(F, (self.n_x + 1,) + F.shape[-2:])
            d = F.shape[-1]
            # s = b - A x = svec(F(x) - shift I)  ->  b = svec(F0 - shift I), A = -[svec(F_i)]
            self._A.append(-svec(F[1:] - F[0]).T)
            self._b.append(svec(F[0] - shifts[name] * np.eye(d)))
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
