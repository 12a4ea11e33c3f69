"""Closed-loop spectra of many plants at once (sweeps over mu and k).

For 4 states (the engine-car model) the characteristic polynomial of each
``A(mu, k) - BK`` comes from traces of its powers (Newton's identities) and
its roots from Ferrari's closed form, polished by two Newton steps on the
polynomial: all vectorised over the grid, with no per-point LAPACK call.
Other sizes use numpy's batched ``eigvals``.  Both are checked against
``numpy.linalg.eigvals`` in tests and in ``bench/sweep.py``.
"""

from __future__ import annotations

import numpy as np


def char_poly4(M: np.ndarray) -> np.ndarray:
    """Coefficients ``[c1, c2, c3, c4]`` of ``s^4 + c1 s^3 + c2 s^2 + c3 s + c4`` for a stack (..., 4, 4)."""
    M2 = M @ M
    t1 = np.trace(M, axis1=-2, axis2=-1)
    t2 = np.trace(M2, axis1=-2, axis2=-1)
    t3 = np.einsum("...ij,...ji->...", M2, M)
    t4 = np.einsum("...ij,...ji->...", M2, M2)
    # Newton's identities: e1 = t1, 2 e2 = e1 t1 - t2, 3 e3 = e2 t1 - e1 t2 + t3, 4 e4 = e3 t1 - e2 t2 + e1 t3 - t4
    e1 = t1
    e2 = (e1 * t1 - t2) / 2
    e3 = (e2 * t1 - e1 * t2 + t3) / 3
    e4 = (e3 * t1 - e2 * t2 + e1 * t3 - t4) / 4
    return np.stack([-e1, e2, -e3, e4], axis=-1)


def _quadratic(b, c):
    """Roots of ``t^2 + b t + c`` (real b, c), complex, stable for real roots."""
    disc = b * b - 4 * c
    sq = np.sqrt(np.abs(disc))
    real = disc >= 0
    # Real roots: q = -(b + sign(b) sqrt(disc)) / 2, roots q and c / q (no cancellation).
    qr = -0.5 * (b + np.where(b >= 0, sq, -sq))
    safe = np.where(qr == 0, 1.0, qr)
    r1 = np.where(real, qr, -0.5 * b) + 1j * np.where(real, 0.0, 0.5 * sq)
    r2 = np.where(real, np.where(qr == 0, 0.0, c / safe), -0.5 * b) + 1j * np.where(real, 0.0, -0.5 * sq)
    return r1, r2


def quartic_roots(c: np.ndarray, polish: int = 1) -> np.ndarray:
    """Roots of monic quartics ``s^4 + c1 s^3 + c2 s^2 + c3 s + c4`` with real coefficients, (..., 4).

    Ferrari: depress, take the non-negative real root m of the resolvent cubic
    (it exists: the cubic is -q^2 <= 0 at 0 and grows without bound), split into
    two real quadratics, solve them stably; all in real arithmetic.  Then
    ``polish`` Newton steps on the quartic itself.
    """
    c1, c2, c3, c4 = (c[..., i] for i in range(4))
    a = c1 / 4
    p = c2 - 6 * a**2
    q = c3 - 2 * c2 * a + 8 * a**3
    r = c4 - c3 * a + c2 * a**2 - 3 * a**4
    # Resolvent m^3 + p m^2 + (p^2/4 - r) m - q^2/8 = 0: its largest real root is >= 0.
    a2, a1, a0 = p, p * p / 4 - r, -q * q / 8
    P = a1 - a2 * a2 / 3
    Qc = 2 * a2**3 / 27 - a2 * a1 / 3 + a0
    delta = (Qc / 2) ** 2 + (P / 3) ** 3
    sd = np.sqrt(np.maximum(delta, 0.0))
    y_one = np.cbrt(-Qc / 2 + sd) + np.cbrt(-Qc / 2 - sd)
    Pn = np.minimum(P, -1e-300)
    with np.errstate(over="ignore", invalid="ignore"):   # only used where delta <= 0, where it is finite
        arg = np.clip((3 * Qc / (2 * Pn)) * np.sqrt(-3 / Pn), -1.0, 1.0)
    y_three = 2 * np.sqrt(-Pn / 3) * np.cos(np.arccos(arg) / 3)
    m = np.where(delta > 0, y_one, y_three) - a2 / 3
    f = ((m + a2) * m + a1) * m + a0          # one Newton step on the cubic
    df = (3 * m + 2 * a2) * m + a1
    m = np.where(np.abs(df) > 0, m - f / np.where(df == 0, 1, df), m)
    m = np.maximum(m, 0.0)
    s = np.sqrt(2 * m)
    biquad = s <= 1e-12 * np.maximum(1.0, np.sqrt(np.abs(p)))
    s_safe = np.where(biquad, 1.0, s)
    h = q / (2 * s_safe)
    r1, r2 = _quadratic(-s, m + p / 2 + h)
    r3, r4 = _quadratic(s, m + p / 2 - h)
    roots = np.stack([r1, r2, r3, r4], axis=-1)
    if np.any(biquad):
        # q = 0: t^2 = u with u the roots of u^2 + p u + r
        u1, u2 = _quadratic(p, r)
        bq = np.stack([np.sqrt(u1), -np.sqrt(u1), np.sqrt(u2), -np.sqrt(u2)], axis=-1)
        roots = np.where(biquad[..., None], bq, roots)
    roots = roots - a[..., None]
    cc = c[..., None, :]
    for _ in range(polish):
        z = roots
        f = (((z + cc[..., 0]) * z + cc[..., 1]) * z + cc[..., 2]) * z + cc[..., 3]
        df = ((4 * z + 3 * cc[..., 0]) * z + 2 * cc[..., 1]) * z + cc[..., 2]
        ok = np.abs(df) > 0
        step = f / np.where(ok, df, 1)
        # A step larger than a tenth of the root is a sign of a (near) double root: keep the closed form.
        roots = np.where(ok & (np.abs(step) < 0.1 * (np.abs(z) + 1e-12)), z - step, z)
    return roots


class CharPolyGrid:
    """The characteristic polynomial of ``A(mu, k) - BK`` as an exact polynomial in (mu, k).

    Every entry of ``A(mu, k)`` is affine in mu and in k, so each coefficient
    of ``det(sI - A + BK)`` is a polynomial of degree <= n in each of them.  It
    is interpolated exactly on an (n+1) x (n+1) Chebyshev grid of the box (in
    coordinates scaled to [-1, 1], where the interpolation is well conditioned)
    and then evaluated anywhere -- over a tensor grid by two matrix products.
    """

    def __init__(self, plant, K: np.ndarray, mu_range: tuple[float, float], k_range: tuple[float, float]):
        n = plant.n_states
        self.n = n
        self.mu_range, self.k_range = mu_range, k_range
        nodes = np.cos(np.pi * (np.arange(n + 1) + 0.5) / (n + 1))     # Chebyshev nodes in (-1, 1)
        mu = self._unscale(nodes, mu_range)
        k = self._unscale(nodes, k_range)
        M, Kk = np.meshgrid(mu, k, indexing="ij")
        A = plant.A_at(M, Kk) - (plant.B @ K)[None, None]
        coeffs = _poly(A)                                                   # (n+1, n+1, n)
        V = np.vander(nodes, n + 1, increasing=True)                        # V[i, a] = node_i^a
        Vi = np.linalg.inv(V)
        # coeffs[i, j, c] = sum_ab V[i, a] G[a, b, c] V[j, b]  ->  G = Vi coeffs Vi'
        self.G = np.einsum("ai,ijc,bj->abc", Vi, coeffs, Vi)

    @staticmethod
    def _scale(x, rng):
        lo, hi = rng
        return (2 * np.asarray(x, dtype=float) - (lo + hi)) / (hi - lo) if hi > lo else np.zeros_like(x, dtype=float)

    @staticmethod
    def _unscale(t, rng):
        lo, hi = rng
        return 0.5 * (lo + hi) + 0.5 * (hi - lo) * t

    def on_grid(self, mus, ks) -> np.ndarray:
        """Coefficients (len(mus), len(ks), n) on the tensor grid."""
        Vm = np.vander(self._scale(mus, self.mu_range), self.n + 1, increasing=True)
        Vk = np.vander(self._scale(ks, self.k_range), self.n + 1, increasing=True)
        return np.einsum("ia,abc,jb->ijc", Vm, self.G, Vk, optimize=True)

    def at(self, mus, ks) -> np.ndarray:
        """Coefficients (len, n) at scattered points."""
        Vm = np.vander(self._scale(mus, self.mu_range), self.n + 1, increasing=True)
        Vk = np.vander(self._scale(ks, self.k_range), self.n + 1, increasing=True)
        return np.einsum("ia,abc,ib->ic", Vm, self.G, Vk, optimize=True)


def _poly(A: np.ndarray) -> np.ndarray:
    """Characteristic coefficients (without the leading 1) of a stack of small matrices."""
    if A.shape[-1] == 4:
        return char_poly4(A)
    eig = np.linalg.eigvals(A)
    flat = eig.reshape(-1, eig.shape[-1])
    return np.real(np.array([np.poly(e)[1:] for e in flat])).reshape(A.shape[:-2] + (A.shape[-1],))


def match_poles(requested, achieved) -> np.ndarray:
    """``achieved`` reordered to pair with ``requested`` at least total distance (an optimal
    assignment, so a near-repeated pair cannot be matched twice as a greedy match can)."""
    from scipy.optimize import linear_sum_assignment

    requested = np.asarray(requested, dtype=complex)
    achieved = np.asarray(achieved, dtype=complex)
    _, order = linear_sum_assignment(np.abs(requested[:, None] - achieved[None, :]))
    return achieved[order]


def relative_pole_error(requested, achieved) -> float:
    """``max |p - a| / |p|`` over the matched pairs; absolute for a pole at 0 (or within roundoff of
    it, below 1e-9 of the largest pole: a computed rigid-body mode is 1e-17, not 0)."""
    requested = np.asarray(requested, dtype=complex)
    matched = match_poles(requested, achieved)
    floor = 1e-9 * max(1.0, float(np.abs(requested).max(initial=0.0)))
    scale = np.where(np.abs(requested) <= floor, 1.0, np.abs(requested))
    return float(np.max(np.abs(matched - requested) / scale))
