"""Weights, limits and poles as the design functions take them: numpy in, numpy out, no pydantic.

The problem loader calls the same functions at load time to check the file,
with the key path of the problem file, so a bad Q or pole list is refused
before any design runs; a design built in Python gets the same checks.
"""

from __future__ import annotations

import math

import numpy as np

from .. import limits
from ..errors import ProblemError, clip


def weight_matrix(value, size: int, key: str, positive: bool) -> np.ndarray:
    """A weight given as a scalar, a diagonal list or a full matrix -> ``(size, size)``.

    ``positive`` asks for positive definite (R); otherwise positive semidefinite (Q).
    """
    if isinstance(value, list) and value and isinstance(value[0], list):
        for i, row in enumerate(value):   # a ragged matrix: name the row, before numpy refuses it
            if not isinstance(row, list) or len(row) != len(value[0]):
                raise ProblemError(f"row {i} has {len(row) if isinstance(row, list) else 1} entries, row 0 has "
                                   f"{len(value[0])}: a matrix needs rows of equal length", key=key)
    try:
        W = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError("expected a number, a list (the diagonal) or a list of equal rows", key=key) from None
    if not np.all(np.isfinite(W)):
        raise ProblemError("every entry must be finite", key=key)
    if W.ndim == 0:
        W = W * np.eye(size)
    elif W.ndim == 1:
        if len(W) != size:
            raise ProblemError(f"diagonal has {len(W)} entries, expected {size}", key=key)
        W = np.diag(W)
    elif W.shape != (size, size):
        raise ProblemError(f"is {W.shape[0]}x{W.shape[1]}, expected {size}x{size}", key=key)
    if not np.allclose(W, W.T, rtol=0, atol=1e-12 * max(1.0, np.abs(W).max())):
        raise ProblemError("must be symmetric", key=key)
    eig_min = np.linalg.eigvalsh(W).min()
    if positive and not eig_min > 0:
        raise ProblemError(f"must be positive definite (smallest eigenvalue {eig_min:.3g})", key=key)
    if not positive and eig_min < -1e-12 * max(1.0, np.abs(W).max()):
        raise ProblemError(f"must be positive semidefinite (smallest eigenvalue {eig_min:.3g})", key=key)
    return W


def per_unit(value, n_inputs: int, key: str) -> np.ndarray:
    """A limit given as one number or one per powered unit -> an array of ``n_inputs``."""
    v = np.atleast_1d(np.asarray(value, dtype=float))
    if v.shape == (1,):
        return np.full(n_inputs, float(v[0]))
    if v.shape != (n_inputs,):
        expected = "1 (one powered unit)" if n_inputs == 1 else f"1 or {n_inputs} (one per powered unit)"
        raise ProblemError(f"has {v.size} entries, expected {expected}", key=key)
    return v


def per_coupler(value, n_couplers: int, key: str) -> np.ndarray:
    """A coupler force limit given as one number or one per coupler -> an array of ``n_couplers``, finite."""
    v = np.atleast_1d(np.asarray(value, dtype=float))
    if v.shape == (1,):
        v = np.full(n_couplers, float(v[0]))
    elif v.shape != (n_couplers,):
        expected = "1 (one coupler)" if n_couplers == 1 else f"1 or {n_couplers} (one per coupler)"
        raise ProblemError(f"has {v.size} entries, expected {expected}", key=key)
    if not np.all(np.isfinite(v)):
        raise ProblemError(f"must be finite, got {v.tolist()}", key=key)
    return v


def parse_poles(values, n_states: int, n_inputs: int, key: str = "poles") -> np.ndarray:
    """Poles from numbers and strings like ``"-0.3+0.4j"``, checked for ``place``.

    Raises
    ------
    ProblemError
        Wrong count, a pole that is not finite or larger than
        ``MAX_POLE_MAGNITUDE``, a complex pole without its conjugate, or a
        pole repeated more than ``n_inputs`` (rank B) times.
    """
    poles = []
    for i, v in enumerate(values):
        try:
            p = complex(v.replace(" ", "").replace("i", "j")) if isinstance(v, str) else complex(v)
        except (TypeError, ValueError):
            raise ProblemError(f"entry {i} ({clip(repr(v), 40)}) is not a number or a complex like '-0.3+0.4j'",
                               key=key) from None
        if not (math.isfinite(p.real) and math.isfinite(p.imag)):
            raise ProblemError(f"entry {i} ({clip(repr(v), 40)}) is not finite", key=key)
        if abs(p) > limits.MAX_POLE_MAGNITUDE:
            raise ProblemError(f"entry {i} has |s| = {abs(p):.3g} 1/s, more than the {limits.MAX_POLE_MAGNITUDE:g} "
                               "allowed", key=key)
        poles.append(p)
    poles = np.array(poles, dtype=complex)
    if len(poles) != n_states:
        raise ProblemError(f"has {len(poles)} poles, expected {n_states} (one per state)", key=key)

    def same(a, b):   # equal to roundoff of their own size, not of the largest pole's
        return np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))

    for p in poles[np.abs(poles.imag) > 0]:
        if not np.any(same(poles, np.conj(p))):
            raise ProblemError(f"complex pole {p} has no conjugate {np.conj(p)}", key=key)
    for p in poles:
        count = int(np.sum(same(poles, p)))
        if count > n_inputs:
            raise ProblemError(f"pole {p} repeated {count} times; at most rank(B) = {n_inputs} allowed", key=key)
    return poles


def state_weight(plant, value, key: str = "Q") -> np.ndarray:
    """A state weight given on the full state, in the coordinates ``plant`` has.

    On a :class:`~locodesign.model.sensors.RelativePlant` (position-blind sensors) the weight
    must not weight the train's position (``Q r = 0``); it is then ``T^+' Q T^+`` on z.
    """
    full = getattr(plant, "full", None)
    if full is None:
        return weight_matrix(value, plant.n_states, key, positive=False)
    Q = weight_matrix(value, full.n_states, key, positive=False)
    r = np.asarray(full.rigid_direction)
    if np.abs(Q @ r).max() > 1e-12 * max(1.0, np.abs(Q).max()):
        raise ProblemError("weights the train's absolute position, which the sensors cannot see: weight "
                           "deflections and velocities only (e.g. [[q, 0, -q, 0], [0, a, 0, 0], [-q, 0, q, 0], "
                           "[0, 0, 0, b]] on the paper's train)", key=key)
    return plant.T_pinv.T @ Q @ plant.T_pinv


def lqr_weights(plant, spec) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` from a spec's ``Q``, ``R`` and ``output_weights`` (``w C_y' C_y`` per named output),
    in the plant's coordinates (see :func:`state_weight`); default Q = I."""
    n, m = plant.n_states, plant.n_inputs
    output_weights = getattr(spec, "output_weights", None) or {}
    Q = np.eye(n) if spec.Q is None and not output_weights else np.zeros((n, n))
    if spec.Q is not None:
        Q = state_weight(plant, spec.Q, "Q")
    for output, w in output_weights.items():
        C = plant.output_matrix(output)
        Q = Q + w * C.T @ C
    return Q, weight_matrix(spec.R, m, "R", positive=True)
