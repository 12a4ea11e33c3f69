"""The LMI blocks of every formulation, written once for CVXPY expressions and numpy arrays.

Each builder takes ``bmat`` (``cp.bmat`` or ``np.block``), so the blocks the solver
sees and the blocks the certificate re-evaluates in numpy are the same code.
State feedback: ``u = -K x``, ``Q = P^-1``, ``W = K Q``, ``M = A Q - B W``.
Full-order output feedback (:mod:`.output`): the unknowns ``X, Y, A_hat, B_hat, C_hat``
of Scherer, Gahinet & Chilali (IEEE TAC 42(7), 1997), in which the closed loop's
``P A_cl`` and ``P`` become, after a congruence, the affine ``AA`` and ``XX`` of
:func:`output_feedback_terms` (``M`` and ``Q`` of the state feedback).
"""

from __future__ import annotations

import numpy as np

from ...model.region import Region

NON_STRICT = ("lyapunov", "cost")   # the H2 blocks are "<= 0"; every other block is "< 0"


def region_blocks(A, B, Q, W, region: Region, bmat) -> dict:
    """The region LMIs ``name -> block`` of ``A - BK`` (each must be negative definite)."""
    return lyapunov_region_blocks(A @ Q - B @ W, Q, region, bmat)


def lyapunov_region_blocks(M, Q, region: Region, bmat) -> dict:
    """The region LMIs ``L (x) Q + M (x) M_Q + M' (x) M_Q'`` of Chilali & Gahinet with ``M_Q = M``
    (``A_cl Q`` of a state feedback, ``AA`` of an output feedback with ``Q = XX``)."""
    Mt = _t(M)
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


def h2_split_blocks(A, B, Q, W, Y, B1, R_half, bmat) -> dict:
    """The H2 LMIs with the cost split as ``tr(Qx Q) + tr(Y)`` (Boyd et al. 1994, sec. 7.2; valid as
    ``C1' D12 = 0``): ``lyapunov`` <= 0 and ``-cost`` <= 0, i.e. ``Y >= R^1/2 W Q^-1 W' R^1/2``.
    Y is m x m where the Z of :func:`h2_blocks` is (n + m) x (n + m): half the unknowns of a train."""
    M = A @ Q - B @ W
    RW = R_half @ W
    return {"lyapunov": M + _t(M) + B1 @ B1.T, "cost": -bmat([[Y, RW], [_t(RW), Q]])}


def hinf_blocks(A, B, Q, W, gamma, B1, C1, D12, bmat, eye) -> dict:
    """The bounded-real LMI ``name -> block`` (must be negative definite): ``||T_zw||_inf < gamma``."""
    M = A @ Q - B @ W
    CQ = C1 @ Q - D12 @ W
    nw, nz = B1.shape[1], C1.shape[0]
    zeros = np.zeros((nw, nz))
    return {"bounded-real": bmat([[M + _t(M), B1, _t(CQ)], [B1.T, -gamma * eye(nw), zeros],
                                  [CQ, zeros.T, -gamma * eye(nz)]])}


def stacked_block(rows) -> np.ndarray:
    """``np.block`` of stacks of matrices: the leading axes broadcast (a plain matrix is a constant)."""
    rows = [[np.asarray(b) for b in row] for row in rows]
    lead = np.broadcast_shapes(*(b.shape[:-2] for row in rows for b in row))
    return np.concatenate([np.concatenate([np.broadcast_to(b, lead + b.shape[-2:]) for b in row], axis=-1)
                           for row in rows], axis=-2)


def _t(M):
    """The transpose of a matrix, a CVXPY expression, or every matrix of a stack."""
    return M.T if M.ndim <= 2 else np.swapaxes(M, -1, -2)


def output_feedback_terms(plant, X, Y, A_hat, B_hat, C_hat) -> tuple:
    """``(AA, XX, BB, CC)``: the closed loop's ``P A_cl``, ``P``, ``P B_cl`` and ``C_cl`` after the
    congruence, affine in the output-feedback unknowns (numpy; ``D_hat = 0``)::

        AA = [[A X + B2 C_hat, A], [A_hat, Y A + B_hat C2]]     XX = [[X, I], [I, Y]]
        BB = [[B1], [Y B1 + B_hat D21]]                          CC = [C1 X + D12 C_hat, C1]

    ``plant`` has ``A, B1, B2, C1, D12, C2, D21`` (:class:`.output.GeneralizedPlant`, ``D11 = 0``).
    The unknowns may be stacks of matrices (:class:`.clarabel.AffineLmi` with ``batched``).
    """
    eye = np.eye(plant.A.shape[0])
    AA = stacked_block([[plant.A @ X + plant.B2 @ C_hat, plant.A], [A_hat, Y @ plant.A + B_hat @ plant.C2]])
    XX = stacked_block([[X, eye], [eye, Y]])
    BB = stacked_block([[plant.B1], [Y @ plant.B1 + B_hat @ plant.D21]])
    CC = stacked_block([[plant.C1 @ X + plant.D12 @ C_hat, plant.C1]])
    return AA, XX, BB, CC


def output_hinf_blocks(plant, X, Y, A_hat, B_hat, C_hat, gamma) -> dict:
    """The bounded-real LMI of the closed loop (negative definite: ``||T_zw||_inf < gamma``)."""
    AA, _, BB, CC = output_feedback_terms(plant, X, Y, A_hat, B_hat, C_hat)
    nw, nz = BB.shape[-1], CC.shape[-2]
    zeros = np.zeros((nw, nz))
    return {"bounded-real": stacked_block([[AA + _t(AA), BB, _t(CC)], [_t(BB), -gamma * np.eye(nw), zeros],
                                           [CC, zeros.T, -gamma * np.eye(nz)]])}


def output_h2_blocks(plant, X, Y, A_hat, B_hat, C_hat, Z) -> dict:
    """``lyapunov`` must be <= 0 (``P^-1`` bounds the closed loop's controllability Gramian) and
    ``-cost`` <= 0: then ``||T_zw||_2^2 <= trace(Z)``."""
    AA, XX, BB, CC = output_feedback_terms(plant, X, Y, A_hat, B_hat, C_hat)
    nw = BB.shape[-1]
    return {"lyapunov": stacked_block([[AA + _t(AA), BB], [_t(BB), -np.eye(nw)]]),
            "cost": -stacked_block([[XX, _t(CC)], [CC, Z]])}
