"""The one implementation of every response metric, batched over plants: the evaluator calls it
with one closed loop, the sweep with thousands, and both get the same numbers.

The response of ``x' = A x`` from ``x0`` is sampled exactly on a uniform grid
(:func:`metric_grid`: long enough for the slowest mode to decay by e^12, a step
that resolves the fastest), and every metric is then made exact between the
samples: the peak of ``|c' x(t)|`` by Newton's method on ``c' A x(t) = 0`` from
the best sample, the settling time by Newton's method on
``|c' x(t) - y_final| = band * peak`` from the last sample outside the band,
with ``x(t_k + s) = expm(A s) x_k`` (batched ``expm``).  So the numbers do not
depend on the grid: two grids give the same settling time and peak to about
1e-12, which is why a sweep, whose points share a grid, agrees with the
evaluator to 1e-9.

On a grid too coarse for its fastest mode (the sample cap,
:func:`locodesign.limits.metric_samples`), an oscillation can hide between
samples: the settling time is then the envelope bound of
:func:`locodesign.analysis.simulate.envelope_settling_time` (late, never early).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from .. import limits
from .simulate import envelope_settling_time, final_value

# Sample step x fastest mode (rad): 5 samples per radian.  The samples only have to find every
# peak and every exit from the band (a sampled local maximum is within (h w)^2 / 8 = 0.5 % of the
# true one, inside GRAZE); the values themselves are exact between samples.
RESOLVED = 0.2
MIN_SAMPLES = 1000
DECAY = 12.0             # the metric horizon lets the slowest mode decay by e^12
MAX_HORIZON_FACTOR = 200.0   # ... but at most this many times t_final (a nearly marginal mode)
NEWTON_STEPS = 8


def metric_grid(spectral_abscissa: float, w_max: float, t_final: float, n_states: int) -> tuple[float, float, int]:
    """``(T, h, n)``: horizon (s), step (s) and number of samples of the metric grid.

    Parameters
    ----------
    spectral_abscissa : float
        Largest real part of the moving modes (1/s); the horizon is ``12 / -sigma`` when stable.
    w_max : float
        Largest modulus of the moving modes (rad/s); the step resolves it (``RESOLVED``).
    t_final : float
        The responses' length, s: the horizon is at least that, at most ``MAX_HORIZON_FACTOR`` times.
    n_states : int
        States per plant, for the sample cap.
    """
    sigma = spectral_abscissa
    T = t_final if not sigma < 0 else max(t_final, DECAY / -sigma)
    T = min(T, MAX_HORIZON_FACTOR * t_final)
    h = min(T / MIN_SAMPLES, RESOLVED / max(w_max, 1e-300))
    cap = limits.metric_samples(n_states)
    h = max(h, T / (cap - 1))
    return T, h, min(int(math.ceil(T / h)), cap - 1) + 1


def sample(A: np.ndarray, x0: np.ndarray, h: float, n: int) -> np.ndarray:
    """``x(k h)`` for ``k < n`` of every plant of the stack ``A`` (g, m, m): shape (n, g, m).

    Exact (``expm(A h)``), its powers by doubling: ``log2(n)`` batched products.
    """
    A = np.asarray(A, dtype=float)
    Phi = _expm(A * h)
    X = np.empty((n, A.shape[0], A.shape[1]))
    X[0] = x0
    P, filled = Phi, 1
    while filled < n:
        take = min(filled, n - filled)
        # (g, t, n) @ (g, n, n)': batched BLAS products (an einsum loops in C without BLAS).
        X[filled:filled + take] = np.matmul(X[:take].transpose(1, 0, 2), P.transpose(0, 2, 1)).transpose(1, 0, 2)
        filled += take
        P = P @ P
    return X


TAYLOR_TERMS = 18        # of expm(A s) x where ||A s||_1 <= 1: the remainder is below 1/19! ~ 1e-17


def _taylor_terms(norm: float) -> int:
    """Terms of the exponential's Taylor series for ``||M|| <= norm <= 1``: the remainder below 1e-17."""
    term, j = 1.0, 0
    while term > 1e-17 and j < TAYLOR_TERMS:
        j += 1
        term *= norm / (j + 1)
    return j


def _expm(M: np.ndarray) -> np.ndarray:
    """``expm`` of a stack of small matrices: the Taylor series where ``||M||_1 <= 1`` (a step that
    resolves the modes: exact to roundoff, in batched products), scipy's ``expm`` otherwise."""
    if np.abs(M).sum(axis=-2).max(initial=0.0) > 1.0:
        return expm(M)
    E = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    term = E.copy()
    for j in range(1, TAYLOR_TERMS + 1):
        term = term @ M / j
        E += term
    return E


MAX_PIECES = 64          # Taylor pieces of one step before expm is cheaper (a very coarse grid)


def _apply(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A_g x_g`` for every plant g: ``A`` a stack (g, n, n), or one matrix (n, n) that all share."""
    return x @ A.T if A.ndim == 2 else np.einsum("gij,gj->gi", A, x)


def _states(A: np.ndarray, X_start: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``expm(A_g s_g) x_g`` for every plant g (``A`` a stack, or one matrix all rows share).

    Within a few samples of the grid ``||A s||`` is small, where the Taylor series (in
    batched matrix-vector products) is exact to roundoff and a hundred times cheaper than
    ``expm`` per matrix; a larger ``||A s||`` (stiff couplers, a coarse grid) is taken in
    pieces of norm <= 1, and only beyond ``MAX_PIECES`` pieces by ``expm``.
    """
    s = np.asarray(s, dtype=float)
    row_norm = np.abs(A).sum(axis=-2).max(axis=-1)      # ||A_g||_1, (g,) or a scalar
    norm = float((row_norm * np.abs(s)).max(initial=0.0))
    pieces = max(1, math.ceil(norm))
    if pieces > MAX_PIECES:
        if A.ndim == 2:
            return np.stack([expm(A * si) @ x for si, x in zip(s, X_start)])
        return np.einsum("gij,gj->gi", expm(A * s[:, None, None]), X_start)
    y = np.array(X_start, dtype=float)
    piece = s / pieces
    for _ in range(pieces):
        term = y.copy()
        for j in range(1, _taylor_terms(norm / pieces) + 1):
            term = _apply(A, term) * (piece / j)[:, None]
            y += term
    return y


def _newton(A, X_start, s0, lo, hi, residual):
    """Newton's method on ``residual(x, A x, A^2 x) -> (r, dr/ds)`` at ``x(s) = expm(A s) X_start``,
    for every plant at once, ``s`` kept in ``[lo, hi]``."""
    s = np.clip(s0, lo, hi)
    A2 = A @ A
    scale = np.max(np.abs(hi), initial=0.0)
    for _ in range(NEWTON_STEPS):
        x = _states(A, X_start, s)
        r, dr = residual(x, _apply(A, x), _apply(A2, x))
        step = np.where(np.abs(dr) > 0, r / np.where(dr == 0, 1.0, dr), 0.0)
        s_new = np.clip(s - step, lo, hi)
        done = np.abs(s_new - s).max(initial=0.0) <= 1e-14 * max(scale, 1e-300)
        s = s_new
        if done:   # quadratic convergence from a sample: a few steps
            break
    return s


def peaks(A: np.ndarray, t: np.ndarray, X: np.ndarray, rows: np.ndarray, offsets: np.ndarray | None = None,
          Y: np.ndarray | None = None) -> np.ndarray:
    """``max_t |r' x(t) - offset|`` over the rows ``r`` for every plant: (g,), exact between samples.

    From the best sample, Newton's method on ``d/dt r'x = r' A x = 0`` inside the two sample
    intervals around it; the refined value is kept only where it is the same peak (same sign)
    and not below the best sample.  ``offsets`` (g,): one per plant (the final value), with one row.
    ``rows`` (q, N), or (g, q, N) where every plant has its own (a sensor that depends on k).
    ``Y`` (n, g, q): the sampled outputs when the caller has them already.
    """
    g = A.shape[0]
    h = t[1] - t[0]
    cols = np.arange(g)
    offsets = np.zeros(g) if offsets is None else np.asarray(offsets, dtype=float)
    best = np.zeros(g)
    per_plant = np.ndim(rows) == 3
    rows = np.asarray(rows, dtype=float) if per_plant else np.atleast_2d(rows)
    if Y is None:
        Y = np.einsum("tgn,gqn->tgq", X, rows) if per_plant else X @ rows.T
    for q in range(rows.shape[-2]):
        r = rows[:, q] if per_plant else rows[q]
        dot = (lambda v: np.einsum("gn,gn->g", v, r)) if per_plant else (lambda v: v @ r)
        e = Y[:, :, q] - offsets[None, :] if np.any(offsets) else Y[:, :, q]   # (n, g)
        i = np.argmax(np.abs(e), axis=0)
        sampled = np.abs(e[i, cols])
        sign = np.sign(e[i, cols])
        start = np.maximum(i - 1, 0)
        span = (np.minimum(i + 1, len(t) - 1) - start) * h
        s = _newton(A, X[start, cols], (i - start) * h, 0.0, span, lambda x, ax, a2x: (dot(ax), dot(a2x)))
        value = dot(_states(A, X[start, cols], s)) - offsets
        best = np.maximum(best, np.where((np.sign(value) == sign) & (np.abs(value) >= sampled),
                                         np.abs(value), sampled))
    return best


def extremes(A: np.ndarray, t: np.ndarray, X: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(max_t r'x(t), min_t r'x(t))`` for every row ``r`` of one closed loop ``x' = A x``: (q,) each,
    exact between the samples ``X`` (n, N) on the uniform grid ``t``.

    Signed, unlike :func:`peaks`: a coupler's peak tension and peak compression.  Each row's best
    sample is refined by Newton's method on ``r' A x = 0`` within the two intervals around it, the
    rows taken as plants that share ``A``; a refined value is kept only where it improves on the sample.
    """
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    q = rows.shape[0]
    if q == 0:
        return np.zeros(0), np.zeros(0)
    Y = X @ rows.T                                               # (samples, q)
    h = t[1] - t[0]
    dot = lambda v: np.einsum("qn,qn->q", v, rows)               # noqa: E731 (one row per stacked plant)
    out = []
    for sign in (1.0, -1.0):
        i = np.argmax(sign * Y, axis=0)
        sampled = Y[i, np.arange(q)]
        start = np.maximum(i - 1, 0)
        span = (np.minimum(i + 1, len(t) - 1) - start) * h
        s = _newton(A, X[start], (i - start) * h, 0.0, span, lambda x, ax, a2x: (dot(ax), dot(a2x)))
        value = dot(_states(A, X[start], s))
        out.append(np.where(sign * value > sign * sampled, value, sampled))
    return out[0], out[1]


GRAZE = 1e-2   # a sampled local maximum this close below the band may exceed it between samples


def settling_times(A: np.ndarray, t: np.ndarray, X: np.ndarray, c: np.ndarray, finals: np.ndarray,
                   band: float, coarse: np.ndarray, tol: float, y: np.ndarray | None = None) -> np.ndarray:
    """Last time ``|c'x(t) - y_final|`` leaves ``band`` times its (exact) peak, for every plant: (g,).

    ``finals`` NaN: the output does not settle (inf).  0 where it never leaves the band, inf where
    it is outside at the end of the grid.  Exact, whatever the grid: every sampled local maximum
    of the error that comes within ``GRAZE`` of the band is refined (it may cross the band between
    samples), the last excursion outside is the later of those and of the last sample outside,
    and the crossing after it is found by Newton's method.  Where ``coarse``, the envelope bound.
    """
    g = A.shape[0]
    h = t[1] - t[0]
    result = np.full(g, np.inf)
    ok = np.isfinite(finals)
    if not ok.any():
        return result
    finals0 = np.where(ok, finals, 0.0)
    y = X @ c if y is None else y
    e = y - finals0[None, :]
    err = np.abs(e)
    limit = band * peaks(A, t, X, c[None, :], finals0, y[:, :, None])
    outside = err > limit[None, :]
    last = np.where(outside.any(axis=0), len(t) - 1 - np.argmax(outside[::-1], axis=0), -1)
    # Excursions between samples: refine the sampled local maxima just below the band, all at once
    # (only after the earliest last exit: nothing before it can be the last one).
    first = int(max(1, np.where(last >= 0, last, len(t) - 2).min(initial=len(t) - 2) + 1))
    tail = err[first - 1:]
    interior = (tail[1:-1] >= tail[:-2]) & (tail[1:-1] >= tail[2:]) & (tail[1:-1] > (1 - GRAZE) * limit[None, :])
    k, j = np.nonzero(interior)
    k = k + first
    later = k > last[j]
    k, j = k[later], j[later]
    start = np.full(g, np.nan)          # the start of the interval in which the last crossing lies
    stop_index = np.minimum(last + 1, len(t) - 1)
    start[last >= 0] = t[last[last >= 0]]
    if len(k):
        sign = np.sign(e[k, j])
        s = _newton(A[j], X[k - 1, j], np.full(len(k), h), 0.0, 2 * h,
                    lambda x, ax, a2x: (ax @ c, a2x @ c))
        value = sign * (_states(A[j], X[k - 1, j], s) @ c - finals0[j])
        above = value > limit[j]
        for kk, jj, ss in zip(k[above], j[above], s[above]):   # few: the excursions that graze the band
            tau = t[kk - 1] + ss
            if not np.isfinite(start[jj]) or tau > start[jj]:
                start[jj] = tau
                stop_index[jj] = min(kk + 1, len(t) - 1)
    never = ok & ~np.isfinite(start)
    result[never] = 0.0
    idx = np.nonzero(ok & np.isfinite(start) & (err[stop_index, np.arange(g)] <= limit))[0]
    if len(idx):
        a, b = start[idx], t[stop_index[idx]]
        i0 = np.floor(a / h + 1e-9).astype(int)
        x_a = _states(A[idx], X[i0, idx], a - t[i0])
        e_a = x_a @ c - finals0[idx]
        sign = np.sign(e_a)
        e_b = err[stop_index[idx], idx]
        frac = np.clip((np.abs(e_a) - limit[idx]) / np.maximum(np.abs(e_a) - e_b, 1e-300), 0.0, 1.0)
        Li, fi = limit[idx], finals0[idx]
        s = _newton(A[idx], x_a, frac * (b - a), 0.0, b - a,
                    lambda x, ax, a2x: (sign * (x @ c - fi) - Li, sign * (ax @ c)))
        crossed = np.abs(sign * (_states(A[idx], x_a, s) @ c - fi) - Li) <= 1e-9 * np.maximum(Li, 1e-300)
        result[idx] = a + np.where(crossed, s, frac * (b - a))
    for jj in np.nonzero(coarse & ok & np.isfinite(result))[0]:
        result[jj] = envelope_settling_time(A[jj], X[0, jj], c, float(finals[jj]), band, t, y[:, jj], tol)
    return result


def impulse_metrics(A: np.ndarray, x0: np.ndarray, C_v1: np.ndarray, deflection_rows: np.ndarray,
                    force_rows: np.ndarray | None, t_final: float, band: float, tol: float,
                    spectral_abscissa: np.ndarray, w_max: np.ndarray, X: np.ndarray | None = None
                    ) -> dict[str, np.ndarray]:
    """Settling times of v1 and of the first coupler's deflection, peak deflection (every coupler)
    and peak force (every row of K) of ``x' = A x`` from ``x0``, for a stack of closed loops.

    Parameters
    ----------
    A : ndarray, (g, n, n)
        Closed-loop matrices that share the grid (stable ones; others get inf).
    x0 : ndarray, (n,)
        Initial state (the impulse: ``B`` of the engine).
    C_v1 : ndarray, (n,)
    deflection_rows : ndarray, (N - 1, n)
    force_rows : ndarray or None, (m, n) or (g, m, n)
        Rows R of the force ``u = R x`` (``-K`` of a state feedback), one set for all plants or
        one per plant; None or empty for no feedback (peak force 0).
    t_final, band, tol : float
        Responses' length (s), settling band (fraction of the peak), rigid-body tolerance.
    spectral_abscissa, w_max : ndarray, (g,)
        Of the moving modes of each plant (1/s, rad/s): the metric grid takes the group's worst.
    X : ndarray, optional
        The stable plants' responses already sampled on :func:`metric_grid` (``sample``'s
        output), when the caller needs them too: they are not sampled twice.

    Returns
    -------
    dict
        ``settling_time_v1``, ``settling_time_deflection``, ``peak_deflection``, ``peak_force``,
        ``metric_horizon_s``, ``metric_step_s``: arrays (g,).
    """
    A = np.asarray(A, dtype=float)
    g, n = A.shape[0], A.shape[1]
    stable = spectral_abscissa < 0
    out = {m: np.full(g, np.inf) for m in ("settling_time_v1", "settling_time_deflection", "peak_deflection",
                                           "peak_force")}
    out["metric_horizon_s"] = np.full(g, np.nan)
    out["metric_step_s"] = np.full(g, np.nan)
    idx = np.nonzero(stable)[0]
    if not len(idx):
        return out
    T, h, n_samples = metric_grid(float(spectral_abscissa[idx].max()), float(w_max[idx].max()), t_final, n)
    As = A[idx]
    X = sample(As, x0, h, n_samples) if X is None else X
    t = np.arange(n_samples) * h
    coarse = h * w_max[idx] > RESOLVED
    labels = [("v1", C_v1)] + ([("deflection", deflection_rows[0])] if len(deflection_rows) else [])
    watched = np.vstack([c for _, c in labels])
    has_force = force_rows is not None and np.size(force_rows)
    per_plant = has_force and np.ndim(force_rows) == 3
    rows = np.vstack([watched, deflection_rows] + ([np.atleast_2d(force_rows)] if has_force and not per_plant else []))
    Y = X @ rows.T                                               # every output sampled once: (n, g, rows)
    finals = _finals(As, x0, watched, tol)                       # (g, outputs)
    for q, (label, c) in enumerate(labels):
        out[f"settling_time_{label}"][idx] = settling_times(As, t, X, c, finals[:, q], band, coarse, tol, Y[:, :, q])
    if not len(deflection_rows):
        out["settling_time_deflection"][idx] = 0.0
    n_w, n_d = len(watched), len(deflection_rows)
    out["peak_deflection"][idx] = peaks(As, t, X, deflection_rows, Y=Y[:, :, n_w:n_w + n_d]) if n_d else 0.0
    if per_plant:
        out["peak_force"][idx] = peaks(As, t, X, np.asarray(force_rows)[idx])
    else:
        out["peak_force"][idx] = peaks(As, t, X, force_rows, Y=Y[:, :, n_w + n_d:]) if has_force else 0.0
    out["metric_horizon_s"][idx] = T
    out["metric_step_s"][idx] = h
    return out


def _finals(A: np.ndarray, x0: np.ndarray, C: np.ndarray, tol: float) -> np.ndarray:
    """Final values (g, rows) of ``C x(t)`` for every plant; NaN where the output does not settle."""
    out = np.full((A.shape[0], C.shape[0]), np.nan)
    for j in range(A.shape[0]):
        value = final_value(A[j], x0, C, tol)
        if value is not None:
            out[j] = value
    return out
