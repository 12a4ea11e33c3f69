"""Exact sampled simulation of linear systems ``x' = A x``.

Sampling ``x(t)`` on a uniform grid is exact with ``Phi = expm(A h)``; the
powers ``Phi^k x0`` are built by doubling (``[X, Phi^m X]``), which takes
``log2(n)`` matrix products instead of ``n`` Python steps.  Integrals of
quadratic forms over each sample interval are exact through Van Loan's
block exponential, so the control energy needs no quadrature rule.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, null_space

from .modal import RIGID_RANK_TOL, rigid_modes


def propagate(Phi: np.ndarray, x0: np.ndarray, n_samples: int) -> np.ndarray:
    """``[x0, Phi x0, ..., Phi^(n-1) x0]`` as an ``(n_samples, n)`` array.

    ``x0`` may also be ``(n, m)`` (m initial states at once); the result is then
    ``(n_samples, n, m)``.
    """
    x0 = np.asarray(x0, dtype=float)
    X = (x0[:, None] if x0.ndim == 1 else x0)[None]    # as columns: BLAS products, not einsum loops
    P = Phi
    while X.shape[0] < n_samples:
        X = np.concatenate([X, np.matmul(P, X)], axis=0)   # (t, n, m) or (t, n, 1)
        P = P @ P
    return X[:n_samples, :, 0] if x0.ndim == 1 else X[:n_samples]


def quadratic_integrals(A: np.ndarray, M: np.ndarray, h: float) -> np.ndarray:
    """``Md = int_0^h expm(A' s) M expm(A s) ds`` (Van Loan 1978), so that
    ``int_0^h x(t)' M x(t) dt = x(0)' Md x(0)`` exactly."""
    n = A.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -A.T
    big[:n, n:] = M
    big[n:, n:] = A
    E = expm(big * h)
    Md = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Md + Md.T)


def final_value(A: np.ndarray, x0: np.ndarray, C: np.ndarray, tol: float) -> np.ndarray | None:
    """``lim y(t)`` of ``y = C expm(A t) x0`` when every other mode decays.

    The limit is ``C P0 x0`` with ``P0`` the spectral projector on the
    generalised null space of ``A`` (the rigid-body modes).  Returns ``None``
    when the output grows without bound there (``C A P0 x0 != 0``); the
    caller decides what an unstable non-rigid mode means.
    """
    eig = np.linalg.eigvals(A)
    m = min(int(np.sum(np.abs(eig) < tol)), rigid_modes(A))   # tiny AND an exact zero by structure
    if m == 0:
        return np.zeros(C.shape[0])
    N = np.linalg.matrix_power(A, m)
    if not np.all(np.isfinite(N)):   # a model of absurd scale: no limit to speak of
        return None
    # m is the structural count, so the rank threshold is the one that counted it: a
    # generous one would take a slow genuine mode of a stiff loop for a rigid one.
    rcond = RIGID_RANK_TOL
    V = null_space(N, rcond=rcond)
    W = null_space(N.T, rcond=rcond)
    if V.shape[1] != m or W.shape[1] != m:
        return None
    P0 = V @ np.linalg.solve(W.T @ V, W.T)
    drift = C @ A @ P0 @ x0
    scale = max(1.0, float(np.abs(C @ x0).max()), float(np.abs(x0).max()))
    if np.abs(drift).max() > 1e-9 * scale:
        return None
    return C @ P0 @ x0


def settling_time(t: np.ndarray, y: np.ndarray, y_final: float, band: float = 0.02) -> float:
    """Last time ``|y - y_final|`` leaves ``band`` times its peak (linear interpolation).

    Returns 0 for a response that never leaves the band and ``inf`` for one
    still outside it at the end of ``t``.
    """
    err = np.abs(np.asarray(y) - y_final)
    peak = err.max()
    if not peak > 0:
        return 0.0
    limit = band * peak
    outside = np.nonzero(err > limit)[0]
    last = outside[-1]
    if last == len(t) - 1:
        return float("inf")
    e0, e1 = err[last], err[last + 1]
    frac = (e0 - limit) / (e0 - e1) if e0 != e1 else 0.0
    return float(t[last] + frac * (t[last + 1] - t[last]))


def envelope_settling_time(A: np.ndarray, x0: np.ndarray, c: np.ndarray, y_final: float, band: float,
                           t: np.ndarray, y: np.ndarray, tol: float) -> float:
    """Settling time of ``y = c' expm(A t) x0`` on a grid too coarse for its fastest mode.

    The error is ``y(t) - y_final = sum_i a_i exp(s_i t)`` over the non-rigid
    modes, so ``E(t) = sum_i |a_i| exp(Re s_i t)`` bounds it at every time,
    between samples too, where an undersampled oscillation hides from the
    samples.  The band is ``band`` times the sampled peak of the error (as
    :func:`settling_time`).  Returns the first sample time after which ``E``
    stays in the band: right to the sample step with respect to the envelope,
    which is the exact envelope of one dominant mode or pair and otherwise
    errs late, never early.  Falls back to :func:`settling_time` when ``A``
    has no reliable eigenvector basis.
    """
    sampled = settling_time(t, y, y_final, band)
    err = np.abs(np.asarray(y) - y_final)
    peak = err.max()
    if not peak > 0:
        return 0.0
    s, V = np.linalg.eig(A)
    if not np.linalg.cond(V) < 1e8:    # (nearly) defective: the modal amplitudes mean nothing
        return sampled
    amplitude = np.abs((c @ V) * np.linalg.solve(V, x0))
    moving = np.ones(len(s), dtype=bool)
    moving[np.argsort(np.abs(s))[:min(int(np.sum(np.abs(s) < tol)), rigid_modes(A))]] = False
    beta, sigma = amplitude[moving], s.real[moving]
    if np.any((sigma >= 0) & (beta > 1e-12 * beta.max(initial=0.0))):
        return float("inf")
    E = (beta[None, :] * np.exp(sigma[None, :] * np.asarray(t)[:, None])).sum(axis=1)
    inside = E <= band * peak
    if not inside[-1]:
        return float("inf")
    # E only decreases, so every sample after the first one inside stays inside.
    return float(max(sampled, t[int(np.argmax(inside))]))
