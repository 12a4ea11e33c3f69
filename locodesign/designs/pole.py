"""The paper's designs and pole placement: open loop, output feedback, ``place``.

Output feedback is ``u = -g y`` with ``y = v1`` by default, so ``K = g C``.
The paper reads its gain (30.5) off a root locus "for minimum overshoot";
``gain = "max-damping"`` instead computes the gain that maximises the damping
of the least-damped oscillatory pair among stabilising gains.

With one input the gain that places a given set of poles is unique
(Ackermann); with several inputs scipy's ``place_poles`` spends the extra
freedom on eigenvector conditioning (Tits-Yang), and the conditioning it
reached is reported.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..design import Certificate, Design, LinearController, SolverInfo
from ..errors import ProblemError
from ..analysis.spectrum import match_poles, relative_pole_error
from ..analysis.modal import matrix_modal_table, rigid_tolerance
from ..model.plant import Plant
from .weights import parse_poles


def open_loop(plant: Plant, spec=None, box=None) -> Design:
    """No control: ``K = None``; the certificate is the plant's own eigenvalues."""
    return Design(name=getattr(spec, "name", "open-loop"), method="open-loop", plant=plant,
                  certificate=_eigen_certificate(plant.A))


def _eigen_certificate(A: np.ndarray, notes: str = "") -> Certificate:
    """Closed-loop eigenvalues recomputed in numpy: stable apart from rigid-body modes?"""
    table = matrix_modal_table(A)
    sa = table.spectral_abscissa
    return Certificate("eigenvalues", bool(sa < 0), {"spectral_abscissa": sa, "min_damping": table.min_damping},
                       0.0, notes or "numpy eigvals of A - BK; passed = every non-rigid mode has Re s < 0")


def least_damping(plant: Plant, C: np.ndarray, gains) -> tuple[np.ndarray, np.ndarray]:
    """For each output gain g: (min damping of the oscillatory pairs, spectral abscissa)
    of ``A - g B C`` (batched eigenvalues; a gain with no oscillatory pair scores 1)."""
    gains = np.atleast_1d(np.asarray(gains, dtype=float))
    BC = plant.B.sum(axis=1, keepdims=True) @ C
    eig = np.linalg.eigvals(plant.A[None] - gains[:, None, None] * BC[None])
    tol = rigid_tolerance(plant.A)
    moving = np.abs(eig) >= tol
    oscillatory = moving & (np.abs(eig.imag) > 1e-12 * np.abs(eig))
    zeta = np.where(oscillatory, -np.cos(np.angle(eig)), 1.0).min(axis=1)
    sa = np.where(moving, eig.real, -np.inf).max(axis=1)
    return zeta, sa


def max_damping_gain(plant: Plant, C: np.ndarray) -> tuple[float, float, int]:
    """The output gain that maximises the least damping, among stabilising gains.

    A log-spaced scan over nine decades finds the best basin (the damping
    curve can have several local maxima), then bounded Brent refines it.

    Returns
    -------
    gain, damping, evaluations
    """
    from scipy.optimize import minimize_scalar

    scale = 1.0 / np.abs(plant.B).max()  # gains of order M make a visible change
    gains = np.concatenate([[0.0], scale * np.logspace(-4, 5, 1801)])
    zeta, sa = least_damping(plant, C, gains)
    score = np.where(sa < 0, zeta, -np.inf)
    i = int(np.argmax(score))
    if not np.isfinite(score[i]):
        raise ProblemError("no output gain stabilises the plant", key="gain")
    lo, hi = gains[max(i - 1, 0)], gains[min(i + 1, len(gains) - 1)]
    res = minimize_scalar(lambda g: -least_damping(plant, C, g)[0][0], bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-10 * max(1.0, hi)})
    best = float(res.x) if -res.fun >= score[i] else float(gains[i])
    return best, float(least_damping(plant, C, best)[0][0]), len(gains) + int(res.nfev)


def output_feedback(plant: Plant, spec, box=None) -> Design:
    """``u = -gain * y``; ``spec.gain`` a number or ``"max-damping"``."""
    C = plant.output_matrix(spec.output)
    details = {"output": spec.output}
    start = time.perf_counter()
    if spec.gain == "max-damping":
        gain, zeta, evaluations = max_damping_gain(plant, C)
        # Check the optimum independently: no gain on a fine scan around it does better.
        around = np.linspace(0.5 * gain, 1.5 * gain, 2001)
        scan_best = float(least_damping(plant, C, around)[0].max())
        details.update(gain=gain, damping=zeta, scan_best_damping=scan_best)
        solver = SolverInfo("scan + scipy.optimize.minimize_scalar", "converged", evaluations,
                            time.perf_counter() - start)
    else:
        gain = float(spec.gain)
        details["gain"] = gain
        solver = None
    K = gain * np.ones((plant.n_inputs, 1)) @ C
    cert = _eigen_certificate(plant.A - plant.B @ K)
    if spec.gain == "max-damping":
        checks = dict(cert.checks, damping_shortfall=max(0.0, scan_best - zeta))
        cert = Certificate("eigenvalues", cert.passed and checks["damping_shortfall"] <= 1e-9, checks, 1e-9,
                           "closed-loop eigenvalues in numpy; no gain in [0.5 g, 1.5 g] (2001 points) is "
                           "better damped than g by more than the tolerance")
    return Design(name=spec.name, method=spec.method, plant=plant, K=K, solver=solver, certificate=cert,
                  details=details, output_feedback=_static_controller(plant, spec.output, gain))


def _static_controller(plant: Plant, output: str, gain: float) -> LinearController:
    """``u = -gain y`` as the output-feedback controller it is (measuring one output); its noise is
    that of [sensors] where the output is measured there, else 1e-4."""
    from ..model.sensors import Sensors

    sensors = plant.sensors
    if sensors is not None and output in sensors.measured:
        noise = sensors.sensor_noise[sensors.measured.index(output)]
        own = Sensors((output,), (noise,), sensors.process_noise)
    else:
        own = Sensors((output,))
    D = -gain * np.ones((plant.n_inputs, 1))
    return LinearController(A=np.zeros((0, 0)), B=np.zeros((0, 1)), C=np.zeros((plant.n_inputs, 0)), D=D,
                            sensors=own, kind="static")


def place(plant: Plant, spec, box=None) -> Design:
    """State feedback with the requested closed-loop poles.

    One input: the unique gain (scipy's ``place_poles``, method ``YT``, which is
    exact for a single input).  Several inputs: Tits-Yang eigenvector
    conditioning; the achieved condition number of the eigenvector matrix is
    reported in ``details["eigenvector_condition"]``.
    """
    from scipy.signal import place_poles

    requested = parse_poles(spec.poles, plant.n_states, plant.n_inputs, "poles")
    start = time.perf_counter()
    with warnings.catch_warnings():   # a YT that stops short is said in the solver status, not on stderr
        warnings.simplefilter("ignore", UserWarning)
        result = place_poles(plant.A, plant.B, requested, method="YT", rtol=1e-10, maxiter=yt_iterations(plant.n_states))
    elapsed = time.perf_counter() - start
    K = result.gain_matrix
    achieved = np.linalg.eigvals(plant.A - plant.B @ K)
    error = relative_pole_error(requested, achieved)
    _, V = np.linalg.eig(plant.A - plant.B @ K)
    details = {"requested_poles": requested, "achieved_poles": match_poles(requested, achieved),
               "relative_pole_error": error, "eigenvector_condition": float(np.linalg.cond(V))}
    cert = Certificate("eigenvalues", bool(error <= 1e-8), {"relative_pole_error": error}, 1e-8,
                       "numpy eigvals of A - BK matched to the requested poles")
    solver = SolverInfo("scipy.signal.place_poles (YT)", "converged" if result.rtol <= 1e-10 or plant.n_inputs == 1
                        else f"rtol {result.rtol:.2g}", int(result.nb_iter), elapsed)
    message = "" if cert.passed else (
        f"the achieved poles differ from the requested by {error:.2g} (relative, > 1e-8): placing "
        f"{plant.n_states} poles with {plant.n_inputs} input(s) is too ill-conditioned here (eigenvector "
        f"condition {details['eigenvector_condition']:.2g}); lqr or an LMI region design places a region instead")
    return Design(name=spec.name, method=spec.method, plant=plant, K=K, solver=solver, certificate=cert,
                  details=details, status="ok" if cert.passed else "failed", message=message)


def yt_iterations(n_states: int) -> int:
    """Tits-Yang sweeps: 100 up to 40 states; one sweep costs O(n^4) (60 s for 200 states), so a
    larger model gets a bounded few, and its achieved poles are checked all the same."""
    return 100 if n_states <= 40 else 2
