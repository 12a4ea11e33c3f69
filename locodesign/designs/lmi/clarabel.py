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
CHUNK = 128   # basis vectors evaluated at once: bounds the dense scratch to CHUNK x d x d


def svec(M: np.ndarray) -> np.ndarray:
    """Upper triangle by columns, off-diagonals times sqrt(2) (Clarabel's PSDTriangleCone);
    of every matrix of a stack along the last two axes."""
    r, c, weight = _svec_indices(M.shape[-1])
    return M[..., r, c] * weight


@lru_cache(maxsize=64)
def _svec_selection(d: int) -> sparse.csr_matrix:
    """The sparse ``(d(d+1)/2, d*d)`` matrix S with ``S vec(M) = svec(M)`` (vec row by row)."""
    r, c, weight = _svec_indices(d)
    return sparse.csr_matrix((weight, (np.arange(len(r)), r * d + c)), shape=(len(r), d * d))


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
        self._blocks = []   # (F0 - shift I, J) of every cone: F(x) = F0 + reshape(J x)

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

    def _basis_chunks(self):
        """Zero, then every basis vector, in chunks of at most :data:`CHUNK` vectors (rows)."""
        yield np.zeros((1, self.n_x))
        for start in range(0, self.n_x, CHUNK):
            stop = min(start + CHUNK, self.n_x)
            E = np.zeros((stop - start, self.n_x))
            E[np.arange(stop - start), np.arange(start, stop)] = 1.0
            yield E

    def _evaluate_chunk(self, fn, X):
        """``fn`` at every row of ``X``, stacked along a leading axis (a dict of stacks when fn
        returns a dict), batched or one call at a time."""
        if self.batched:
            return fn(**self.unknowns(X))
        values = [fn(**self.unknowns(x)) for x in X]
        if isinstance(values[0], dict):
            return {name: np.stack([np.atleast_2d(v[name]) for v in values]) for name in values[0]}
        return np.asarray(values, dtype=float)

    def _evaluate(self, fn):
        """``fn`` at zero and at every basis vector: ``F0`` and the sparse coefficients, a
        ``(d*d, n_x)`` matrix whose column i is ``vec(F_i - F0)`` (a dict of pairs when fn
        returns a dict, else one pair).

        The basis is evaluated in chunks and each chunk's differences are kept sparse, so no
        dense ``(n_x, d, d)`` stack is ever held: a 40-state train has ``n_x = 861`` unknowns
        and 80 x 80 sector blocks, 44 MB per block dense and ~0.3 MB sparse.
        """
        chunks = self._basis_chunks()
        first = self._evaluate_chunk(fn, next(chunks))
        single = not isinstance(first, dict)
        first = {"": first} if single else first
        F0 = {name: np.asarray(F, dtype=float).reshape((-1,) + np.shape(F)[-2:])[0] if np.ndim(F) >= 2
              else np.reshape(np.asarray(F, dtype=float), (1, 1)) for name, F in first.items()}
        parts = {name: [] for name in F0}
        column = 0
        for X in chunks:
            values = self._evaluate_chunk(fn, X)
            values = {"": values} if single else values
            for name, F in values.items():
                d = F0[name].shape[-1]
                F = np.broadcast_to(np.asarray(F, dtype=float).reshape((-1,) + F0[name].shape) if np.ndim(F) >= 2
                                    else np.reshape(F, (-1, 1, 1)), (len(X), d, d))
                D = (F - F0[name]).reshape(len(X), d * d)
                cols, rows = np.nonzero(D)
                parts[name].append((rows, cols + column, D[cols, rows]))
            column += len(X)
        out = {}
        for name, F in F0.items():
            d = F.shape[-1]
            rows, cols, vals = (np.concatenate(x) for x in zip(*parts[name])) if parts[name] else ([], [], [])
            out[name] = (F, sparse.csc_matrix((vals, (rows, cols)), shape=(d * d, self.n_x)))
        return out[""] if single else out

    def linear(self, fn) -> np.ndarray:
        """The cost vector c of an affine scalar ``fn(**unknowns)`` (its constant dropped)."""
        _, J = self._evaluate(fn)
        return J.toarray().ravel()

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(**unknowns) - shift I`` to be positive semidefinite (fn affine, symmetric)."""
        self.add_psd_blocks(lambda **v: {"block": fn(**v)}, {"block": shift})

    def add_psd_blocks(self, fn, shifts: dict):
        """Require every block ``fn(**unknowns)[name] - shifts[name] I`` to be positive semidefinite:
        one PSD cone each, from one evaluation of ``fn`` per basis vector (or per chunk, batched)."""
        for name, (F0, J) in self._evaluate(fn).items():
            d = F0.shape[-1]
            # s = b - A x = svec(F(x) - shift I)  ->  b = svec(F0 - shift I), A = -[svec(F_i)]
            self._A.append(-(_svec_selection(d) @ J))
            self._b.append(svec(F0 - shifts[name] * np.eye(d)))
            self._cones.append(d)
            self._blocks.append((F0 - shifts[name] * np.eye(d), J))

    def solve(self, cost: np.ndarray, tol: float = 1e-8, max_iter: int = 200):
        """Clarabel's solution object (``x``, ``status``, ``iterations``, ``solve_time``)."""
        import clarabel

        A = sparse.vstack(self._A, format="csc")
        b = np.concatenate(self._b)
        P = sparse.csc_matrix((self.n_x, self.n_x))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = max_iter
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
        solver = clarabel.DefaultSolver(P, np.asarray(cost, dtype=float), A, b,
                                        [clarabel.PSDTriangleConeT(d) for d in self._cones], settings)
        return solver.solve()

    def solve_ipm(self, cost: np.ndarray, tol: float = 1e-8, max_iter: int = 60):
        """The same problem by the Schur-complement interior-point method of :mod:`.ipm`
        (``x``, ``status`` in Clarabel's words, ``iterations``, ``solve_time``, and ``Z``)."""
        from .ipm import MIN_TOL, solve

        return solve(self._blocks, cost, max(tol, MIN_TOL), max_iter)




class AffineLmiProblem(AffineLmi):
    """The state-feedback unknowns, ``x = [upper triangle of Q, vec(W), t]``; blocks are ``fn(Q, W, t)``."""

    def __init__(self, n: int, m: int, with_t: bool, batched: bool = False):
        super().__init__({"Q": (n, n), "W": (m, n)} | ({"t": ()} if with_t else {}), symmetric=("Q",),
                         batched=batched)
        self.n, self.m, self.with_t = n, m, with_t

    def unpack(self, x):
        """``(Q, W, t)`` of the vector ``x`` (t = 0 without it)."""
        v = self.unknowns(x)
        return v["Q"], v["W"], v.get("t", 0.0)

    def add_psd(self, fn, shift: float = 0.0):
        """Require ``fn(Q, W, t) - shift I`` to be positive semidefinite (fn affine)."""
        AffineLmi.add_psd_blocks(self, lambda **v: {"block": fn(v["Q"], v["W"], v.get("t", 0.0))}, {"block": shift})

    def add_psd_blocks(self, fn, shifts: dict):
        """Require every block ``fn(Q, W, t)[name] - shifts[name] I`` to be positive semidefinite."""
        AffineLmi.add_psd_blocks(self, lambda **v: fn(v["Q"], v["W"], v.get("t", 0.0)), shifts)


STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
          "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
          "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit", "MaxTime": "user_limit",
          "NumericalError": "solver_error", "InsufficientProgress": "solver_error"}
