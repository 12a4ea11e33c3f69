"""The common evaluator: the same tables, responses and metrics for every design.

:func:`evaluate` takes any :class:`~locodesign.design.Design` and returns an
:class:`Evaluation`: the modal table (MATLAB ``damp`` semantics, see
:mod:`locodesign.modal`), the impulse, step and initial-condition responses
of v1, coupler deflection and force, the Bode data of the closed loop and of
the loop broken at the input, the output root locus, and metrics that stay
meaningful with the rigid-body mode:

- settling times are measured on v1 and the coupler deflection (never on
  absolute position), to ``band`` of their peak, around their exact final
  value (the rigid-body projection, :func:`locodesign.simulate.final_value`);
- spectral abscissa and minimum damping exclude rigid-body modes (their count
  is reported as ``rigid_body_modes``);
- control energy ``int F^2 dt`` is integrated exactly (Van Loan).

Sample grids are bounded whatever the poles (:mod:`locodesign.limits`): the
plotted responses have at most ``MAX_RESPONSE_SAMPLES`` samples and the
metric grid at most :func:`~locodesign.limits.metric_samples`.  When the
fastest mode is faster than such a grid resolves, peaks are still refined
between samples (``expm``), and settling times come from the modal envelope
(:func:`~locodesign.simulate.envelope_settling_time`), which no oscillation
between samples can escape; the step used is reported as ``metric_step_s``.

Responses and metrics of an MPC design come from its closed-loop simulation;
its modal table is that of the linear gain it applies when no limit is active.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.linalg import expm

from . import limits
from .design import Design, readonly
from .frequency import Margins, RootLocus, default_omega, frequency_response, loop_margins, root_locus
from .modal import ModalTable, rigid_tolerance
from .plant import Plant
from .simulate import envelope_settling_time, final_value, peak_abs, propagate, quadratic_integrals, settling_time

RESOLVED = 0.05   # h |s| of the fastest mode at or below which a grid resolves it (20 samples per radian)


@dataclass(frozen=True)
class Response:
    """A sampled response: time (s), states, force F (N), v1 (m/s), deflection x1 - x2 (m)."""

    t: np.ndarray
    x: np.ndarray
    F: np.ndarray
    v1: np.ndarray
    deflection: np.ndarray

    def __post_init__(self):
        for name in ("t", "x", "F", "v1", "deflection"):
            object.__setattr__(self, name, readonly(getattr(self, name)))


@dataclass(frozen=True)
class FrequencyData:
    """Bode data: closed loop from a force disturbance on the engine to v1 and to
    the deflection, and the loop ``L = K (sI - A)^-1 B`` (``None`` without feedback)."""

    omega: np.ndarray
    to_v1: np.ndarray
    to_deflection: np.ndarray
    loop: np.ndarray | None


@dataclass(frozen=True)
class Evaluation:
    """Everything the report shows for one design."""

    name: str
    method: str
    status: str
    K: np.ndarray | None
    modal: ModalTable | None
    responses: Mapping[str, Response] = field(default_factory=dict)
    frequency: FrequencyData | None = None
    root_locus: RootLocus | None = None
    margins: Margins | None = None
    metrics: Mapping[str, float] = field(default_factory=dict)
    design: Design | None = None


def evaluate(design: Design, plant: Plant | None = None, x0=None, t_final: float = 60.0,
             band: float = 0.02, dt: float | None = None, detail: bool = True) -> Evaluation:
    """Evaluate a design on ``plant`` (default: the plant it was designed for).

    Parameters
    ----------
    design : Design
    plant : Plant, optional
        Evaluate on another plant (e.g. other mu, k) with the same gain.
    x0 : array_like, optional
        Initial state of the regulation response (default: the impulse state ``B``).
    t_final : float
        Length of the plotted responses, s.
    band : float
        Settling band as a fraction of the peak deviation (0.02 = 2 %).
    dt : float, optional
        Sample time of the plotted responses (default: t_final/1500 or finer).
    detail : bool
        Also compute Bode data and the root locus (the report needs them; sweeps do not).

    Returns
    -------
    Evaluation
    """
    plant = plant or design.plant
    if design.status != "ok":
        return Evaluation(design.name, design.method, design.status, design.K, None, design=design)
    x0 = np.asarray(plant.B[:, 0] if x0 is None else x0, dtype=float)
    modal = design.modal_table(plant)
    if design.controller is not None:
        responses, metrics = _simulated_responses(design, plant, x0, t_final, band)
    else:
        responses, metrics = _linear_responses(design, plant, x0, t_final, band, dt, modal)
    metrics.update(spectral_abscissa=modal.spectral_abscissa, min_damping=modal.min_damping,
                   rigid_body_modes=float(modal.rigid_body_modes))
    # A sampled-data design's gain acts on the ZOH model: no continuous loop to break.
    margins = loop_margins(plant.A, plant.B, design.K) if design.K is not None and design.dt is None else None
    if margins is not None:
        metrics.update(gain_margin_db=margins.gain_margin_db, phase_margin_deg=margins.phase_margin_deg)
    freq = locus = None
    if detail:
        freq = _frequency_data(design, plant) if design.dt is None else None
        locus = root_locus(plant.A, plant.B[:, :1], plant.C)
    return Evaluation(design.name, design.method, design.status, design.K, modal, responses, freq, locus, margins,
                      metrics, design)


def _response(plant: Plant, K, t, X, F=None) -> Response:
    if F is None:
        F = np.zeros((len(t), plant.n_inputs)) if K is None else -X @ np.asarray(K).T
    return Response(t, X, F, X @ plant.C[0], X @ (plant.deflection_matrix[0] if plant.n_units > 1 else
                                                  np.zeros(plant.n_states)))


def _plot_grid(A, t_final, dt):
    """Samples of the plotted responses: 1500 or enough for the fastest pole, at most
    ``MAX_RESPONSE_SAMPLES`` (a given ``dt`` was checked against that cap)."""
    if dt is None:
        w = np.abs(np.linalg.eigvals(A)).max()
        dt = min(t_final / 1500, 0.1 / max(w, 1e-12))
        dt = max(dt, t_final / limits.MAX_RESPONSE_SAMPLES)
    n = min(int(np.floor(t_final / dt + 1e-9)), limits.MAX_RESPONSE_SAMPLES) + 1
    return np.arange(n) * dt, dt


def _metric_horizon(modal: ModalTable, t_final: float, A) -> tuple[float, float]:
    """Horizon long enough for the slowest mode to decay (e^-12), and a step that
    resolves the fastest; capped so that a nearly marginal mode cannot blow up,
    and at most :func:`~locodesign.limits.metric_samples` samples."""
    sigma = modal.spectral_abscissa
    T = t_final if not sigma < 0 else max(t_final, 12.0 / -sigma)
    T = min(T, 200.0 * t_final)
    w = modal.frequency[modal.moving]
    w_max = w.max() if len(w) else 1.0
    h = min(T / 4000, RESOLVED / w_max)
    h = max(h, T / (limits.metric_samples(len(A)) - 1))
    return T, h


def _linear_responses(design, plant, x0, t_final, band, dt, modal):
    K = design.K
    A = design.closed_loop_A(plant)
    t, h = _plot_grid(A, t_final, dt)
    Phi = expm(A * h)
    B0 = plant.B[:, 0]
    impulse = propagate(Phi, B0, len(t))
    initial = propagate(Phi, x0, len(t))
    # Unit force step on the engine: x' = A x + B0, from rest, by the augmented exponential.
    aug = np.zeros((plant.n_states + 1, plant.n_states + 1))
    aug[:-1, :-1] = A
    aug[:-1, -1] = B0
    step = propagate(expm(aug * h), np.r_[np.zeros(plant.n_states), 1.0], len(t))[:, :-1]
    responses = {name: _response(plant, K, t, X) for name, X in
                 (("impulse", impulse), ("step", step), ("initial", initial))}

    # Metrics on a horizon long enough to see the slowest mode settle.
    T, hm = _metric_horizon(modal, t_final, A)
    n_m = min(int(np.ceil(T / hm)), limits.metric_samples(len(A)) - 1) + 1
    tm = np.arange(n_m) * hm
    Xm = propagate(expm(A * hm), B0, n_m)
    metrics = {}
    tol = rigid_tolerance(A)
    unstable = modal.spectral_abscissa > 0
    w = modal.frequency[modal.moving]
    coarse = len(w) > 0 and hm * w.max() > RESOLVED
    for label, C in (("v1", plant.C), ("deflection", plant.deflection_matrix[:1])):
        if C.shape[0] == 0:
            continue
        y = Xm @ C[0]
        yf = None if unstable else final_value(A, B0, C, tol)
        if yf is None:
            value = float("inf")
        elif coarse:
            value = envelope_settling_time(A, B0, C[0], float(yf[0]), band, tm, y, tol)
        else:
            value = settling_time(tm, y, float(yf[0]), band)
        metrics[f"settling_time_{label}"] = value
    metrics["peak_deflection"] = max((peak_abs(A, tm, Xm, c) for c in plant.deflection_matrix), default=0.0)
    if K is None:
        metrics.update(peak_force=0.0, control_energy=0.0)
    else:
        metrics["peak_force"] = max(peak_abs(A, tm, Xm, row) for row in K)
        Md = quadratic_integrals(A, K.T @ K, hm)
        metrics["control_energy"] = float(np.einsum("ti,ij,tj->", Xm[:-1], Md, Xm[:-1]))
    metrics["metric_horizon_s"] = float(T)
    metrics["metric_step_s"] = float(hm)
    return responses, metrics


def _simulated_responses(design, plant, x0, t_final, band):
    """Responses of a controller that is not a fixed gain (MPC), by closed-loop simulation.

    Regulation: the impulse starts at ``B`` (v1 = 1/M1), the step from rest with a
    unit force on the engine, "initial" at ``x0``.  Speed task: the impulse and the
    step start at the cruise, "initial" is the task itself (from rest to v_ref).
    Metrics come from the impulse (regulation) or from the task run (speed).
    """
    policy = design.controller
    B0 = plant.B[:, 0]
    rest = np.zeros(plant.n_states)
    base = rest if policy.v_ref is None else policy.cruise_state
    responses, runs = {}, {}
    for name, start, disturbance in (("impulse", base + B0, 0.0), ("step", base, 1.0),
                                     ("initial", policy.task_start(x0), 0.0)):
        run = policy.simulate(plant, start, t_final, disturbance=disturbance)
        if not run.ok:
            raise RuntimeError(f"{name} run: {run.message}")
        runs[name] = run
        responses[name] = _response(plant, None, run.t, run.x, run.F)
    if policy.v_ref is None:
        r, v_final, d_final = responses["impulse"], 0.0, 0.0
    else:
        r, v_final, d_final = responses["initial"], policy.v_ref, float(policy.cruise_state[0] - policy.cruise_state[2])
    metrics = {
        "settling_time_v1": settling_time(r.t, r.v1, v_final, band),
        "settling_time_deflection": settling_time(r.t, r.deflection, d_final, band),
        "peak_deflection": float(np.abs(r.deflection).max()),
        "peak_force": float(np.abs(r.F).max()),
        # F is held between samples, so the integral of F^2 is a plain sum.
        "control_energy": float(np.sum(r.F[:-1] ** 2) * (r.t[1] - r.t[0])),
        "metric_horizon_s": float(r.t[-1]),
        "max_force_violation": max(run.force_violation for run in runs.values()),
        "max_constraint_violation": max(run.max_violation for run in runs.values()),
        "median_solve_time_s": float(np.median(np.concatenate([run.solve_time for run in runs.values()]))),
    }
    return responses, metrics


def _frequency_data(design, plant):
    A = design.closed_loop_A(plant)
    omega = default_omega(plant.A, 600)
    B0 = plant.B[:, :1]
    to_v1 = frequency_response(A, B0, plant.C, omega)[:, 0, 0]
    to_def = (frequency_response(A, B0, plant.deflection_matrix[:1], omega)[:, 0, 0] if plant.n_units > 1
              else np.zeros_like(to_v1))
    loop = None
    if design.K is not None and plant.n_inputs == 1:
        loop = frequency_response(plant.A, plant.B, design.K, omega)[:, 0, 0]
    return FrequencyData(readonly(omega), readonly(to_v1), readonly(to_def), readonly(loop))
