"""Closed-loop spectra of many plants at once (sweeps over mu and k).

The characteristic polynomial of each ``A(mu, k) - BK`` is exact and cheap over a
grid (:class:`CharPolyGrid`).  For 4 states (the engine-car model) its coefficients
come from traces of powers (Newton's identities) and its roots from Ferrari's closed
form, polished by Newton steps: all vectorised over the grid, with no per-point LAPACK
call.  Up to 12 units, the roots are tracked along each grid line from exact
eigenvalues every few points (:func:`tracked_roots`: Newton on all roots at once,
every root verified by inclusion disks, numpy's eigvals wherever that fails).  Larger
trains use numpy's batched ``eigvals``.  All are checked against
``numpy.linalg.eigvals`` in tests and in ``bench/sweep.py`` / ``bench/trains.py``.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial.chebyshev import chebvander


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

    ``A(mu, k) = A0 + mu A_mu + k A_k``, so each coefficient of ``det(sI - A + BK)``
    is a polynomial in mu of degree <= rank(A_mu) and in k of degree <= rank(A_k)
    (a rank-r update changes a determinant by an r x r one).  It is interpolated
    exactly on a Chebyshev grid of that size in the box (in coordinates scaled to
    [-1, 1], in the Chebyshev basis, where interpolation is perfectly conditioned)
    and then evaluated anywhere -- over a tensor grid by two matrix products.
    """

    def __init__(self, plant, K: np.ndarray, mu_range: tuple[float, float], k_range: tuple[float, float]):
        n = plant.n_states
        self.n = n
        self.mu_range, self.k_range = mu_range, k_range
        _, A_mu, A_k = plant.affine_split()
        self.degrees = (int(np.linalg.matrix_rank(A_mu)), int(np.linalg.matrix_rank(A_k)))
        nodes = [np.cos(np.pi * (np.arange(d + 1) + 0.5) / (d + 1)) for d in self.degrees]   # in (-1, 1)
        M, Kk = np.meshgrid(self._unscale(nodes[0], mu_range), self._unscale(nodes[1], k_range), indexing="ij")
        coeffs = _poly(plant.A_at(M, Kk) - (plant.B @ K)[None, None])        # (d_mu+1, d_k+1, n)
        Vm, Vk = (np.linalg.inv(chebvander(t, d)) for t, d in zip(nodes, self.degrees))
        # coeffs[i, j, c] = sum_ab T_a(t_i) G[a, b, c] T_b(t_j)  ->  G = Vm^-1 coeffs Vk^-T
        self.G = np.einsum("ai,ijc,bj->abc", Vm, coeffs, Vk)

    @staticmethod
    def _scale(x, rng):
        lo, hi = rng
        return (2 * np.asarray(x, dtype=float) - (lo + hi)) / (hi - lo) if hi > lo else np.zeros_like(x, dtype=float)

    @staticmethod
    def _unscale(t, rng):
        lo, hi = rng
        return 0.5 * (lo + hi) + 0.5 * (hi - lo) * t

    def _bases(self, mus, ks):
        return (chebvander(self._scale(mus, self.mu_range), self.degrees[0]),
                chebvander(self._scale(ks, self.k_range), self.degrees[1]))

    def on_grid(self, mus, ks) -> np.ndarray:
        """Coefficients (len(mus), len(ks), n) on the tensor grid."""
        Vm, Vk = self._bases(mus, ks)
        return np.einsum("ia,abc,jb->ijc", Vm, self.G, Vk, optimize=True)

    def at(self, mus, ks) -> np.ndarray:
        """Coefficients (len, n) at scattered points."""
        Vm, Vk = self._bases(mus, ks)
        return np.einsum("ia,abc,ib->ic", Vm, self.G, Vk, optimize=True)


SEED_EVERY = 32          # exact eigenvalues at every 32nd point of a line; Newton along the line between
ROOT_RADIUS = 1e-9       # accepted inclusion radius of a root, relative to the point's largest root
MAX_NEWTON = 6           # Newton steps per point at most (mostly 1: the extrapolation is that close)
EXTRAPOLATION_ORDER = 4  # cubic along the line: 4e-11 of the largest root on a 10-unit train's grid
GIVE_UP = 0.25           # a step that needs the fallback at more points than this ends the tracking


def tracked_roots(coeffs: np.ndarray, along: np.ndarray, exact, settled=None) -> tuple[np.ndarray, int]:
    """All roots of monic polynomials given on lines of points, tracked along each line.

    ``coeffs`` (P, L, n) are the coefficients (without the leading 1) at L points of each of P
    lines, ``along`` (L,) the parameter along the lines, ``exact(i, j)`` the matrix
    eigenvalues (len(i), n) at points ``(i, j)`` (numpy's eigvals).  Every ``SEED_EVERY``-th
    point takes ``exact``; from there Newton's method runs on all n roots at once, from their
    Lagrange extrapolation along the line.  Every root it returns is verified: the disk of
    radius ``n |p(z)/p'(z)|`` around an iterate z holds a root of p (Horner's rounding bound
    added to |p|), and when the n disks of a point are disjoint, every root is inside its own
    disk.  ``settled(z, radius)`` (P,) says whether the radii are small enough: by default each
    within ``ROOT_RADIUS`` of the point's largest root; the sweep asks instead that no modal
    metric can move within the disks (:func:`locodesign.sweep.metrics_settled`), since the fast
    roots of a stiff train are the least accurate and decide nothing.  Points that fail (a
    double root, a pair leaving the real axis) take ``exact`` -- matched to the tracked order,
    so that tracking goes on.  The seeds also check the polynomials themselves: their exact
    eigenvalues must pass the same test, or every point takes ``exact``.

    Returns ``(roots (P, L, n), points that took exact)``.
    """
    P, L, n = coeffs.shape
    if settled is None:
        settled = _within_spectral_radius
    roots = np.empty((P, L, n), dtype=complex)
    monic = np.concatenate([np.ones((P, L, 1)), coeffs], axis=-1)
    seeds = np.arange(0, L, SEED_EVERY)
    checked = np.union1d(seeds, [L - 1])         # the seeds and the line's far end test the polynomials
    roots[:, checked] = exact(np.repeat(np.arange(P), len(checked)), np.tile(checked, P)).reshape(P, -1, n)
    if not _newton_verified(monic[:, checked], roots[:, checked], 0, settled)[1].all():
        # the interpolated polynomials do not fit the matrices: no tracking, eigvals everywhere
        rest = np.setdiff1d(np.arange(L), checked)
        roots[:, rest] = exact(np.repeat(np.arange(P), len(rest)), np.tile(rest, P)).reshape(P, len(rest), n)
        return roots, P * L
    end = roots[:, L - 1].copy()
    fallback = P * len(checked)
    for step in range(1, SEED_EVERY):
        cols = seeds + step
        cols = cols[cols < L]
        if len(cols) == 0:
            break
        guess = _extrapolate(roots, along, cols, min(step, EXTRAPOLATION_ORDER))
        z, ok = _newton_verified(monic[:, cols], guess, MAX_NEWTON, settled)
        if not ok.all():
            i, j = np.nonzero(~ok)
            if len(i) > GIVE_UP * ok.size:   # not a polynomial family Newton can follow: stop tracking
                rest = np.flatnonzero(np.arange(L) % SEED_EVERY >= step)
                roots[:, rest] = exact(np.repeat(np.arange(P), len(rest)),
                                       np.tile(rest, P)).reshape(P, len(rest), n)
                return roots, fallback + P * len(rest)
            z[i, j] = _matched(exact(i, cols[j]), guess[i, j])
            fallback += len(i)
        roots[:, cols] = z
    roots[:, L - 1] = end                        # exact there already
    return roots, fallback


def _extrapolate(roots, along, cols, order):
    """Lagrange extrapolation of each root from the ``order`` points before ``cols`` on its line."""
    past = [cols - d for d in range(1, order + 1)]
    guess = np.zeros(roots.shape[:1] + (len(cols),) + roots.shape[2:], dtype=complex)
    for a, ca in enumerate(past):
        w = np.ones(len(cols))
        for b, cb in enumerate(past):
            if a != b:
                w = w * (along[cols] - along[cb]) / (along[ca] - along[cb])
        guess += w[None, :, None] * roots[:, ca]
    return guess


def _within_spectral_radius(z, radius):
    return np.all(radius <= ROOT_RADIUS * np.abs(z).max(axis=-1, keepdims=True), axis=-1)


def _newton_verified(monic, z, iterations: int, settled):
    """``(z, ok)``: z after Newton steps -- at each point until its inclusion radii are small
    enough, at most ``iterations`` (0: z as given, only checked) -- and whether every point's
    roots are inside disjoint inclusion disks (see :func:`tracked_roots`)."""
    shape, n = z.shape[:-1], z.shape[-1]
    monic, z = monic.reshape(-1, n + 1), z.reshape(-1, n).copy()
    radius = np.empty(z.shape)
    todo = slice(None)
    if iterations:   # the first step from the extrapolation: its radius would not settle anything
        z = z - _newton_step(monic, z, bound=False)[1]
        iterations -= 1
    for _ in range(max(iterations, 1)):
        zt, step, rad = _newton_step(monic[todo], z[todo])
        if iterations:
            zt = zt - step
            rad = rad + np.abs(step)             # the step moved z inside its disk
        small = settled(zt, rad)
        z[todo], radius[todo] = zt, rad
        todo = np.arange(len(z))[todo][~small]   # only the points that need another step
        if len(todo) == 0:
            break
    worst = radius.max(axis=-1)
    ok = np.isfinite(worst) & settled(z, radius)
    ok &= _disjoint(z, worst)
    return z.reshape(shape + (n,)), ok.reshape(shape)


def _disjoint(z, radius):
    """Whether the disks of radius ``radius`` (P,) around each point's n iterates (P, n) are
    pairwise disjoint.  Sorted by real part, only pairs less than 2 radius apart in real part can
    meet, and if no pair k places apart in the order is, no pair further apart is either: the
    loop ends after a couple of offsets, instead of measuring all n (n - 1) / 2 pairs."""
    order = np.argsort(z.real, axis=-1)
    re, im = np.take_along_axis(z.real, order, -1), np.take_along_axis(z.imag, order, -1)
    reach = 2 * radius[:, None]
    ok = np.ones(len(z), dtype=bool)
    for k in range(1, z.shape[-1]):
        dre = re[:, k:] - re[:, :-k]
        near = dre <= reach
        if not near.any():
            break
        dim = im[:, k:] - im[:, :-k]
        ok &= ~(near & (dre * dre + dim * dim <= reach * reach)).any(axis=-1)
    return ok


def _newton_step(monic, z, bound: bool = True):
    """``(z, p(z)/p'(z), n (|p(z)| + rounding bound of p(z)) / |p'(z)|)`` for points (P, n)
    (the radius None without ``bound``).

    The bound is Horner's running error bound (Higham, *Accuracy and Stability of Numerical
    Algorithms*, 2002, section 5.1), ``u (2 mu - |p|)`` with ``mu = |z| mu + |y|`` over the
    partial values y, times 2 sqrt 2 for complex arithmetic: about n times sharper than the a
    priori ``gamma_2n sum |c_k| |z|^k``, which would give up tracking on 10-unit trains."""
    n = z.shape[-1]
    c = monic[:, None, :]                        # broadcast over the n roots of a point
    p, dp = np.ones_like(z), np.zeros_like(z)
    if not bound:
        for a in range(1, n + 1):
            dp = dp * z + p
            p = p * z + c[..., a]
        with np.errstate(divide="ignore", invalid="ignore"):
            return z, p / dp, None
    az = np.abs(z)
    mu = np.full(z.shape, 0.5)
    for a in range(1, n + 1):
        dp = dp * z + p
        p = p * z + c[..., a]
        mu = mu * az + np.abs(p)
    rounding = 2 * np.sqrt(2) * np.finfo(float).eps * (2 * mu - np.abs(p))
    with np.errstate(divide="ignore", invalid="ignore"):
        return z, p / dp, n * (np.abs(p) + rounding) / np.abs(dp)


def _matched(exact_roots, guess):
    """Each point's exact roots in the order of its tracked guess (an optimal assignment)."""
    out = np.empty_like(exact_roots)
    for i, (e, g) in enumerate(zip(exact_roots, guess)):
        out[i] = match_poles(g, e)
    return out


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
