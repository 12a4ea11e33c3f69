"""The numpy re-check of an LMI design: the blocks with the solver's matrices, the closed-loop
poles against the region at the nominal plant and over the box, and the H2 / H-infinity norms
computed independently of the LMIs."""

from __future__ import annotations

import numpy as np

from ...design import Certificate
from ...model.plant import Plant
from ...model.region import REGION_TOL, Region
from .._box_check import dense_box_check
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
    notes = ("LMI blocks re-evaluated in numpy with the returned Q, W (largest eigenvalue: < 0 for strict "
             f"blocks, <= {LMI_TOL:g} for the H2 ones); "
             f"closed-loop poles checked against the region ({region.describe()}, margin <= {REGION_TOL:g}) at "
             "the nominal plant" + (f" and at {checked.described}" if checked is not None else ""))
    return Certificate("lmi", bool(passed), checks, LMI_TOL, notes), details


def _performance_loop(plant, K, Qx, R):
    C1, D12 = _performance_matrices(Qx, R, plant.n_states, plant.n_inputs)
    return plant.A - plant.B @ K, C1 - D12 @ K


def closed_loop_h2_squared(plant: Plant, K, B1, Qx, R) -> float:
    """``||T_zw||_2^2 = trace(B1' P B1)``, ``Acl' P + P Acl + Ccl' Ccl = 0`` (numpy/scipy)."""
    from scipy.linalg import solve_continuous_lyapunov

    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    P = solve_continuous_lyapunov(Acl.T, -Ccl.T @ Ccl)
    return float(np.trace(B1.T @ P @ B1))


def closed_loop_hinf_norm(plant: Plant, K, B1, Qx, R, n_grid: int = 4000) -> float:
    """``max_w sigma_max(Ccl (jw - Acl)^-1 B1)``: a log grid, then the best point refined."""
    from scipy.optimize import minimize_scalar

    from ...analysis.frequency import frequency_response

    Acl, Ccl = _performance_loop(plant, K, Qx, R)
    w = np.abs(np.linalg.eigvals(Acl))
    omega = np.concatenate([[0.0], np.logspace(np.log10(w.min()) - 3, np.log10(w.max()) + 3, n_grid)])
    sigma = lambda om: np.linalg.norm(frequency_response(Acl, B1, Ccl, np.atleast_1d(om)), ord=2, axis=(1, 2))
    values = sigma(omega)
    i = int(np.argmax(values))
    lo, hi = omega[max(i - 1, 0)], omega[min(i + 1, len(omega) - 1)]
    res = minimize_scalar(lambda om: -sigma(om)[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return float(max(values[i], -res.fun))
