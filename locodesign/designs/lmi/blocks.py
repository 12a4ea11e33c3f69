"""The LMI blocks of every formulation, written once for CVXPY expressions and numpy arrays.

Each builder takes ``bmat`` (``cp.bmat`` or ``np.block``), so the blocks the solver
sees and the blocks the certificate re-evaluates in numpy are the same code.
``u = -K x``, ``Q = P^-1``, ``W = K Q``, ``M = A Q - B W``.
"""

from __future__ import annotations

import numpy as np

from ...model.region import Region

NON_STRICT = ("lyapunov", "cost")   # the H2 blocks are "<= 0"; every other block is "< 0"


def region_blocks(A, B, Q, W, region: Region, bmat) -> dict:
    """The region LMIs ``name -> block`` (each must be negative definite)."""
    M = A @ Q - B @ W
    Mt = M.T
    blocks = {}
    if region.alpha is not None or region.empty_spec:
        blocks["half-plane"] = M + Mt + 2 * (region.alpha or 0.0) * Q
    if region.max_frequency is not None:
        r, q = region.max_frequency, region.disk_center
        blocks["disk"] = bmat([[-r * Q, q * Q + M], [q * Q + Mt, -r * Q]])
    if region.min_damping is not None:
        theta = np.arccos(region.min_damping)
        s, c = np.sin(theta), np.cos(theta)
        blocks["sector"] = bmat([[s * (M + Mt), c * (M - Mt)], [c * (Mt - M), s * (M + Mt)]])
    return blocks


def h2_blocks(A, B, Q, W, Z, B1, C1, D12, bmat) -> dict:
    """``lyapunov`` must be <= 0, ``-cost`` (the Schur block) <= 0."""
    M = A @ Q - B @ W
    CQ = C1 @ Q - D12 @ W
    return {"lyapunov": M + M.T + B1 @ B1.T, "cost": -bmat([[Z, CQ], [CQ.T, Q]])}


def hinf_blocks(A, B, Q, W, gamma, B1, C1, D12, bmat, eye) -> dict:
    """The bounded-real LMI ``name -> block`` (must be negative definite): ``||T_zw||_inf < gamma``."""
    M = A @ Q - B @ W
    CQ = C1 @ Q - D12 @ W
    nw, nz = B1.shape[1], C1.shape[0]
    zeros = np.zeros((nw, nz))
    return {"bounded-real": bmat([[M + M.T, B1, CQ.T], [B1.T, -gamma * eye(nw), zeros],
                                  [CQ, zeros.T, -gamma * eye(nz)]])}
