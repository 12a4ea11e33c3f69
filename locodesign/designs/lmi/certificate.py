"""The numpy re-check of an LMI design: the blocks with the solver's matrices, the closed-loop
poles against the region at the nominal plant and over the box, and the H2 / H-infinity norms
computed independently of the LMIs."""

from __future__ import annotations

import numpy as np

from ...design import Certificate
from ...model.plant import Plant
from ...model.region import REGION_TOL, Region
from .._box_check import dense_box_check, load_plants
from .blocks import NON_STRICT
from .solve import LMI_TOL, LmiResult, _performance_matrices, blocks_hold


def _certificate(result: LmiResult, plant: Plant, box, region: Region, robust: bool) -> tuple[Certificate, dict]:
    checks = {"max_strict_lmi_eig": max((v for k, v in result.block_max_eig.items()
                                         if k.split("@")[0] not in NON_STRICT), default=float("nan"))}
    checks.update(result.block_max_eig)
    nominal_margin = float(region.margin(np.linalg.eigvals(plant.A - plant.B @ result.K)).max())
    checks["nominal_region_margin"] = nominal_margin
    details = {}
    passed = blocks_hold(result.block_max_eig) and nominal_margin <= REGION_TOL
    checked = None
    if box is not None:
        checked = dense_box_check(plant, result.K, box, lambda eig: region.margin(eig).max(axis=1))
        checks["box_worst_region_margin"] = checked.worst
        details["worst_case"] = checked.as_dict("region_margin")
        if robust:
            passed = passed and checked.worst <= REGION_TOL
        if robust and box.loads:   # the load scenarios the LMIs were imposed for, each over its box
            loaded = [dense_box_check(p, result.K, box, lambda eig: region.margin(eig).max(axis=1))
                      for p in load_plants(plant, box)[1:]]
            checks["load_scenarios_worst_region_margin"] = max(c.worst for c in loaded)
            details["load_scenarios"] = ["every load range empty", "every load range loaded"]
            passed = passed and checks["load_scenarios_worst_region_margin"] <= REGION_TOL
    notes = ("LMI blocks re-evaluated in numpy with the returned Q, W (largest eigenvalue: < 0 for strict "
             f"blocks, <= {LMI_TOL:g} for the H2 ones); "
             f"closed-loop poles checked against the region ({region.describe()}, margin <= {REGION_TOL:g}) at "
             "the nominal plant" + (f" and at {checked.described}" if checked is not None else "")
             + (", for the nominal train and both load scenarios (empty, loaded)" if robust and box is not None
                and box.loads else ""))
    return Certificate("lmi", bool(passed), checks, LMI_TOL, notes), details


def _performance_loop(plant, K, Qx, R):
    C1, D12 = _performance_matrices(Qx, R, plant.n_states, plant.n_inputs)
    return plant.A - plant.B @ K, C1 - D12 @ K


def closed_loop_h2_squared(plant: Plant, K, B1, Qx, R) -> float:
    """``||T_zw||_2^2`` of ``u = -K x`` (:func:`h2_squared` of ``(A - BK, B1, C1 - D12 K)``)."""
    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    return h2_squared(Acl, B1, Ccl)


def h2_squared(A, B, C) -> float:
    """``||C (sI - A)^-1 B||_2^2 = trace(B' P B)``, ``A' P + P A + C' C = 0`` (scipy; A stable)."""
    from scipy.linalg import solve_continuous_lyapunov

    P = solve_continuous_lyapunov(A.T, -C.T @ C)
    return float(np.trace(B.T @ P @ B))


def closed_loop_hinf_norm(plant: Plant, K, B1, Qx, R, n_grid: int = 4000) -> float:
    """``||T_zw||_inf`` of ``u = -K x`` (:func:`hinf_norm` of ``(A - BK, B1, C1 - D12 K)``)."""
    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    return hinf_norm(Acl, B1, Ccl, n_grid)


def hinf_norm(A, B, C, n_grid: int = 400, rtol: float = 1e-10) -> float:
    """``max_w sigma_max(C (jw - A)^-1 B)`` of a stable system (``inf`` if A is not stable).

    A log grid around the poles' frequencies (and the poles' own) gives a lower bound
    ``g``; then the Hamiltonian iteration of Bruinsma & Steinbuch (Systems & Control
    Letters 14, 1990): ``gamma = (1 + 2 rtol) g`` is a singular value at ``w`` iff
    ``jw`` is an eigenvalue of ``[[A, B B'/gamma], [-C'C/gamma, -A']]``; the midpoints
    between those frequencies raise ``g`` until no such eigenvalue is left.  The value
    returned is that last ``gamma``, an upper bound within ``2 rtol``.

    Examples
    --------
    >>> round(hinf_norm(np.array([[-1.0]]), np.array([[1.0]]), np.array([[2.0]])), 8)   # 2 / (s + 1)
    2.0
    """
    from ...analysis.frequency import frequency_response

    poles = np.linalg.eigvals(A)
    if poles.real.max() >= 0:
        return float("inf")
    sigma = lambda om: np.linalg.norm(frequency_response(A, B, C, np.atleast_1d(om)), ord=2, axis=(1, 2))
    w = np.abs(poles)
    omega = np.concatenate([[0.0], np.abs(poles.imag), w,
                            np.logspace(np.log10(w.min()) - 3, np.log10(w.max()) + 3, n_grid)])
    lower = float(sigma(omega).max())
    BB, CC = B @ B.T, C.T @ C
    for _ in range(30):
        gamma = (1 + 2 * rtol) * lower
        eig = np.linalg.eigvals(np.block([[A, BB / gamma], [-CC / gamma, -A.T]]))
        # Loose on purpose: a pair of crossings near the peak is nearly double, and its computed
        # eigenvalues leave the axis by ~sqrt(eps); a false one only costs an evaluation of sigma.
        on_axis = np.sort(eig.imag[np.abs(eig.real) <= 1e-6 * np.maximum(1.0, np.abs(eig))])
        if len(on_axis) < 2:
            return gamma
        best = float(sigma(np.abs(0.5 * (on_axis[1:] + on_axis[:-1]))).max())
        if best <= lower:
            return gamma
        lower = best
    return gamma
