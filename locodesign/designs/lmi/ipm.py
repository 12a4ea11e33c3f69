"""A primal-dual interior-point method for LMI problems whose coefficients are sparse.

The problem is the one :class:`.clarabel.AffineLmi` assembles::

    min c'x   s.t.   S_j = F_j0 + sum_i x_i F_ji  >= 0   (j = 1 .. p, d_j x d_j blocks)
    max -sum_j tr(F_j0 Z_j)   s.t.   sum_j tr(F_ji Z_j) = c_i,   Z_j >= 0   (its dual)

Clarabel factors the full KKT matrix, in which every PSD cone of size d is a dense block
of size d(d+1)/2: for a 40-state train the 80 x 80 sector blocks are 3240 x 3240 dense,
and one iteration costs tens of GFlop (more than 30 s for N = 10 with a sector).  Here the
search direction comes from the Schur complement in x alone (HKM direction, Helmberg,
Rendl, Vanderbei & Wolkowicz 1996; Kojima, Shindoh & Hara 1997; Monteiro 1997)::

    M_ik = sum_j tr(F_ji Z_j F_jk S_j^-1)            (n_x x n_x, dense, Cholesky)

formed from the sparse F_ji (each a handful of entries: the chain's A has three per row)
with d small sparse products and one GEMM per block, O(n_x d^3) in all, as SDPA and
SDPT3 form theirs.  A block that is the real form of a Hermitian matrix (the sector LMI)
is solved as that n x n Hermitian matrix.  Infeasible start (S = Z = I: the problems come
balanced), Mehrotra predictor-corrector, separate primal and dual step lengths (Todd, Toh
& Tutuncu 1998).

Near the end M is ill-conditioned beyond double precision (cond 1e17 and more for the
robust region design of a 40-state train, whose M is flat along changes of Q within the
span of its large eigenvectors: they hardly change any block).  Two things keep the dual
residual converging with the gap there.  Each direction is refined by up to REFINE steps
of GCR against the exact operator, with the Cholesky factor of the rounded M as
preconditioner and the correction of (dx, dS, dZ) accumulated, not recovered from dx
(SDPT3 refines with a Cholesky-preconditioned symmetric QMR likewise).  And once
mu < NEIGHBOURHOOD_FROM mu_0, sigma keeps mu >= NEIGHBOURHOOD (mu_0 / ||rd_0||) ||rd||, the
neighbourhood of infeasible interior-point methods, so that the dual residual has come
down before the flat directions are lost to rounding (what lies in them then stays).
Without them that design stopped at rd 3e-8 and gap 2e-6 ("AlmostSolved"); with them it
is "Solved" (gap 2.8e-9, rd 1.9e-10, 30 iterations).  Infeasibility
is a status, not an exception: "PrimalInfeasible" when the dual iterate is a ray
(``Z >= 0``, ``|sum_j tr(F_ji Z_j)| <= INFEASIBLE_TOL (-sum_j tr(F_j0 Z_j))``); a run
that ends otherwise is "MaxIterations" or "NumericalError", and the caller
(:func:`.solve._solve_direct`) settles a region design on the bounded problem.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import linalg, sparse

STEP = 0.9           # fraction of the step to the boundary of the cone (0.98 took 37-82 iterations, 0.9 24-28)
REFINE = 10          # most minimal-residual (GCR) steps that refine each Newton direction ...
REFINE_PREDICTOR = 2 # ... and the predictor, which only sets sigma and Mehrotra's correction
MIN_TOL = 1e-9       # tighter asks (the H2 design's 1e-10, meant for Clarabel) are solved to this
STALL = 2            # iterations without progress (worst of gap and residuals down by PROGRESS) ...
PROGRESS = 0.5       # ... before a run within ALMOST * tol stops
ALMOST = 1e3         # a stalled iterate within ALMOST * tol is "AlmostSolved" (Clarabel's reduced tolerances)
INFEASIBLE_TOL = 1e-8  # a dual ray is a certificate when |sum tr(F_i Z)| <= this * (-sum tr(F_0 Z))
NEIGHBOURHOOD = 10.0   # once mu < NEIGHBOURHOOD_FROM mu_0, mu is kept >= NEIGHBOURHOOD (mu_0 / ||rd_0||) ||rd|| ...
NEIGHBOURHOOD_FROM = 1e-2
RESPONSIVE = 0.9       # ... while the centring works: ||rd|| fell below RESPONSIVE times its last value


@dataclass(frozen=True)
class IpmSolution:
    """What :func:`solve` found; ``Z`` the dual matrices (the multipliers of the blocks)."""

    x: np.ndarray
    status: str            # "Solved", "AlmostSolved", "PrimalInfeasible", "MaxIterations", "NumericalError"
    iterations: int
    solve_time: float
    Z: tuple
    gap: float
    primal_residual: float
    dual_residual: float


def _hermitian_form(F0, J):
    """``(F0_c, J_c)`` of a block that is the real form ``[[A, -B], [B, A]]`` of the Hermitian
    ``A + iB`` (every coefficient alike), else None.  The sector LMI is one: ``[[s S, c N],
    [-c N, s S]] < 0`` with S symmetric and N skew is ``s S - i c N < 0`` (half the size)."""
    d = F0.shape[0]
    if d % 2 or d < 4:
        return None
    n = d // 2
    idx = np.arange(d * d).reshape(d, d)
    A, B = idx[:n, :n].ravel(), idx[n:, :n].ravel()
    D, C = idx[n:, n:].ravel(), idx[:n, n:].ravel()
    Jr = sparse.csr_matrix(J)
    F = np.ravel(F0)
    same = lambda a, b: (np.array_equal(F[a], F[b]) and (Jr[a] - Jr[b]).count_nonzero() == 0)
    if not (same(A, D) and np.array_equal(F[C], -F[B]) and (Jr[C] + Jr[B]).count_nonzero() == 0):
        return None
    return (F[A] + 1j * F[B]).reshape(n, n), sparse.csc_matrix(Jr[A] + 1j * Jr[B])


class _Block:
    """One LMI block ``F0 + mat(J x) >= 0``, real symmetric or (``weight`` 2) complex Hermitian:
    a real ``[[A, -B], [B, A]]`` block is solved as ``A + iB``, whose traces are half the real ones."""

    def __init__(self, F0: np.ndarray, J: sparse.spmatrix):
        F0 = np.asarray(F0, dtype=float)
        self.real_size = F0.shape[0]
        hermitian = _hermitian_form(F0, J)
        self.weight = 1.0 if hermitian is None else 2.0
        if hermitian is not None:
            F0, J = hermitian
        self.F0 = F0
        self.d = d = F0.shape[0]
        J = sparse.csc_matrix(J)
        self.J = J
        self.JH = J.conj().T.tocsr()
        if self.weight == 2.0:
            # M is real: Re(J^H H) = Re(J)' Re(H) + Im(J)' Im(H), two real products for one complex.
            self.JrT, self.JiT = (sparse.csr_matrix(part.T) for part in (J.real, J.imag))
        JT = J.T.tocsc()
        self.row_blocks = [JT[:, p * d:(p + 1) * d].tocsr() for p in range(d)]   # J_p^T: (n_x, d) each
        self._work = None
        m = J.shape[1]
        coo = J.tocoo()
        r, c = np.divmod(coo.row, d)
        # Each F_k touches a few rows (and the same columns): R_k, padded to one width R with
        # rows where F_k is zero.  Then Z F_k S^-1 = Z[:, R_k] (F_k[R_k, R_k] S^-1[R_k, :]).
        support = np.zeros((m, d), dtype=bool)
        support[coo.col, r] = True
        width = max(1, int(support.sum(axis=1).max(initial=1)))
        self.rows = np.argsort(~support, axis=1, kind="stable")[:, :width]     # (m, R)
        where = np.empty((m, d), dtype=int)
        where[np.arange(m)[:, None], self.rows] = np.arange(width)[None, :]
        self.small = np.zeros((m, width, width), dtype=J.dtype)
        self.small[coo.col, where[coo.col, r], where[coo.col, c]] = coo.data

    def value(self, x):
        return self.F0 + (self.J @ x).reshape(self.d, self.d)

    def inner(self, X, Y) -> float:
        """``tr(X Y)`` of the real block (both Hermitian)."""
        return self.weight * float(np.real(np.vdot(X, Y)))

    def adjoint(self, Y):
        """``[tr(F_i Y)]_i`` of the real block (Y square; only its Hermitian part counts)."""
        return self.weight * np.real(self.JH @ np.ravel(_herm(Y)))

    def schur(self, Sinv, Z):
        """``[tr(F_i Z F_k S^-1)]_ik = J^H (S^-T (x) Z) J``, with ``(S^-T (x) Z) J`` built in the
        layout the last sparse product reads (``(d*d, n_x)``, the unknown's index fastest), so no
        large array is ever transposed: ``U_p = (J_p^T S^-1)^T`` for each block row p of J (a
        sparse product and a transpose small enough for the cache), then one GEMM ``Z [U_1 ...]``.
        The two (d, d, n_x) work arrays are kept between iterations (no page faults).  A Hermitian
        block keeps real and imaginary parts apart (``[[Re Z, -Im Z], [Im Z, Re Z]]`` times
        ``[Re U; Im U]``, the same flops as the complex GEMM) so that only the real part of the
        last product is formed: 23 ms instead of 28 for a 40 x 40 block of a 40-state train."""
        m, d = self.J.shape[1], self.d
        if self.weight == 1.0:
            if self._work is None:
                self._work = (np.empty((d, d, m)), np.empty((d, d * m)))
            U, H = self._work
            for p, Jp in enumerate(self.row_blocks):
                U[p] = (Jp @ Sinv).T                              # U[p, c, k] = sum_q F_k[p, q] S^-1[q, c]
            np.matmul(Z, U.reshape(d, d * m), out=H)              # H[r, (c, k)] = (Z F_k S^-1)[r, c]
            return self.JH @ H.reshape(d * d, m)                  # <F_i, Z F_k S^-1>
        if self._work is None:
            self._work = (np.empty((2 * d, d, m)), np.empty((2 * d, d * m)))
        U, H = self._work
        for p, Jp in enumerate(self.row_blocks):
            X = (Jp @ Sinv).T
            U[p], U[d + p] = X.real, X.imag
        np.matmul(np.block([[Z.real, -Z.imag], [Z.imag, Z.real]]), U.reshape(2 * d, d * m), out=H)
        return self.weight * (self.JrT @ H[:d].reshape(d * d, m) + self.JiT @ H[d:].reshape(d * d, m))

    def to_real(self, X):
        """The real block of a Hermitian ``A + iB``: ``[[A, -B], [B, A]]`` (X itself when real)."""
        if self.weight == 1.0:
            return X
        return np.block([[X.real, -X.imag], [X.imag, X.real]])


def _herm(X):
    return 0.5 * (X + X.conj().T)


def _max_step(X, dX):
    """The largest a with X + a dX >= 0 (inf if dX does not leave the cone)."""
    L = np.linalg.cholesky(X)
    Li = linalg.solve_triangular(L, np.eye(len(X)), lower=True)
    lam = np.linalg.eigvalsh(_herm(Li @ dX @ Li.conj().T)).min()
    return np.inf if lam >= 0 else -1.0 / lam


def _inverse(L):
    """``S^-1`` from the Cholesky factor L of S."""
    Li = linalg.solve_triangular(L, np.eye(len(L)), lower=True)
    return Li.conj().T @ Li


def _dual_step(L, Z, dS, corr, sigma_mu):
    """HKM: ``sigma mu S^-1 - Z - (Z dS + corr) S^-1`` (corr: Mehrotra's ``dZ_aff dS_aff``)."""
    X = sigma_mu * np.eye(len(Z)) - Z @ dS
    if corr is not None:
        X = X - corr
    return _right_solve(L, X) - Z


def _step_of(blocks, Z, chol, v):
    """What a step v in x does: ``F(v)`` and ``-(Z F(v) S^-1)`` (Hermitian parts) per block, and
    ``M v = sum_j A_j'(Z F(v) S^-1)`` (the Schur complement applied exactly, not its rounded factor)."""
    dS, dZ, Mv = [], [], np.zeros(len(v))
    for b, Zi, L in zip(blocks, Z, chol):
        Fv = (b.J @ v).reshape(b.d, b.d)
        G = _herm(_right_solve(L, Zi @ Fv))
        dS.append(_herm(Fv))
        dZ.append(-G)
        Mv += b.adjoint(G)
    return dS, dZ, Mv


def _refine(blocks, Z, chol, precondition, r, steps, target):
    """The correction ``(y, dS(y), dZ(y))`` of a direction whose dual equation misses by ``-r``
    (``r = A'(dZ) - rd``): GCR (Eisenstat, Elman & Schultz 1983) on ``M y = r`` with the exact
    operator of :func:`_step_of`, preconditioned by the Cholesky factor of the rounded M.

    The correction is accumulated step by step, never recovered from the corrected dx: that
    recovery repeats the rounding of ``Z dS S^-1`` (~eps ||Z|| ||dS|| ||S^-1||, ||S^-1|| ~ 1e12 at
    the end) at the size of the whole step.  And GCR, not plain refinement with the factor: near
    the end M has cond 1e17 and more, the rounded M is off by several percent in its flat
    directions, and x -= M^-1 error contracts by 0.5-0.98 a step where GCR, which minimises the
    residual over every direction tried so far, gains a factor 100 or more in as many steps."""
    m = len(r)
    y, dS, dZ = np.zeros(m), None, None
    basis = []                                   # (q, z, dS(z), dZ(z)) with the q orthonormal
    for _ in range(steps):
        if np.linalg.norm(r) <= target:
            break
        z = precondition(r)
        dSz, dZz, q = _step_of(blocks, Z, chol, z)
        for qj, zj, dSj, dZj in basis:           # modified Gram-Schmidt on M z
            beta = q @ qj
            q, z = q - beta * qj, z - beta * zj
            dSz = [a - beta * b for a, b in zip(dSz, dSj)]
            dZz = [a - beta * b for a, b in zip(dZz, dZj)]
        norm = np.linalg.norm(q)
        if not norm > 0:
            break
        q, z = q / norm, z / norm
        dSz, dZz = [a / norm for a in dSz], [a / norm for a in dZz]
        alpha = q @ r
        y = y + alpha * z
        dS = [alpha * a for a in dSz] if dS is None else [a + alpha * b for a, b in zip(dS, dSz)]
        dZ = [alpha * a for a in dZz] if dZ is None else [a + alpha * b for a, b in zip(dZ, dZz)]
        r = r - alpha * q
        basis.append((q, z, dSz, dZz))
    return y, dS, dZ


def _right_solve(L, X):
    """``X S^-1`` by two triangular solves with the factor L of S (not by the explicit inverse,
    whose rounding, ~eps ||S^-1|| with ||S^-1|| ~ 1e11 near the end, stalls the dual residual)."""
    return linalg.cho_solve((L, True), X.conj().T).conj().T


def solve(blocks, c, tol: float = 1e-8, max_iter: int = 100, log=None) -> IpmSolution:
    """Solve ``min c'x`` s.t. every ``F0 + mat(J x)`` of ``blocks`` (pairs ``(F0, J)``) is PSD;
    ``log(iteration, dict)`` if given is called with the figures of every iteration."""
    start = time.perf_counter()
    blocks = [_Block(F0, J) for F0, J in blocks]
    c = np.asarray(c, dtype=float)
    m = len(c)
    x = np.zeros(m)
    S, Z = [], []
    for b in blocks:
        # S = Z = I: the problems come balanced (:func:`.solve.state_scaling`, unit input); SDPT3's
        # data-scaled start (10 and more) took 37-65 iterations where I takes 24-26.
        # A block whose constant part is large (a bound such as Q <= 1e4 Q_FLOOR) starts inside it.
        eta = max(1.0, 2.0 * float(np.abs(np.linalg.eigvalsh(b.F0)).max(initial=0.0)))
        S.append(eta * np.eye(b.d, dtype=b.F0.dtype))
        Z.append(np.eye(b.d, dtype=b.F0.dtype))
    n_total = sum(b.real_size for b in blocks)
    norm_c = 1.0 + np.linalg.norm(c)
    norm_F0 = 1.0 + np.sqrt(sum(b.inner(b.F0, b.F0) for b in blocks))
    status = "MaxIterations"
    gap = rp_norm = rd_norm = np.inf
    best = (np.inf, x, tuple(Z), np.inf, np.inf, np.inf)
    best_it, progress = 0, np.inf
    mu0 = rd0 = rd_last = None
    it = 0
    for it in range(1, max_iter + 1):
        rp = [b.value(x) - Si for b, Si in zip(blocks, S)]                 # F(x) - S
        Aty = sum(b.adjoint(Zi) for b, Zi in zip(blocks, Z))
        rd = c - Aty
        primal = float(c @ x)
        dual = -sum(b.inner(b.F0, Zi) for b, Zi in zip(blocks, Z))
        mu = sum(b.inner(Si, Zi) for b, Si, Zi in zip(blocks, S, Z)) / n_total
        gap = abs(primal - dual) / (1.0 + abs(primal) + abs(dual))
        rp_norm = np.sqrt(sum(b.inner(r, r) for b, r in zip(blocks, rp))) / norm_F0
        rd_norm = np.linalg.norm(rd) / norm_c
        if mu0 is None:
            mu0, rd0 = mu, np.linalg.norm(rd)
        if log is not None:
            log(it, {"primal": primal, "dual": dual, "gap": gap, "rp": rp_norm, "rd": rd_norm, "mu": mu})
        if gap <= tol and rp_norm <= tol and rd_norm <= tol:
            status = "Solved"
            break
        worst = max(gap, rp_norm, rd_norm)
        if worst < PROGRESS * progress:
            progress, best_it = worst, it
        if worst < best[0]:
            best = (worst, x, tuple(Z), gap, rp_norm, rd_norm)
        if it - best_it > STALL and best[0] <= ALMOST * tol:
            break
        # A dual ray: Z with sum tr(F_i Z) ~ 0 and sum tr(F0 Z) < 0 proves primal infeasibility.
        f0z = -dual
        if f0z < 0 and np.linalg.norm(Aty) <= INFEASIBLE_TOL * -f0z and it > 5:
            status = "PrimalInfeasible"
            break
        try:
            chol = [np.linalg.cholesky(Si) for Si in S]
            Sinv = [_inverse(L) for L in chol]
        except np.linalg.LinAlgError:
            status = "NumericalError"
            break
        M = sum(b.schur(Si_inv, Zi) for b, Si_inv, Zi in zip(blocks, Sinv, Z))
        M = 0.5 * (M + M.T)
        try:
            factor = linalg.cho_factor(M + 1e-14 * np.trace(M) / m * np.eye(m))
        except linalg.LinAlgError:
            status = "NumericalError"
            break

        def direction(sigma_mu, corrections, refine=REFINE):
            rhs = -rd.copy()
            for b, Zi, L, r, corr in zip(blocks, Z, chol, rp, corrections):
                rhs += b.adjoint(_dual_step(L, Zi, r, corr, sigma_mu))
            dx = linalg.cho_solve(factor, rhs)
            dS, dZ = [], []
            for b, Zi, L, r, corr in zip(blocks, Z, chol, rp, corrections):
                dSi = (b.J @ dx).reshape(b.d, b.d) + r
                dS.append(_herm(dSi))
                dZ.append(_herm(_dual_step(L, Zi, dSi, corr, sigma_mu)))
            # The dual equation A'(dZ) = rd against the operator itself, not the rounded M: near
            # the end M is ill-conditioned (cond 1e17 and more) and the dual residual otherwise
            # stalls at ~3e-8.  (dS = F(dx) + rp holds exactly: the primal side needs no refinement.)
            miss = sum(b.adjoint(d) for b, d in zip(blocks, dZ)) - rd
            y, dSy, dZy = _refine(blocks, Z, chol, lambda r: linalg.cho_solve(factor, r), miss, refine,
                                  1e-3 * tol * norm_c)
            if dSy is not None:
                dx = dx + y
                dS = [a + b for a, b in zip(dS, dSy)]
                dZ = [a + b for a, b in zip(dZ, dZy)]
            return dx, dS, dZ

        def steps(dS, dZ):
            ap = min([1.0] + [STEP * _max_step(Si, d) for Si, d in zip(S, dS)])
            ad = min([1.0] + [STEP * _max_step(Zi, d) for Zi, d in zip(Z, dZ)])
            return ap, ad

        try:
            dx, dS, dZ = direction(0.0, [None] * len(blocks), REFINE_PREDICTOR)
            ap, ad = steps(dS, dZ)
            mu_aff = sum(blk.inner(Si + ap * a, Zi + ad * b)
                         for blk, Si, a, Zi, b in zip(blocks, S, dS, Z, dZ)) / n_total
            sigma = min(1.0, (mu_aff / mu) ** 3)
            # The neighbourhood of infeasible interior-point methods (Kojima, Megiddo & Mizuno 1993;
            # Potra & Sheng 1998 for SDP): the dual residual may not lag behind mu.  Past the point
            # where cond M ~ 1/eps the flat directions of M (Q within its large eigenvectors) are
            # lost to rounding, and whatever dual residual lies in them then stays: Mehrotra's
            # sigma took mu from 1e-7 to 6e-12 in five steps while rd stayed at 3e-8 and the gap
            # at 1.7e-6.  Centred until rd has come down with mu, the run ends at rd 1.9e-10
            # and gap 2.8e-9.  Not once the residual no longer responds (then centring is no use),
            # nor early (where it costs steps and nothing freezes yet).
            norm_rd = np.linalg.norm(rd)
            if (mu < NEIGHBOURHOOD_FROM * mu0 and rd0 > 0
                    and (rd_last is None or norm_rd <= RESPONSIVE * rd_last)):
                sigma = max(sigma, min(1.0, NEIGHBOURHOOD * (mu0 / rd0) * norm_rd / mu))
            rd_last = norm_rd
            dx, dS, dZ = direction(sigma * mu, [b @ a for a, b in zip(dS, dZ)])
            ap, ad = steps(dS, dZ)
        except (np.linalg.LinAlgError, ValueError):     # a singular S or Z, or an overflow
            status = "NumericalError"
            break
        if not (np.all(np.isfinite(dx)) and np.isfinite(ap) and np.isfinite(ad)):
            status = "NumericalError"
            break
        if log is not None:
            log(it, {"step_primal": ap, "step_dual": ad, "sigma": sigma})
        x = x + ap * dx
        S = [Si + ap * d for Si, d in zip(S, dS)]
        Z = [Zi + ad * d for Zi, d in zip(Z, dZ)]
        S = [_herm(Si) for Si in S]
        Z = [_herm(Zi) for Zi in Z]
    if status not in ("Solved", "PrimalInfeasible") and best[0] <= ALMOST * max(tol, 1e-12):
        # Stalled or stopped near the end (the dual side stagnates first): the best iterate,
        # which the caller re-checks like any other.
        status = "AlmostSolved"
        _, x, Z, gap, rp_norm, rd_norm = best
    Z = tuple(b.to_real(Zi) for b, Zi in zip(blocks, Z))
    return IpmSolution(x, status, it, time.perf_counter() - start, Z, float(gap), float(rp_norm),
                       float(rd_norm))
