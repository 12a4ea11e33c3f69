"""Continuous Riccati and Lyapunov solves, and the numpy re-check of any LQR gain.

One implementation, used by the LQR designs (all three solvers), the H2 LMI
design, the LQR polish of the CVXPY path and the LQR certificate
(:mod:`locodesign.designs._riccati_check`): SLICOT (through slycot, as
python-control) when installed, else scipy.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import linalg
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov


def _solver_name() -> str:
    from importlib.util import find_spec

    if find_spec("slycot") is None:
        return "scipy solve_continuous_are (slycot not installed)"
    return "SLICOT sb02md (slycot)"


RICCATI_SOLVER = _solver_name()   # the one that runs here, as the report says


def riccati_gain(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """``(K, P)`` of continuous-time LQR from the stabilising ARE solution.

    SLICOT's ``sb02md`` (Schur method, as python-control uses) when slycot is
    installed -- 3 to 7 times faster than scipy's ``solve_continuous_are`` here --
    else scipy.
    """
    try:
        from slycot import sb02md, sb02mt
    except ImportError:
        P = solve_continuous_are(A, B, Q, R)
    else:
        n, m = B.shape
        *_, G = sb02mt(n, m, np.array(B, dtype=float), np.array(R, dtype=float))
        P = sb02md(n, np.array(A, dtype=float), G, np.array(Q, dtype=float), "C", sort="S")[0]
    P = 0.5 * (P + P.T)
    return np.linalg.solve(R, B.T @ P), P


EIGENVECTOR_STATES = 100   # from this size the solve takes the stable eigenvectors of the Hamiltonian
EIGENVECTOR_SOLVER = "stable eigenvectors of the Hamiltonian (LAPACK geev), SLICOT sb02md as fallback"


@dataclass(frozen=True)
class StableBasis:
    """A real basis ``U`` of the closed loop's eigenvectors, ``(A - BK) U = U L`` with L block
    diagonal: a real eigenvalue, or ``[[a, b], [-b, a]]`` for the pair ``a +- ib`` (columns
    Re v, Im v); real eigenvalues first.  ``values`` are the n eigenvalues in column order."""

    U: np.ndarray
    values: np.ndarray
    n_real: int
    lu_of_transpose: tuple       # scipy's LU of U', factored once for P and every Lyapunov solve


def riccati_by_eigenvectors(A, B, Q, R) -> tuple[np.ndarray, np.ndarray, StableBasis] | None:
    """``(K, P, basis)`` from the stable eigenvectors ``[U1; U2]`` of the Hamiltonian
    ``[[A, -G], [-Q, -A']]``, ``G = B R^-1 B'``: ``P = U2 U1^-1`` (Laub 1979, the subspace
    of the ordered Schur method without reordering the Schur form, which is a fifth of
    sb02md's time at 200 states); None when they do not give one (an eigenvalue on the axis).
    Eigenvectors can be ill-conditioned where Schur vectors are not: the caller keeps (K, P)
    only through the numpy certificate, and the basis U1 (the closed loop's eigenvectors)
    serves that certificate's Lyapunov solve (:func:`lyapunov_in_basis`)."""
    n = len(A)
    G = B @ np.linalg.solve(R, B.T)
    w, V = np.linalg.eig(np.block([[A, -G], [-Q, -A.T]]))
    keep = (w.real < 0) & (w.imag >= 0)
    w, V = w[keep], V[:, keep]
    real = w.imag == 0
    if real.sum() + 2 * (~real).sum() != n:
        return None
    pairs = V[:, ~real]
    U = np.empty((2 * n, n))
    n_real = int(real.sum())
    U[:, :n_real] = V[:, real].real
    U[:, n_real::2], U[:, n_real + 1::2] = pairs.real, pairs.imag
    values = np.concatenate([w[real].real.astype(complex), np.column_stack([w[~real], w[~real].conj()]).ravel()])
    U1 = U[:n].copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", linalg.LinAlgWarning)      # a singular U1 shows as non-finite P
        lu = linalg.lu_factor(U1.T, check_finite=False)
        P = linalg.lu_solve(lu, U[n:].T, check_finite=False).T       # P = U2 U1^-1
    if not np.all(np.isfinite(P)):
        return None
    P = 0.5 * (P + P.T)
    return np.linalg.solve(R, B.T @ P), P, StableBasis(U1, values, n_real, lu)


def lyapunov_in_basis(basis: StableBasis, W) -> np.ndarray:
    """X with ``Acl'X + X Acl + W = 0`` from ``Acl U = U L`` (``basis``): ``Y = U'XU`` solves
    ``L'Y + YL = -U'WU``, diagonal in the complex eigenvectors ``U S`` (S: ``[[1, 1], [i, -i]]``
    on each pair), so Y costs O(n^2) and X two solves with U -- 4 ms at 200 states against 25
    for a Schur-based solve.  Only as good as U's conditioning: the caller checks the residual."""
    k = basis.n_real

    def times_S(M):        # M S
        out = M.astype(complex)
        out[:, k::2], out[:, k + 1::2] = M[:, k::2] + 1j * M[:, k + 1::2], M[:, k::2] - 1j * M[:, k + 1::2]
        return out

    def times_S_inv(M):    # M S^-1, S^-1 = [[1, -i], [1, i]] / 2 on each pair
        out = M.copy()
        out[:, k::2], out[:, k + 1::2] = (M[:, k::2] + M[:, k + 1::2]) / 2, 1j * (M[:, k + 1::2] - M[:, k::2]) / 2
        return out

    U, d = basis.U, basis.values
    C = U.T @ W @ U
    Cc = times_S(times_S(C).conj().T).conj().T                          # S^H C S
    Yc = -Cc / (d.conj()[:, None] + d[None, :])
    Y = times_S_inv(times_S_inv(Yc).conj().T).conj().T.real            # S^-H Yc S^-1
    lu = basis.lu_of_transpose
    X = linalg.lu_solve(lu, linalg.lu_solve(lu, Y.T).T)                 # U^-T Y U^-1
    return 0.5 * (X + X.T)


def lyapunov(A, Q) -> np.ndarray:
    """X with ``A'X + XA + Q = 0`` (SLICOT ``sb03md`` when available, else scipy)."""
    try:
        from slycot import sb03md57
    except ImportError:
        X = solve_continuous_lyapunov(A.T, -Q)
    else:
        n = len(A)
        # SB03MD with trana = "T" solves op(M)' X + X op(M) = C with op(M) = M': pass M = A'.
        X = sb03md57(np.array(A, dtype=float).T.copy(), np.eye(n), -np.array(Q, dtype=float), "C", "X", "N", "T")[2]
    return 0.5 * (X + X.T)
