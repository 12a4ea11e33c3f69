"""Frequency responses, stability margins and root loci, in numpy.

``G(jw) = C (jw I - A)^-1 B`` is solved for all frequencies in one batched
``numpy.linalg.solve``.  Margins are those of the loop broken at the plant
input, ``L(s) = K (sI - A)^-1 B`` with the sign of ``u = -K x`` (negative
feedback): crossings are located on a dense log grid and refined by Brent's
method, so they do not depend on the grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def frequency_response(A, B, C, omega) -> np.ndarray:
    """``C (j w I - A)^-1 B`` for each ``w`` in ``omega``: shape ``(len(omega), p, m)``."""
    A = np.asarray(A)
    n = A.shape[0]
    omega = np.asarray(omega, dtype=float)
    M = 1j * omega[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(M, np.broadcast_to(np.asarray(B, dtype=complex), (len(omega),) + np.shape(B)))
    return np.asarray(C) @ X


def default_omega(A, n: int = 800) -> np.ndarray:
    """Log grid two decades either side of the plant's nonzero mode frequencies."""
    w = np.abs(np.linalg.eigvals(A))
    w = w[w > 1e-9]
    lo, hi = (w.min(), w.max()) if len(w) else (1.0, 1.0)
    return np.logspace(np.log10(lo) - 2, np.log10(hi) + 2, n)


@dataclass(frozen=True)
class Margins:
    """Gain margin (absolute and dB), phase margin (deg) and their frequencies (rad/s).

    ``inf`` where the loop never crosses; ``nan`` where there is no loop (K = 0).
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover: float
    gain_crossover: float


def loop_margins(A, B, K, omega=None) -> Margins:
    """Margins of ``L(s) = K (sI - A)^-1 B`` (one input).

    The gain margin is the smallest factor (above or below 1) that puts the
    loop on the stability boundary at a phase crossover; the phase margin is
    the smallest over gain crossovers.
    """
    from scipy.optimize import brentq

    nan = float("nan")
    if K is None or not np.any(K) or np.shape(B)[1] != 1:
        return Margins(nan, nan, nan, nan, nan)
    A, B, K = (np.asarray(a, dtype=float) for a in (A, B, K))
    omega = default_omega(A, 4000) if omega is None else omega

    def L(w):
        return frequency_response(A, B, K, np.atleast_1d(w))[:, 0, 0]

    phase = np.unwrap(np.angle(L(omega)))

    def crossings(f):
        v = f(omega)
        idx = np.nonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)[0]
        return [brentq(lambda w: f(np.array([w]))[0], omega[i], omega[i + 1], xtol=1e-14, rtol=1e-13) for i in idx]

    def log_mag(w):
        return np.log(np.abs(L(w)))

    def phase_at(w):
        # Continue the unwrapped branch of the grid point nearest to w.
        ph = np.angle(L(w))
        ref = np.interp(np.log(w), np.log(omega), phase)
        return ph + 2 * np.pi * np.round((ref - ph) / (2 * np.pi))

    def phase_minus_180(w):
        return _wrap(phase_at(w) + np.pi)

    gain_cross = crossings(log_mag)
    # Wrapping makes jumps of 2 pi look like sign changes: keep true zeros only.
    phase_cross = [w for w in crossings(phase_minus_180) if abs(phase_minus_180(np.array([w]))[0]) < 0.5]
    # A loop that is real and negative at DC crosses -180 deg at w = 0 (no sign change on the grid).
    L_dc = L(np.array([omega[0] * 1e-6]))[0]
    dc_crossing = np.isfinite(L_dc) and abs(_wrap(np.angle(L_dc) + np.pi)) < 1e-4
    if dc_crossing:
        phase_cross.append(0.0)
    pm, wg = float("inf"), float("nan")
    for w in gain_cross:
        m = np.degrees(_wrap(np.angle(L(np.array([w]))[0]) + np.pi))
        if abs(m) < abs(pm):
            pm, wg = float(m), w
    gm, wp = float("inf"), float("nan")
    for w in phase_cross:
        g = 1.0 / abs(L_dc if w == 0.0 else L(np.array([w]))[0])
        if abs(np.log(g)) < abs(np.log(gm)):
            gm, wp = float(g), w
    return Margins(gm, 20 * np.log10(gm), pm, wp, wg)


def _wrap(angle):
    """Angle wrapped to (-pi, pi]."""
    return -((-np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class RootLocus:
    """Closed-loop poles of ``A - g B C`` along a grid of output gains ``g``."""

    gains: np.ndarray
    poles: np.ndarray  # (len(gains), n)


def root_locus(A, B, C, gains=None) -> RootLocus:
    """Root locus of the output loop ``u = -g y`` (the paper's Fig. 4)."""
    gains = np.concatenate([[0.0], np.logspace(-3, 3, 600)]) if gains is None else np.asarray(gains, dtype=float)
    A, B, C = (np.asarray(a, dtype=float) for a in (A, B, C))
    stacked = A[None] - gains[:, None, None] * (B @ C)[None]
    return RootLocus(gains, np.linalg.eigvals(stacked))
