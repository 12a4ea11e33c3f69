"""Observers: a state-feedback design on the plant's sensors (``observer = "kalman"`` or ``{ poles }``).

The controller estimates what the sensors can see -- the full state when a
sensor sees the train's position, else the relative coordinates
``z = [deflections, velocities]`` (:mod:`locodesign.model.sensors`) -- and
applies the state feedback to the estimate:

    z_hat' = A_z z_hat + B_z u + L (y - C_z z_hat),    u = -K_z z_hat,    K = K_z T.

``L`` is the steady-state Kalman gain of the noise intensities (process noise
``q`` on every unit's force, sensor noise ``V``): ``L = P C_z' V^-1`` with
``A_z P + P A_z' - P C_z' V^-1 C_z P + q E_z E_z' = 0`` (the dual of LQR, solved
by the same SLICOT routine as python-control's ``lqe``); or the gain that
places the observer poles.  By the separation principle the closed loop's
poles are those of ``A - BK`` and of ``A_z - L C_z``: the certificate checks
that, the dual Riccati residual, and the state feedback's own certificate.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..analysis.riccati import riccati_gain
from ..analysis.spectrum import relative_pole_error
from ..design import Certificate, Design, LinearController
from ..errors import ProblemError
from ..model.sensors import Coordinates, uses_position
from .weights import parse_poles

SEPARATION_TOL = 1e-8   # relative: closed-loop poles against the union of controller and observer poles
KALMAN_TOL = 1e-8       # relative residual of the dual Riccati equation


def kalman_gain(A, C, W, V) -> tuple[np.ndarray, np.ndarray]:
    """``(L, P)`` of the steady-state Kalman filter of ``x' = A x + w``, ``y = C x + v``
    with intensities ``W`` and ``V``: the LQR of the dual system (python-control's ``lqe``).

    Examples
    --------
    >>> L, P = kalman_gain(np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([[1.0, 0.0]]), np.eye(2), np.eye(1))
    >>> L.shape, bool(np.all(np.linalg.eigvals(np.array([[0.0, 1.0], [0.0, -1.0]]) - L @ [[1.0, 0.0]]).real < 0))
    ((2, 1), True)
    """
    K_dual, P = riccati_gain(np.asarray(A).T, np.asarray(C).T, np.asarray(W), np.asarray(V))
    return K_dual.T, P


def kalman_residual(A, C, W, V, P) -> float:
    """Relative residual of ``A P + P A' - P C' V^-1 C P + W = 0``."""
    quad = P @ C.T @ np.linalg.solve(V, C @ P)
    residual = A @ P + P @ A.T - quad + W
    return float(np.linalg.norm(residual) / max(np.linalg.norm(W) + np.linalg.norm(quad), 1e-300))


def with_observer(design: Design, observer) -> Design:
    """The state-feedback ``design`` on its plant's sensors, through an observer.

    Parameters
    ----------
    design : Design
        An ok state-feedback design (``u = -K x``) whose plant has ``sensors``.
    observer : "kalman" or spec with ``poles``
        The steady-state Kalman filter, or the observer poles (one per estimated state).

    Raises
    ------
    ProblemError
        The sensors do not see the train's position but K uses it; the observer poles are
        malformed; the sensors leave a mode undetectable.
    """
    plant = design.plant
    sensors = plant.sensors
    if design.status != "ok" or design.K is None:
        return design
    if sensors is None:
        raise ProblemError("an observer needs [sensors] (what it measures)", key="observer")
    coords = Coordinates.for_sensors(plant, sensors)
    if coords.relative and uses_position(plant, design.K):
        raise ProblemError(f"{design.method} feeds back the train's absolute position, which the sensors "
                           f"{list(sensors.measured)} cannot see (only odometry, x<i>, does): measure a position or "
                           "give a design that weights no absolute position (e.g. Q on deflections and velocities, "
                           "or a pole at 0 for the rigid-body mode)", key="observer")
    Cy = sensors.C(plant)
    A_z, B_z, C_z, E_z = coords.model(plant, Cy)
    K_z = np.asarray(design.K) @ coords.T_pinv
    checks, notes = {}, []
    if observer == "kalman":
        W_z, V = sensors.process_noise * E_z @ E_z.T, sensors.V
        try:
            L, P = kalman_gain(A_z, C_z, W_z, V)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise ProblemError(f"no Kalman filter from the sensors {list(sensors.measured)}: a mode of the plant is "
                               f"not detectable from them ({e})", key="observer") from None
        checks["kalman_residual"] = kalman_residual(A_z, C_z, W_z, V, P)
        notes.append(f"the Kalman gain's dual Riccati residual <= {KALMAN_TOL:g}")
        details = {"observer": "kalman", "observer_gain": L}
    else:
        from scipy.signal import place_poles

        requested = parse_poles(observer.poles, A_z.shape[0], C_z.shape[0], "observer.poles")
        L = place_poles(A_z.T, C_z.T, requested, method="YT", rtol=1e-10, maxiter=100).gain_matrix.T
        checks["observer_pole_error"] = relative_pole_error(requested, np.linalg.eigvals(A_z - L @ C_z))
        notes.append(f"the observer poles against the requested ones (relative {SEPARATION_TOL:g})")
        details = {"observer": "poles", "observer_requested_poles": requested, "observer_gain": L}
    observer_poles = np.linalg.eigvals(A_z - L @ C_z)
    controller = LinearController(A=A_z - B_z @ K_z - L @ C_z, B=L, C=-K_z, D=np.zeros((plant.n_inputs, len(Cy))),
                                  sensors=sensors, kind="observer")
    # Separation: the closed loop's poles are the state feedback's and the observer's.
    closed = np.linalg.eigvals(controller.closed_loop(plant)[0])
    expected = np.concatenate([np.linalg.eigvals(plant.A - plant.B @ design.K), observer_poles])
    checks["separation_error"] = relative_pole_error(expected, closed)
    checks["observer_spectral_abscissa"] = float(observer_poles.real.max())
    notes.append(f"closed-loop poles = state-feedback poles and observer poles (relative {SEPARATION_TOL:g}); "
                 "the observer stable")
    passed = (checks["separation_error"] <= SEPARATION_TOL and checks["observer_spectral_abscissa"] < 0
              and checks.get("kalman_residual", 0.0) <= KALMAN_TOL
              and checks.get("observer_pole_error", 0.0) <= SEPARATION_TOL)
    own = design.certificate
    certificate = Certificate(
        kind=f"{own.kind}+observer" if own is not None else "observer",
        passed=bool(passed and (own is None or own.passed)),
        checks=dict(own.checks if own is not None else {}, **checks),
        tolerance=own.tolerance if own is not None else SEPARATION_TOL,
        notes=((own.notes + "; ") if own is not None else "") + "observer: " + "; ".join(notes))
    details = dict(design.details, **details, observer_poles=observer_poles,
                   estimated=("deflections and velocities" if coords.relative else "the full state"))
    status = "ok" if certificate.passed else "failed"
    message = "" if certificate.passed else "the observer-based controller fails its numpy re-check"
    return replace(design, output_feedback=controller, certificate=certificate, details=details, status=status,
                   message=message or design.message)
