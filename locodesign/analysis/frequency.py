"""Frequency responses, stability margins and root loci, in numpy.

``G(jw) = C (jw I - A)^-1 B`` is solved for all frequencies in one batched
``numpy.linalg.solve``.  Margins are those of the loop broken at the plant
input, ``L(s) = K (sI - A)^-1 B`` with the sign of ``u = -K x`` (negative
feedback).  Every crossing on the whole axis ``0 < w < inf`` comes from an
eigenvalue problem -- gain crossovers from a Hamiltonian matrix, phase
crossovers from the zeros of ``L(s) - L(-s)`` -- and is polished on ``L``
itself, so the margins depend on no frequency grid (:func:`loop_margins`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg


def frequency_response(A, B, C, omega) -> np.ndarray:
    """``C (j w I - A)^-1 B`` for each ``w`` in ``omega``: shape ``(len(omega), p, m)``.

    By python-control's evaluation (SLICOT's TB05AD when slycot is there: one Hessenberg
    reduction, then O(n^2) per frequency; a dense solve per frequency took 4 s for a
    200-state train on 800 frequencies, this 0.2 s).
    """
    import control

    A, B, C = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, B, C))
    omega = np.asarray(omega, dtype=float)
    system = control.StateSpace(A, B, C, np.zeros((C.shape[0], B.shape[1])), remove_useless_states=False)
    return np.moveaxis(np.asarray(system(1j * omega, squeeze=False), dtype=complex), -1, 0)


def default_omega(A, n: int = 800) -> np.ndarray:
    """Log grid two decades either side of the plant's nonzero mode frequencies (for Bode plots).

    The margins do not use it: :func:`loop_margins` needs no grid.
    """
    w = np.abs(np.linalg.eigvals(A))
    w = w[w > 1e-9]
    lo, hi = (w.min(), w.max()) if len(w) else (1.0, 1.0)
    return np.logspace(np.log10(lo) - 2, np.log10(hi) + 2, n)


@dataclass(frozen=True)
class Margins:
    """Gain margin (absolute and dB), phase margin (deg) and their frequencies (rad/s).

    ``inf`` where the loop never crosses (with a ``nan`` frequency); ``nan``
    everywhere where there is no loop (K = 0) or it has several inputs.

    Attributes
    ----------
    gain_margin : float
        The factor on ``L`` (above or below 1) nearest to 1, in the sense of
        ``|log|``, that puts the loop on the stability boundary at a phase
        crossover; 0 for a loop that starts at -180 deg with infinite gain
        (a double integrator, the train without friction).
    gain_margin_db : float
        ``20 log10(gain_margin)``.
    phase_margin_deg : float
        ``angle(L) + 180`` wrapped to (-180, 180], smallest in magnitude over
        the gain crossovers.
    phase_crossover : float
        Frequency of the gain margin, rad/s (0 for a crossing at DC).
    gain_crossover : float
        Frequency of the phase margin, rad/s.
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover: float
    gain_crossover: float


CROSSING_TOL = 1e-9          # an accepted crossing: ||L| - 1| resp. |Im L| / |L| at most this
AXIS_RTOL = 1e-4             # eigenvalues with |Re s| <= this |s| are candidates on the imaginary axis
DC_RESIDUE_RTOL = 1e-9       # |K N^j P0 B| <= this |K| |B| |A|_1^j: no pole of L at s = 0 of order j + 1
EVEN_LOOP_RTOL = 1e-10       # |L(s0) - L(-s0)| <= this (|L(s0)| + |L(-s0)|): L is even, real on the whole axis
_BRACKETS = 10.0 ** np.arange(-12.0, -2.0)   # relative half-widths tried around a candidate: 1e-12 ... 1e-3


def loop_margins(A, B, K, omega=None) -> Margins:
    """Gain and phase margins of ``L(s) = K (sI - A)^-1 B``, the loop broken at the plant input.

    Every gain crossover (``|L(jw)| = 1``) and phase crossover (``L(jw)``
    real) on the whole axis ``0 <= w < inf`` is found from eigenvalues, then
    polished on ``L`` itself; no frequency grid is involved.

    Parameters
    ----------
    A : array_like, (n, n)
        The open-loop plant (1/s); it may be singular (rigid-body modes:
        ``L`` then has a pole at ``s = 0``).
    B : array_like, (n, m)
        Its inputs.  Margins are computed for one input (``m = 1``); with
        several inputs every field of the result is ``nan``.
    K : array_like, (m, n) or None
        The state feedback, ``u = -K x``.  ``None`` or all zeros (no loop)
        gives ``nan`` margins.
    omega : array_like, optional
        Ignored, kept for backward compatibility (it used to be the search
        grid); passing it raises a ``DeprecationWarning``.

    Returns
    -------
    Margins
        The gain margin is the factor (above or below 1) nearest to 1 in
        ``|log|`` that puts the loop on the stability boundary at a phase
        crossover where ``L`` is real and negative; the phase margin is the
        smallest in magnitude over the gain crossovers.  Ties go to the
        lowest frequency.

    Raises
    ------
    ValueError
        If the shapes disagree or a matrix has non-finite entries.

    Notes
    -----
    With ``b = a B`` and ``k = K / a`` (``a = sqrt(|K| / |B|)`` balances the
    two, ``L = k (sI - A)^-1 b`` is unchanged):

    * gain crossovers are the ``w > 0`` with ``jw`` an eigenvalue of the
      Hamiltonian ``[[A, b b'], [-k' k, -A']]``, which for a strictly proper
      SISO loop holds exactly where ``|L(jw)| = 1`` (Boyd, Balakrishnan and
      Kabamba 1989; Bruinsma and Steinbuch 1990);
    * phase crossovers are the imaginary-axis zeros of
      ``L(s) - L(-s) = [k, k] (sI - diag(A, -A))^-1 [b; b]`` (for real ``L``,
      ``L(-jw)`` is the conjugate of ``L(jw)``), the finite generalised
      eigenvalues of its Rosenbrock pencil
      ``([[diag(A, -A), [b; b]], [[k, k], 0]], diag(I, 0))``.

    Eigenvalues with ``|Re s| <= AXIS_RTOL |s|`` are candidates.  Each is
    polished by bisection on the exact function (``log |L(jw)|``, resp.
    ``Im L / |L|``), evaluated through the complex Schur form of ``A``, in the
    smallest bracket of relative half-width 1e-12 ... 1e-3 around it where
    the function changes sign, and kept only if it is a crossing to
    ``CROSSING_TOL``.  So spurious eigenvalues (modes that ``K`` does not
    see or ``B`` does not move, poles of ``L`` on the axis) are dropped, and
    a tangency without a sign change is not a crossing.

    A phase crossover where ``L`` is real and *positive* gives no gain
    margin (the factor would be negative), as in python-control's
    ``stability_margins``.

    DC: ``L(0)`` is real.  A finite negative ``L(0)`` is a phase crossover at
    ``w = 0`` with factor ``1 / |L(0)|`` (python-control counts it too).  The
    eigenvalues of ``A`` below :func:`locodesign.modal.rigid_tolerance` are
    the rigid-body modes; in the Schur form reordered to put them first,
    the Laurent coefficients of ``L`` at 0 (``K N^j P0 B``, ``P0`` the
    projector on those modes, ``N = A P0``) tell whether ``L`` has a pole
    there, of which order and sign (a coefficient counts when it exceeds
    ``DC_RESIDUE_RTOL |K| |B| |A|_1^j``).  A simple pole (the rigid-body mode
    seen through a position gain, with friction) starts at +-90 deg: no
    crossing.  A double pole with ``L(jw) -> -inf`` (position feedback on
    the train without friction) starts at -180 deg with infinite gain: a
    crossing at ``w = 0`` with factor 0 (``-inf`` dB, the limit of
    ``1 / |L(jw)|``), which is the gain margin only when there is no other
    phase crossover.  python-control evaluates its transfer function at
    ``s = 0`` instead, which gives ``inf`` (no crossing) or, through a
    roundoff-sized denominator, a gain margin of about 1e-16 at ``w = 0``.

    Poles of ``L`` on the imaginary axis away from 0 (undamped modes: no
    friction and no coupler damping) are not crossings: ``L`` is not finite
    there.  An even loop (``L(s) = L(-s)``, so ``L(jw)`` is real at every
    ``w``: position-only feedback on an undamped train) has no isolated
    phase crossover away from DC; python-control reports none at all.

    Cost: one ``2n``-square eigenvalue problem (the Hamiltonian), one
    ``(2n + 1)``-square QZ (the pencil) and one real Schur form of ``A``, all
    ``O(n^3)`` and no polynomial; polishing is ``O(n^2)`` per frequency,
    vectorised over the candidates (about 40 bisection steps).  Measured on
    the project's 2-core machine with one BLAS thread: about 1 ms for the
    paper plant (4 states), 0.07 s for a 50-unit train (100 states), 0.4 s
    for a 100-unit train (200 states), of which the 400 x 400 eigenvalues
    and the 401 x 401 QZ take most (multithreaded BLAS competing with other
    jobs on the same two cores made it several times slower).

    References
    ----------
    S. Boyd, V. Balakrishnan and P. Kabamba, "A bisection method for
    computing the H-infinity norm of a transfer matrix and related
    problems", Math. Control Signals Systems 2 (1989) 207-219.
    N. A. Bruinsma and M. Steinbuch, "A fast algorithm to compute the
    H-infinity-norm of a transfer function matrix", Systems & Control
    Letters 14 (1990) 287-293.

    Examples
    --------
    The paper's speed loop ``F = -30.5 v1``; python-control's
    ``stability_margins`` gives the same (no phase crossover, PM 92.04 deg):

    >>> from locodesign import Plant
    >>> p = Plant.paper()
    >>> m = loop_margins(p.A, p.B, 30.5 * p.C)
    >>> m.gain_margin, round(m.phase_margin_deg, 2), round(m.gain_crossover, 4)
    (inf, 92.04, 0.794)
    """
    if omega is not None:
        warnings.warn("loop_margins ignores omega: crossings are found on the whole frequency axis",
                      DeprecationWarning, stacklevel=2)
    nan = float("nan")
    no_loop = Margins(gain_margin=nan, gain_margin_db=nan, phase_margin_deg=nan, phase_crossover=nan,
                      gain_crossover=nan)
    if K is None:
        return no_loop
    A, B, K = _checked(A, B, K)
    if B.shape[1] != 1 or not np.any(K) or not np.any(B):
        return no_loop
    loop = _Loop(A, B, K)

    pm, wg = float("inf"), nan
    for w, L in zip(*loop.gain_crossovers()):
        m = float(np.degrees(_wrap(np.angle(L) + np.pi))) + 0.0   # no -0.0
        if abs(m) < abs(pm):
            pm, wg = m, float(w)
    gm, wp, distance = float("inf"), nan, None
    with np.errstate(divide="ignore"):
        for w, L in zip(*loop.phase_crossovers()):
            g = 1.0 / abs(L)   # 0 for the pole of a double integrator at DC
            if distance is None or abs(np.log(g)) < distance:
                gm, wp, distance = float(g), float(w), abs(np.log(g))
        gm_db = float(20 * np.log10(gm))
    return Margins(gain_margin=gm, gain_margin_db=gm_db, phase_margin_deg=pm, phase_crossover=wp, gain_crossover=wg)


def _checked(A, B, K):
    """``A, B, K`` as float arrays, with shapes and values checked."""
    A, B, K = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, B, K))
    n = A.shape[0]
    if A.ndim != 2 or A.shape[1] != n:
        raise ValueError(f"A has shape {A.shape}, expected a square matrix")
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B has {B.shape[0]} rows, expected {n} (the states of A)")
    if K.ndim != 2 or K.shape != (B.shape[1], n):
        raise ValueError(f"K has shape {K.shape}, expected ({B.shape[1]}, {n}) (inputs of B, states of A)")
    for name, M in (("A", A), ("B", B), ("K", K)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} has non-finite entries")
    return A, B, K


class _Loop:
    """``L(s) = k (sI - A)^-1 b`` of one input, with its crossings."""

    def __init__(self, A, B, K):
        from scipy.linalg import rsf2csf, schur
        from scipy.linalg.lapack import ztrsen

        from .modal import rigid_tolerance

        self.A, self.B, self.K = A, B, K
        self.n = len(A)
        scale = np.sqrt(np.linalg.norm(K) / np.linalg.norm(B))
        self.b, self.k = B * scale, K / scale    # the same L, with |b| = |k|
        # Complex Schur form A = Z T Z^H (the real one converted: much faster than complex
        # QR steps), so that L(jw) is one O(n^2) triangular solve per frequency; the
        # eigenvalues at s = 0 (rigid-body modes, |s| < rigid_tolerance) are moved first.
        T, Z = rsf2csf(*schur(A, output="real"))
        at_zero = np.abs(np.diag(T)) < rigid_tolerance(A)
        if np.any(at_zero) and not np.all(at_zero):
            T, Z, _, _, _, _, info = ztrsen(at_zero.astype(np.int32), T, Z, job="N")
            if info != 0:
                raise np.linalg.LinAlgError(f"reordering the Schur form of A failed (ztrsen info {info})")
        self.T, self.rigid = T, int(np.sum(at_zero))
        self.c = (K @ Z)[0]
        self.d = (Z.conj().T @ B)[:, 0]

    def at(self, s) -> np.ndarray:
        """``L(s)`` at each complex ``s`` (``inf``/``nan`` at poles), by back substitution."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        T, n = self.T, self.n
        X = np.empty((n, s.size), dtype=complex)
        shifted = s[None, :] - np.diag(T)[:, None]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for i in range(n - 1, -1, -1):
                X[i] = (self.d[i] + T[i, i + 1:] @ X[i + 1:]) / shifted[i]
            return self.c @ X

    def __call__(self, w) -> np.ndarray:
        """``L(jw)`` at each real ``w``."""
        return self.at(1j * np.asarray(w, dtype=float))

    def gain_crossovers(self):
        """Frequencies where ``|L(jw)| = 1``, ascending, and ``L`` there."""
        A, b, k = self.A, self.b, self.k
        H = np.block([[A, b @ b.T], [-k.T @ k, -A.T]])
        candidates = _on_axis(np.linalg.eigvals(H))

        def log_gain(w):
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.log(np.abs(self(w)))

        w = _polish(log_gain, candidates)
        L = self(w)
        keep = np.abs(np.abs(L) - 1.0) <= CROSSING_TOL
        return w[keep], L[keep]

    def phase_crossovers(self):
        """Frequencies where ``L(jw)`` is real and negative, ascending (0 for DC), and ``L`` there."""
        from scipy.linalg import eig

        dc_w, dc_L = self._dc_crossing()
        if self._is_even():
            return dc_w, dc_L
        A, b, k, n = self.A, self.b, self.k, self.n
        M = np.block([[A, np.zeros((n, n)), b], [np.zeros((n, n)), -A, b], [k, k, np.zeros((1, 1))]])
        N = np.diag(np.r_[np.ones(2 * n), 0.0])
        alpha, beta = eig(M, N, right=False, homogeneous_eigvals=True)
        finite = beta != 0
        candidates = _on_axis(alpha[finite] / beta[finite])

        def sin_phase(w):
            L = self(w)
            with np.errstate(divide="ignore", invalid="ignore"):
                return L.imag / np.abs(L)

        w = _polish(sin_phase, candidates)
        L = self(w)
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(L) & (np.abs(L.imag) <= CROSSING_TOL * np.abs(L)) & (L.real < 0)
        return np.r_[dc_w, w[keep]], np.r_[dc_L, L[keep].real]

    def _is_even(self) -> bool:
        """Whether ``L(s) = L(-s)``: then ``L(jw)`` is real for every ``w`` and the pencil is singular.

        Checked at one point off both axes, scaled to ``A``: an odd rational
        function that is not identically zero vanishes at it only by accident.
        """
        s0 = max(1.0, float(np.linalg.norm(self.A, 1))) * np.exp(1j)
        L = self.at(np.array([s0, -s0]))
        return bool(np.abs(L[0] - L[1]) <= EVEN_LOOP_RTOL * (np.abs(L[0]) + np.abs(L[1])))

    def _dc_crossing(self):
        """The phase crossover at ``w = 0`` if ``L(0+)`` is real and negative: ``([0.0], [L(0)])``, else empty.

        With the rigid-body block ``T11`` leading the Schur form and ``X`` solving
        ``T11 X - X T22 = -T12``, ``L(s) = c1 (sI - T11)^-1 e1 + c2' (sI - T22)^-1 d2``
        (``e1 = d1 - X d2``, ``c2' = c1 X + c2``).  ``T11`` is nilpotent up to
        roundoff, so ``L`` has a pole of order ``j + 1`` at 0 when
        ``c1 T11^j e1 != 0``; without one, ``L(0) = -c2' T22^-1 d2``.
        """
        from scipy.linalg import solve_triangular

        none = (np.zeros(0), np.zeros(0))
        m, T, c, d = self.rigid, self.T, self.c, self.d
        T11, T12, T22 = T[:m, :m], T[:m, m:], T[m:, m:]
        X = np.zeros((m, self.n - m), dtype=complex)
        for i in range(m - 1, -1, -1):   # row i of T11 X - X T22 = -T12, bottom up
            rhs = T12[i] + T11[i, i + 1:] @ X[i + 1:]
            X[i] = solve_triangular(T22 - T11[i, i] * np.eye(self.n - m), rhs, trans="T")
        e1, c2 = d[:m] - X @ d[m:], c[:m] @ X + c[m:]
        order, residue, v = 0, 0.0, e1
        floor = DC_RESIDUE_RTOL * np.linalg.norm(self.K) * np.linalg.norm(self.B)
        for j in range(m):
            r = (c[:m] @ v).real   # real up to roundoff: L is real
            if abs(r) > floor:
                order, residue = j + 1, r
            v = T11 @ v
            floor *= np.linalg.norm(self.A, 1)
        if order:
            # L(jw) ~ residue / (jw)^order: real and negative for an even order of the right sign.
            if order % 2 == 0 and residue * (-1) ** (order // 2) < 0:
                return np.zeros(1), np.array([-np.inf])
            return none
        L0 = -(c2 @ solve_triangular(T22, d[m:])).real if m < self.n else 0.0
        return (np.zeros(1), np.array([L0])) if L0 < 0 else none


def _on_axis(eigenvalues) -> np.ndarray:
    """The ``w > 0`` of eigenvalues ``s`` near ``+jw``, ascending."""
    s = np.asarray(eigenvalues, dtype=complex)
    s = s[np.isfinite(s)]
    near = (s.imag > 0) & (np.abs(s.real) <= AXIS_RTOL * np.abs(s))
    return np.unique(s[near].imag)


def _polish(f, candidates) -> np.ndarray:
    """Roots of ``f`` near the candidates, ascending, by bisection in a small bracket.

    For each candidate ``w0``, the smallest of the brackets ``[w0 (1 - h), w0]``,
    ``[w0, w0 (1 + h)]`` (``h`` in ``_BRACKETS``) on which ``f`` changes sign is
    bisected to roundoff, all candidates at once (``f`` takes an array).  A
    candidate without a sign change in any of them gives no root.
    """
    w0 = np.asarray(candidates, dtype=float)
    if not w0.size:
        return w0
    lo, hi = w0[:, None] * (1 - _BRACKETS), w0[:, None] * (1 + _BRACKETS)
    f0 = f(w0)
    flo, fhi = f(lo.ravel()).reshape(lo.shape), f(hi.ravel()).reshape(hi.shape)
    a, b, fa, roots = [], [], [], [w0[f0 == 0]]
    for side, ends, fends in (("lo", lo, flo), ("hi", hi, fhi)):
        change = np.sign(fends) * np.sign(f0)[:, None] < 0
        first = np.argmax(change, axis=1)
        found = change[np.arange(len(w0)), first]
        ends, fends = ends[found, first[found]], fends[found, first[found]]
        mid = w0[found]
        a.append(ends if side == "lo" else mid)
        b.append(mid if side == "lo" else ends)
        fa.append(fends if side == "lo" else f0[found])
    a, b, sa = np.concatenate(a), np.concatenate(b), np.sign(np.concatenate(fa))
    for _ in range(64):
        if not np.any(b - a > 4 * np.finfo(float).eps * b):
            break
        m = 0.5 * (a + b)
        sm = np.sign(f(m))
        left = sm == sa
        a, b = np.where(left, m, a), np.where(left, b, m)
        roots.append(m[sm == 0])
        a, b = np.where(sm == 0, m, a), np.where(sm == 0, m, b)
    w = np.sort(np.concatenate(roots + [0.5 * (a + b)]))
    # The same crossing reached from two candidates (a double or split eigenvalue).
    return w[np.r_[True, np.diff(w) > 1e-12 * w[1:]]] if w.size else w


def _wrap(angle):
    """Angle wrapped to (-pi, pi]."""
    return -((-np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class RootLocus:
    """Closed-loop poles of ``A - g B C`` along a grid of output gains ``g``, and the loop's zeros
    (where the branches end as ``g`` grows)."""

    gains: np.ndarray
    poles: np.ndarray  # (len(gains), n)
    zeros: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=complex))


def invariant_zeros(A, B, C, D=None) -> np.ndarray:
    """Invariant zeros of a square system: the finite generalized eigenvalues of the Rosenbrock
    pencil ``[[A, B], [C, D]] - s [[I, 0], [0, 0]]``, sorted by real part."""
    A, B, C = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, B, C))
    n, m = B.shape
    D = np.zeros((C.shape[0], m)) if D is None else np.atleast_2d(np.asarray(D, dtype=float))
    pencil = np.block([[A, B], [C, D]])
    identity = np.zeros_like(pencil)
    identity[:n, :n] = np.eye(n)
    alpha, beta = scipy.linalg.eig(pencil, identity, right=False, homogeneous_eigvals=True)
    # Infinite eigenvalues have beta = 0 (to rounding, relative to alpha).
    finite = np.abs(beta) > 1e-9 * np.maximum(np.abs(alpha), 1.0)
    zeros = alpha[finite] / beta[finite]
    return zeros[np.lexsort((zeros.imag, zeros.real))]


def locus_gains(n: int) -> np.ndarray:
    """0 and a log grid of output gains 1e-3..1e3: 600 for up to 40 states, fewer for larger models
    (the same cost in eigenvalue problems of n^3: at least 120; a 200-state train takes about 2 s)."""
    count = 600 if n <= 40 else max(120, int(600 * (40 / n) ** 3))
    return np.concatenate([[0.0], np.logspace(-3, 3, count)])


def root_locus(A, B, C, gains=None) -> RootLocus:
    """Root locus of the output loop ``u = -g y`` (the paper's Fig. 4)."""
    A, B, C = (np.asarray(a, dtype=float) for a in (A, B, C))
    gains = locus_gains(A.shape[0]) if gains is None else np.asarray(gains, dtype=float)
    stacked = A[None] - gains[:, None, None] * (B @ C)[None]
    return RootLocus(gains, np.linalg.eigvals(stacked), invariant_zeros(A, B, C))
