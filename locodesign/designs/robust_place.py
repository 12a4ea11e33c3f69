"""Robust pole placement: choose the closed-loop poles so that the design stays good over the box.

With one input the gain of a pole set is unique (Ackermann), so the freedom
the paper leaves is *where the poles go*.  ``robust-place`` chooses them:

    maximise a   (the decay rate guaranteed at every scenario)
    over the nominal poles p (conjugate pairs -s_i +/- j w_i)
    s.t.  p in the user's region (alpha, min_damping, max_frequency: inequalities on s_i, w_i)
          ||K(p)||_2 <= max_gain
          every root of det(sI - A_j + B K(p)) has Re < -a, for each scenario j
          (the box's vertices, its centre and a 3 x 3 interior grid)

so ``-a`` is the worst spectral abscissa over the scenarios.  Everything is
smooth in p and differentiated by CasADi:

- ``K(p)`` by Ackermann, ``K = e_n' Ctrb^-1 phi_p(A)``, polynomial in p;
- for one input, ``det(sI - A + BK) = det(sI - A) + K adj(sI - A) B`` is affine
  in K, with the coefficients of ``adj(sI - A)`` from the Faddeev-LeVerrier
  recursion (exact, no eigenvalues);
- "all roots left of -a" is the Routh-Hurwitz test of ``p_j(s - a)``: every
  leading minor of its Hurwitz matrix positive.

IPOPT solves it from several starting pole sets inside the region (seeded),
and the best is kept.  The result is then verified independently: numpy
eigenvalues at the box's vertices, a 41 x 41 grid and 2000 random points.  The
certificate passes when that dense worst case is no worse than the optimised
one (the worst case sits at the scenarios, normally a vertex) and the nominal
poles are in the region.  Why this objective: the spectral abscissa is the
decay rate of the slowest mode, the quantity that decides how long the train
keeps oscillating, and bounding the gain keeps the traction force finite.
"""

from __future__ import annotations

import time
from math import comb

import numpy as np

from ..design import Certificate, Design, SolverInfo
from ..errors import ProblemError
from ..model.plant import Plant
from ..analysis.spectrum import match_poles, relative_pole_error
from ..model.region import Region
from ._box_check import dense_box_check

MAX_STATES = 8


def faddeev_leverrier(A: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Characteristic coefficients ``[1, a1, ..., an]`` of A and the matrices
    ``M_k`` with ``adj(sI - A) = sum_k s^(n-1-k) M_k``."""
    n = len(A)
    M = np.eye(n)
    coeffs = [1.0]
    mats = [M]
    for k in range(1, n + 1):
        AM = A @ M
        a = -np.trace(AM) / k
        coeffs.append(a)
        M = AM + a * np.eye(n)
        if k < n:
            mats.append(M)
    return np.array(coeffs), mats


def closed_loop_poly_map(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(c0, G)`` with ``coeffs(det(sI - A + BK)) = c0 + G K'`` (single input)."""
    c0, mats = faddeev_leverrier(A)
    n = len(A)
    G = np.zeros((n + 1, n))
    for k, M in enumerate(mats):
        G[k + 1] = (M @ B[:, 0])   # coefficient of s^(n-1-k): K M_k B
    return c0, G


def hurwitz_minors(c, ca):
    """Leading minors of the Hurwitz matrix of ``c[0] s^n + ... + c[n]`` (CasADi expressions)."""
    n = c.shape[0] - 1
    H = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(n):
            k = 2 * (j + 1) - (i + 1)
            if 0 <= k <= n:
                H[i, j] = c[k]
    return [ca.det(H[:k, :k]) for k in range(1, n + 1)]


def shifted(c, a, ca):
    """Coefficients of ``p(s - a)`` from those of ``p(s)`` (highest power first)."""
    n = c.shape[0] - 1
    out = [0] * (n + 1)
    for i in range(n + 1):          # term c[i] s^(n-i) -> c[i] (s - a)^(n-i)
        d = n - i
        for j in range(d + 1):      # (s - a)^d = sum_j C(d, j) s^j (-a)^(d-j)
            out[n - j] = out[n - j] + c[i] * comb(d, j) * (-a) ** (d - j)
    return ca.vertcat(*out)


def ackermann(A: np.ndarray, B: np.ndarray):
    """``(Ctrb^-1 row, powers)`` so that ``K = row @ sum_k phi_k A^(n-k)``."""
    n = len(A)
    ctrb = np.column_stack([np.linalg.matrix_power(A, k) @ B[:, 0] for k in range(n)])
    row = np.linalg.solve(ctrb.T, np.eye(n)[:, -1])   # e_n' Ctrb^-1
    powers = [np.linalg.matrix_power(A, n - k) for k in range(n + 1)]
    return row, powers


def _pole_params_to_poly(params, n_pairs, ca):
    """Monic polynomial of the pairs ``-s_i +/- j w_i`` (params = [s_1, w_1, s_2, w_2, ...])."""
    poly = ca.DM([1.0])
    for i in range(n_pairs):
        s, w = params[2 * i], params[2 * i + 1]
        quad = ca.vertcat(1.0, 2 * s, s**2 + w**2)
        poly = _convolve(poly, quad, ca)
    return poly


def _convolve(p, q, ca):
    n, m = p.shape[0], q.shape[0]
    out = [0] * (n + m - 1)
    for i in range(n):
        for j in range(m):
            out[i + j] = out[i + j] + p[i] * q[j]
    return ca.vertcat(*out)


def scenario_points(box) -> np.ndarray:
    """Vertices, centre and a 3 x 3 interior grid of the box."""
    mus, ks = box.grid(5, 5)
    inner = np.array([(m, k) for m in mus[1:-1] for k in ks[1:-1]])
    return np.vstack([box.vertices(), [[box.mu.center, box.k.center]], inner])


def robust_place(plant: Plant, spec, box=None) -> Design:
    """Choose nominal poles that maximise the worst decay rate over the box (see module doc)."""
    import casadi as ca

    if box is None:
        raise ProblemError("robust-place needs an [uncertainty] box", key="method")
    if plant.n_inputs != 1:
        raise ProblemError("robust-place needs a single powered unit (B with one column)", key="method")
    if plant.n_states > MAX_STATES:
        raise ProblemError(f"robust-place is for plants with at most {MAX_STATES} states (Ackermann); "
                           f"this one has {plant.n_states}", key="method")
    if spec.max_gain is None:
        raise ProblemError("missing (required): the bound on ||K|| that keeps the force finite", key="max_gain")
    region = Region.from_spec(spec)
    start = time.perf_counter()
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    n = plant.n_states
    n_pairs = n // 2
    scale = np.abs(B).max()    # K ~ 1/max|B|: K * scale is of order one

    x = ca.SX.sym("x", 2 * n_pairs + 1)         # [s_1, w_1, ..., a]
    params, a = x[:-1], x[-1]
    poly = _pole_params_to_poly(params, n_pairs, ca)
    row, powers = ackermann(A, B)
    phiA = sum(poly[k] * ca.DM(powers[k]) for k in range(n + 1))
    K = ca.DM(row).T @ phiA                       # 1 x n
    g, lbg, ubg = [], [], []
    pts = scenario_points(box)
    for mu, k in pts:
        Aj = np.asarray(plant.A_at(mu, k))
        c0, G = closed_loop_poly_map(Aj, B)
        c = ca.DM(c0) + ca.DM(G) @ K.T
        for minor in hurwitz_minors(shifted(c, a, ca), ca):
            g.append(minor)
            lbg.append(1e-12)
            ubg.append(ca.inf)
    # ||K||_2 = ||K||_F for one row; compared in units of 1/max|B| so that it is O(1).
    g.append(ca.sumsqr(K * scale))
    lbg.append(-ca.inf)
    ubg.append((spec.max_gain * scale) ** 2)
    for i in range(n_pairs):                      # the region, on the nominal poles
        s, w = params[2 * i], params[2 * i + 1]
        if region.alpha is not None:
            g.append(s); lbg.append(region.alpha); ubg.append(ca.inf)
        if region.max_frequency is not None:
            g.append((region.disk_center - s) ** 2 + w**2); lbg.append(-ca.inf); ubg.append(region.max_frequency**2)
        if region.min_damping is not None:
            theta = np.arccos(region.min_damping)
            g.append(w * np.cos(theta) - s * np.sin(theta)); lbg.append(-ca.inf); ubg.append(0.0)
    lbx = [1e-6, 0.0] * n_pairs + [-ca.inf]
    ubx = [ca.inf, ca.inf] * n_pairs + [ca.inf]
    nlp = {"x": x, "f": -a, "g": ca.vertcat(*g)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500,
            "ipopt.tol": 1e-10}
    solver = ca.nlpsol("robust_place", "ipopt", nlp, opts)
    gain_fn = ca.Function("K", [x], [K])
    build = time.perf_counter() - start

    best, iterations, statuses = None, 0, []
    t0 = time.perf_counter()
    for x0 in _starts(plant, region, n_pairs, spec.starts, spec.seed):
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        iterations += int(stats.get("iter_count", 0))
        statuses.append(stats["return_status"])
        if stats["success"] and (best is None or float(sol["f"]) < best[0]):
            best = (float(sol["f"]), np.array(sol["x"]).ravel())
    solve_time = time.perf_counter() - t0
    words = ", ".join(sorted(set(statuses)))
    info = SolverInfo("CasADi + IPOPT", words, iterations, solve_time, build)
    if best is None:
        status = "infeasible" if any("Infeasible" in s for s in statuses) else "failed"
        return Design(name=spec.name, method=spec.method, plant=plant, status=status, solver=info,
                      message=f"IPOPT from {spec.starts} starts: {words}", details={"region": region.describe()})
    xs = best[1]
    Kv = np.array(gain_fn(xs)).reshape(1, n)
    poles = np.concatenate([[-xs[2 * i] + 1j * xs[2 * i + 1], -xs[2 * i] - 1j * xs[2 * i + 1]]
                            for i in range(n_pairs)])
    optimised_worst = -float(xs[-1])
    cert, worst = _verify(plant, Kv, box, region, poles, optimised_worst, spec.max_gain)
    details = {"requested_poles": poles,
               "achieved_poles": match_poles(poles, np.linalg.eigvals(plant.A - plant.B @ Kv)),
               "region": region.describe(), "optimised_worst_spectral_abscissa": optimised_worst,
               "worst_case": worst, "gain_norm": float(np.linalg.norm(Kv)), "max_gain": spec.max_gain,
               "starts": spec.starts}
    status = "ok" if cert.passed else "failed"
    message = "" if cert.passed else "the dense check of the box found a worse case than the optimiser"
    return Design(name=spec.name, method=spec.method, plant=plant, status=status, K=Kv, solver=info,
                  certificate=cert, message=message, details=details)


def _starts(plant, region, n_pairs, count, seed):
    """Seeded starting pole sets strictly inside the region."""
    rng = np.random.default_rng(seed)
    w_open = float(np.abs(np.linalg.eigvals(plant.A)).max()) or 1.0
    s_lo = (region.alpha or 0.0) * 1.01 + 1e-3
    if region.max_frequency is not None:
        s_hi = region.disk_center + region.max_frequency
    else:
        s_hi = max(2.0 * w_open, 2.0 * s_lo)
    tan_theta = np.tan(np.arccos(region.min_damping)) if region.min_damping is not None else np.inf
    for _ in range(count):
        x0 = []
        for _ in range(n_pairs):
            s = rng.uniform(s_lo, max(s_lo, 0.99 * s_hi))
            w_max = min(s * tan_theta, 2.0 * w_open)
            if region.max_frequency is not None:
                w_max = min(w_max, np.sqrt(max(region.max_frequency**2 - (region.disk_center - s) ** 2, 0.0)))
            x0 += [s, rng.uniform(0.0, 0.95 * w_max)]
        yield x0 + [0.0]


POLE_TOL = 1e-6      # relative: achieved nominal poles against the optimised ones
WORST_TOL = 1e-6     # 1/s: the dense worst case may exceed the optimised one by this (the scenarios are a subset)


def _verify(plant, K, box, region, poles, optimised_worst, max_gain):
    """Dense numpy check of the box: the reported worst case must hold."""
    checked = dense_box_check(plant, K, box, lambda eig: eig.real.max(axis=1))
    nominal_margin = float(region.margin(poles).max()) if not region.empty_spec else float(poles.real.max())
    pole_error = relative_pole_error(poles, np.linalg.eigvals(plant.A - plant.B @ K))
    gain_excess = float(np.linalg.norm(K) - max_gain)
    checks = {"dense_worst_spectral_abscissa": checked.worst, "optimised_worst_spectral_abscissa": optimised_worst,
              "dense_minus_optimised": checked.worst - optimised_worst, "nominal_region_margin": nominal_margin,
              "relative_pole_error": pole_error, "gain_excess": gain_excess}
    passed = (checked.worst <= optimised_worst + WORST_TOL and nominal_margin <= WORST_TOL
              and pole_error <= POLE_TOL and gain_excess <= WORST_TOL * max_gain)
    cert = Certificate("eigenvalues", bool(passed), checks, WORST_TOL,
                       f"numpy eigenvalues of A(mu, k) - BK at {checked.described}: the worst spectral abscissa "
                       f"within {WORST_TOL:g} of the optimised one; the nominal poles against the region and the "
                       f"optimised poles (relative {POLE_TOL:g}); ||K|| against max_gain")
    return cert, checked.as_dict("spectral_abscissa")
