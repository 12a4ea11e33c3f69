"""The common evaluator: the same tables, responses and metrics for every design.

:func:`evaluate` takes any :class:`~locodesign.design.Design` and returns an
:class:`Evaluation`: the modal table (MATLAB ``damp`` semantics, see
:mod:`locodesign.analysis.modal`), the impulse, step and initial-condition responses
of v1, coupler deflection and force, the Bode data of the closed loop and of
the loop broken at the input, the output root locus, and metrics that stay
meaningful with the rigid-body mode:

- settling times are measured on v1 and the coupler deflection (never on
  absolute position), to ``band`` of their peak, around their exact final
  value (the rigid-body projection, :func:`locodesign.analysis.simulate.final_value`);
- spectral abscissa and minimum damping exclude rigid-body modes (their count
  is reported as ``rigid_body_modes``);
- control energy ``int F^2 dt`` is integrated exactly (Van Loan).

The metrics of linear designs come from :mod:`locodesign.analysis.metrics`, the
one implementation the sweep uses too (exact between samples, so the grid does
not matter).  Sample grids are bounded whatever the poles (:mod:`locodesign.limits`):
the plotted responses have at most ``MAX_RESPONSE_SAMPLES`` samples and the
metric grid at most :func:`~locodesign.limits.metric_samples`; the step used is
reported as ``metric_step_s``.

Responses and metrics of an MPC design come from its closed-loop simulation;
its modal table is that of the linear gain it applies when no limit is active.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping

import numpy as np
from scipy.linalg import expm, matrix_balance

from . import limits
from .design import Design, readonly
from .errors import DesignError
from .notebook import dataframe, html_table, number_text
from .threads import one_blas_thread
from .analysis.frequency import Margins, RootLocus, default_omega, frequency_response, loop_margins, root_locus
from .analysis.metrics import extremes, impulse_metrics, metric_grid, sample
from .analysis.modal import ModalTable, rigid_tolerance
from .analysis.simulate import propagate, quadratic_integrals, settling_time
from .model.plant import Plant
from .mpc.closed_loop import LIMIT_TOL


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
class CouplerForces:
    """The largest (tension, > 0) and smallest (compression, < 0) force of every coupler along the
    run the metrics come from (``run``: a response name), N.

    ``exact``: exact between samples (a linear loop, :func:`~locodesign.analysis.metrics.extremes`),
    or taken at the samples of a sampled-data run (MPC: where its limits are imposed).
    """

    run: str
    max: np.ndarray
    min: np.ndarray
    exact: bool

    def __post_init__(self):
        for name in ("max", "min"):
            object.__setattr__(self, name, readonly(np.asarray(getattr(self, name), dtype=float)))

    def metrics(self) -> dict[str, float]:
        """``peak_tension`` and ``peak_compression`` (>= 0, N) over every coupler."""
        return {"peak_tension": float(max(0.0, self.max.max())), "peak_compression": float(max(0.0, -self.min.min()))}

    def as_dict(self) -> dict:
        return {"run": self.run, "exact": self.exact, "max": self.max.tolist(), "min": self.min.tolist()}


@dataclass(frozen=True, kw_only=True)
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
    message: str = ""
    task: tuple = ()
    timings: Mapping[str, float] = field(default_factory=dict)
    coupler_forces: CouplerForces | None = None
    route: Any = None
    """The run over the route on the nonlinear train (:class:`~locodesign.analysis.route_run.RouteRun`),
    when the problem has one."""

    @property
    def reason(self) -> str:
        """Why the status is not ok, in words (empty when ok)."""
        return self.message or (self.design.message if self.design is not None else "")

    # The metrics a one-line repr shows (all of them are in .metrics, docs/metrics.md).
    HEADLINE = ("spectral_abscissa", "min_damping", "settling_time_v1", "peak_deflection", "peak_force")

    def __repr__(self) -> str:
        shown = ", ".join(f"{m}={number_text(self.metrics[m])}" for m in self.HEADLINE if m in self.metrics)
        return f"Evaluation({self.name!r}, method={self.method!r}, status={self.status!r}" + \
            (f", {shown}" if shown else "") + ")"

    def _repr_html_(self) -> str:
        parts = [html_table(["", ""], self.design.summary_rows() if self.design is not None else
                            [["method", self.method], ["status", self.status]], f"design {self.name}")]
        if self.metrics:
            parts.append(html_table(["metric", "value"], [[m, v] for m, v in self.metrics.items()],
                                    "metrics (docs/metrics.md)"))
        if self.modal is not None:
            parts.append(self.modal._repr_html_())
        return "".join(parts)

    def to_dataframe(self):
        """The metrics as a one-column table (index: metric, column: the design's name); needs pandas."""
        return dataframe({self.name: [float(v) for v in self.metrics.values()]}, index=list(self.metrics))


@one_blas_thread
def evaluate(design: Design, plant: Plant | None = None, x0=None, t_final: float = 60.0,
             band: float = 0.02, dt: float | None = None, detail: bool = True, grade: float = 0.0,
             box=None, progress=None, train=None) -> Evaluation:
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
    grade : float
        A constant uphill grade (rise over run) in the closed-loop runs of MPC designs,
        unknown to their models.
    box : Box, optional
        Where a speed task is also run at every vertex; status ``"missed"`` when v1 does
        not reach v_ref at a vertex where the force limits can hold it.
    progress : callable, optional
        ``progress(done, total)`` in closed-loop steps, for the runs of an MPC design.
    train : NonlinearTrain, optional
        Also drive the design over ``train.route`` on this nonlinear train
        (:func:`locodesign.analysis.route_run.run_route`): its ``route_*`` metrics join the others,
        and a run that is not ok (``"speed-limit"``, ``"missed"``, ``"failed"``) is the status.

    Returns
    -------
    Evaluation
    """
    plant = plant or design.plant
    if design.status != "ok":
        return Evaluation(name=design.name, method=design.method, status=design.status, K=design.K, modal=None,
                          design=design)
    x0 = np.asarray(plant.B[:, 0] if x0 is None else x0, dtype=float)
    modal = design.modal_table(plant)
    status, message, task, timings = design.status, "", (), {}
    if design.controller is not None:
        responses, metrics, timings, (missed, limited), task, metrics_where = _simulated_responses(
            design, plant, x0, t_final, band, grade, box, progress)
        couplers = _sampled_coupler_forces(plant, responses, "impulse" if design.controller.v_ref is None
                                           else "initial")
        if missed:
            status, message = "missed", "speed task missed: " + "; ".join(missed)
        exceeded = metrics.get("coupler_excess", 0.0)
        if exceeded > LIMIT_TOL:   # a promise the design makes, like the speed task: not ok when broken
            status = "limit exceeded"
            message = "; ".join(filter(None, [f"coupler limit exceeded by {exceeded:.3g} N "
                                              f"({metrics_where.get('coupler_excess', '')})", message]))
        if limited:   # no controller within the limits could have: said, but not held against the design
            message = "; ".join(filter(None, [message, "the limits cannot do the speed task " + "; ".join(limited)]))
    else:
        responses, metrics, couplers = _linear_responses(design, plant, x0, t_final, band, dt, modal)
    if couplers is not None:
        metrics.update(couplers.metrics())
    metrics.update(spectral_abscissa=modal.spectral_abscissa, min_damping=modal.min_damping,
                   rigid_body_modes=float(modal.rigid_body_modes))
    # A sampled-data design's gain acts on the ZOH model: no continuous loop to break.
    margins = None
    if design.output_feedback is not None:
        margins = loop_margins(*design.output_feedback.loop(plant))
    elif design.K is not None and design.dt is None:
        margins = loop_margins(plant.A, plant.B, design.K)
    if margins is not None:
        metrics.update(gain_margin_db=margins.gain_margin_db, phase_margin_deg=margins.phase_margin_deg)
    route = None
    if train is not None:
        from .analysis.route_run import drives, run_route

        if drives(design):
            route = run_route(design, train, progress)
            metrics.update(route.metrics)
            if route.status != "ok":
                status = status if status != "ok" else route.status
                message = "; ".join(filter(None, [message, f"route: {route.message}"]))
    freq = locus = None
    if detail:
        freq = _frequency_data(design, plant) if design.dt is None else None
        locus = _plant_root_locus(plant)
    return Evaluation(name=design.name, method=design.method, status=status, K=design.K, modal=modal,
                      responses=responses, frequency=freq, root_locus=locus, margins=margins, metrics=metrics,
                      design=design, message=message, task=tuple(task), timings=timings, coupler_forces=couplers,
                      route=route)


@lru_cache(maxsize=8)
def _plant_root_locus(plant: Plant) -> RootLocus:
    """The plant's output root locus from the first powered unit's force to v1: the same for every
    design of a report, so computed once per plant (a 200-state train takes seconds)."""
    locus = root_locus(plant.A, plant.B[:, :1], plant.C)
    return RootLocus(readonly(locus.gains), readonly(locus.poles), readonly(locus.zeros))


def _response(plant: Plant, K, t, X, F=None) -> Response:
    """A response of the plant's states (the first ``n`` columns of X; a dynamic controller's own
    states follow them) with the force it applies: ``-K x`` or, given, ``F``."""
    n = plant.n_states
    X = np.asarray(X)
    if F is None:
        F = np.zeros((len(t), plant.n_inputs)) if K is None else -X[:, :n] @ np.asarray(K).T
    x = X[:, :n]
    return Response(t, x, F, x @ plant.C[0], x @ (plant.deflection_matrix[0] if plant.n_units > 1 else
                                                  np.zeros(n)))


def _plot_grid(A, t_final, dt):
    """Samples of the plotted responses: 1500 or enough for the fastest pole, at most
    ``MAX_RESPONSE_SAMPLES`` (a given ``dt`` was checked against that cap)."""
    if dt is None:
        w = np.abs(np.linalg.eigvals(A)).max()
        dt = min(t_final / 1500, 0.1 / max(w, 1e-12))
        dt = max(dt, t_final / limits.MAX_RESPONSE_SAMPLES)
    n = min(int(np.floor(t_final / dt + 1e-9)), limits.MAX_RESPONSE_SAMPLES) + 1
    return np.arange(n) * dt, dt


def _linear_responses(design, plant, x0, t_final, band, dt, modal):
    """Responses and metrics of a linear controller: a state feedback or an output-feedback
    controller (a dynamic one adds its states to the closed loop, which start at 0)."""
    A = design.closed_loop_A(plant)
    R = design.force_rows(plant)                    # the force u = R x_cl
    N = A.shape[0]
    t, h = _plot_grid(A, t_final, dt)
    Phi = expm(A * h)
    B0 = design.closed_loop_state(plant.B[:, 0])
    impulse = propagate(Phi, B0, len(t))
    initial = propagate(Phi, design.closed_loop_state(x0), len(t))
    # Unit force step on the engine: x' = A x + B0, from rest, by the augmented exponential.
    aug = np.zeros((N + 1, N + 1))
    aug[:-1, :-1] = A
    aug[:-1, -1] = B0
    step = propagate(expm(aug * h), np.r_[np.zeros(N), 1.0], len(t))[:, :-1]
    force = (lambda X: np.zeros((len(t), plant.n_inputs))) if R is None else (lambda X: X @ R.T)
    responses = {name: _response(plant, None, t, X, force(X)) for name, X in
                 (("impulse", impulse), ("step", step), ("initial", initial))}

    # Metrics: the one batched implementation the sweep uses too, here for one closed loop, in
    # balanced coordinates (a diagonal similarity by powers of two, so exact): the stiff couplers
    # of a long train make ||A||_1 twenty times the spectral radius, which the exact Taylor steps
    # between samples would pay for in pieces.
    Ab, (scale, _) = matrix_balance(A, permute=False, separate=True)
    x_b = B0 / scale
    R_b = None if R is None else R * scale
    w = modal.frequency[modal.moving]
    sa, w_max = np.array([modal.spectral_abscissa]), np.array([w.max() if len(w) else 1.0])
    pad = np.zeros((1, N - plant.n_states))
    C_v1 = np.hstack([plant.C, pad])[0] * scale
    deflections = np.hstack([plant.deflection_matrix, np.zeros((len(plant.deflection_matrix), N - plant.n_states))])
    Xm = None
    if sa[0] < 0:   # sampled once, for the metrics and for the control energy and coupler extremes
        T, hm, n_m = metric_grid(float(sa[0]), float(w_max[0]), t_final, N)
        Xm = sample(Ab[None], x_b, hm, n_m)[:, 0]
    metrics = {name: float(v[0]) for name, v in impulse_metrics(
        Ab[None], x_b, C_v1, deflections * scale, R_b, t_final, band, rigid_tolerance(A), sa, w_max,
        X=None if Xm is None else Xm[:, None]).items()}
    if R is None:
        metrics.update(peak_force=0.0, control_energy=0.0)
    elif Xm is not None:
        Md = quadratic_integrals(Ab, R_b.T @ R_b, hm)
        metrics["control_energy"] = float(np.sum((Xm[:-1] @ Md) * Xm[:-1]))
    else:
        metrics["control_energy"] = float("inf")
    if design.output_feedback is not None:
        metrics.update(noise_rms(design, plant))
    couplers = None
    if plant.n_units > 1:
        rows = np.hstack([plant.coupler_force_matrix, np.zeros((plant.n_units - 1, N - plant.n_states))]) * scale
        high, low = (extremes(Ab, np.arange(n_m) * hm, Xm, rows) if Xm is not None
                     else (np.full(len(rows), np.inf), np.full(len(rows), -np.inf)))
        couplers = CouplerForces("impulse", high, low, exact=True)
    return responses, metrics, couplers


def _sampled_coupler_forces(plant: Plant, responses, run: str) -> CouplerForces | None:
    """Coupler-force extremes of a sampled-data run, at its samples (where an MPC imposes its limits)."""
    if plant.n_units < 2:
        return None
    f = responses[run].x @ plant.coupler_force_matrix.T
    return CouplerForces(run, f.max(axis=0), f.min(axis=0), exact=False)


def noise_rms(design, plant: Plant) -> dict[str, float]:
    """RMS of the force (every powered unit: the largest) and of the first coupler's deflection
    caused by the sensor noise, in steady state: ``A_cl X + X A_cl' + G V G' = 0``.

    The closed loop is taken in the coordinates that exclude the train's position when the
    controller does not see it (the noise makes the position a random walk, which neither the
    force nor the deflection feels); a closed loop that is not stable there has no steady state (inf).
    """
    from scipy.linalg import solve_continuous_lyapunov

    of = design.output_feedback
    sensors = of.sensors
    A_cl, R = of.closed_loop(plant)
    G_n, _ = of.noise_inputs(plant)
    n, nc = plant.n_states, of.order
    defl = np.hstack([plant.deflection_matrix[:1], np.zeros((min(1, plant.n_units - 1), nc))])
    if not sensors.sees_position(plant) and plant.n_units > 1:
        T = np.asarray(plant.relative_coordinates)
        S = np.block([[T, np.zeros((T.shape[0], nc))], [np.zeros((nc, n)), np.eye(nc)]])
        S_pinv = np.linalg.pinv(S)
        A_cl, G_n, R, defl = S @ A_cl @ S_pinv, S @ G_n, R @ S_pinv, defl @ S_pinv
    inf = {"noise_rms_force": float("inf"), "noise_rms_deflection": float("inf")}
    if not np.all(np.linalg.eigvals(A_cl).real < 0):
        return inf
    X = solve_continuous_lyapunov(A_cl, -G_n @ sensors.V @ G_n.T)
    X = 0.5 * (X + X.T)
    force = float(np.sqrt(max(0.0, np.diag(R @ X @ R.T).max())))
    deflection = float(np.sqrt(max(0.0, (defl @ X @ defl.T)[0, 0]))) if len(defl) else 0.0
    return {"noise_rms_force": force, "noise_rms_deflection": deflection}


def _simulated_responses(design, plant, x0, t_final, band, grade, box, progress=None):
    """Responses of a controller that is not a fixed gain (MPC), by closed-loop simulation.

    Regulation: the impulse starts at ``B`` (v1 = 1/M1), the step from rest with a
    unit force on the engine, "initial" at ``x0``.  Speed task: the impulse and the
    step start at the cruise, "initial" is the task itself (from rest to v_ref),
    which is also run at every vertex of ``box``.  Every run climbs ``grade``.
    Metrics come from the impulse (regulation) or from the task run (speed).

    Returns ``(responses, metrics, timings, (missed, limited), task results, where)``: where the
    speed task was missed although the limits allow it, and where the limits do not; ``where``
    says in words where a limit metric took its worst value (run, time, coupler).
    """
    policy = design.controller
    steps = int(round(t_final / policy.dt)) + 1
    n_runs = 3 + (4 if policy.v_ref is not None and box is not None else 0)
    done = [0]

    def step_progress(k, n):   # the runs of this evaluation as one count of steps
        if progress is not None:
            progress(done[0] * steps + k + 1, n_runs * steps)

    def next_run():
        done[0] += 1

    B0 = plant.B[:, 0]
    rest = np.zeros(plant.n_states)
    base = rest if policy.v_ref is None else policy.cruise_state
    responses, runs = {}, {}
    for name, start, disturbance in (("impulse", base + B0, 0.0), ("step", base, 1.0),
                                     ("initial", policy.task_start(x0), 0.0)):
        run = policy.simulate(plant, start, t_final, disturbance=disturbance, grade=grade, progress=step_progress)
        next_run()
        if not run.ok:
            raise DesignError(f"{name} run: {run.message}")
        runs[name] = run
        responses[name] = _response(plant, None, run.t, run.x, run.F)
    if policy.v_ref is None:
        r, v_final, d_final = responses["impulse"], 0.0, 0.0
    else:
        r, v_final = responses["initial"], policy.v_ref
        d_final = float(r.deflection[-1])   # the cruise deflection the plant settles to (grade included)
    metrics = {
        "settling_time_v1": settling_time(r.t, r.v1, v_final, band),
        "settling_time_deflection": settling_time(r.t, r.deflection, d_final, band),
        "peak_deflection": float(np.abs(r.deflection).max()),
        "peak_force": float(np.nanmax(np.abs(r.F))),
        # F is held between samples, so the integral of F^2 is a plain sum.
        "control_energy": float(np.sum(r.F[:-1] ** 2) * (r.t[1] - r.t[0])),
        "metric_horizon_s": float(r.t[-1]),
        "recovered_steps": float(sum(run.recovered_steps for run in runs.values())),
        "fallback_steps": float(sum(run.fallback_steps for run in runs.values())),
    }
    missed, limited = [], []
    task_details = []
    if policy.v_ref is not None:
        task_details.append(speed_task_result(policy, plant, runs["initial"], band, grade))
        for mu, k in (box.vertices() if box is not None else []):
            corner = plant.with_parameters(mu=mu, k=k)
            run = policy.simulate(corner, policy.task_start(x0), t_final, grade=grade, progress=step_progress)
            next_run()
            if not run.ok:
                raise DesignError(f"speed task at (mu, k) = ({mu:g}, {k:g}): {run.message}")
            runs[f"vertex {mu:g}, {k:g}"] = run
            task_details.append(speed_task_result(policy, corner, run, band, grade))
        task = task_details[0]
        metrics.update(final_speed_error=task.final_error, time_to_band=task.time_to_band, task_met=float(task.met))
        if len(task_details) > 1:
            metrics["task_met_at_vertices"] = float(sum(v.met for v in task_details[1:]))
            metrics["task_feasible_at_vertices"] = float(sum(v.feasible for v in task_details[1:]))
        for result in task_details:
            if not result.met:
                (missed if result.feasible else limited).append(result.describe())
    metrics["max_force_violation"] = max(run.force_violation for run in runs.values())
    metrics["softened_steps"] = float(sum(run.softened_steps for run in runs.values()))
    if policy.settings.deflection_max is not None:
        metrics["deflection_excess"] = max(run.deflection_excess for run in runs.values())
    where = {}
    if policy.settings.coupler_force_max is not None:
        name, worst = max(runs.items(), key=lambda item: item[1].coupler_excess)
        metrics["coupler_excess"] = worst.coupler_excess
        if worst.coupler_excess_at is not None:
            k, j = worst.coupler_excess_at
            where["coupler_excess"] = f"coupler {j + 1}, t = {worst.t[k]:g} s, {name} run"
    metrics["max_constraint_violation"] = max(run.max_violation for run in runs.values())
    times = np.concatenate([run.solve_time for run in runs.values()])
    timings = {"median_step_s": float(np.median(times)), "max_step_s": float(times.max())}
    return responses, metrics, timings, (missed, limited), task_details, where


@dataclass(frozen=True)
class SpeedTaskResult:
    """How the speed task went on one plant: v1 settled within the band around v_ref, and if not, why.

    ``feasible`` says whether any controller that keeps the limits could do it
    (:func:`speed_task_bound`); ``limit_reason`` says which limit stops it where not.
    """

    mu: float
    k: float
    v_ref: float
    final_speed: float
    time_to_band: float
    met: bool
    feasible: bool
    limit_reason: str = ""
    best_speed: float = float("nan")

    @property
    def final_error(self) -> float:
        return self.final_speed - self.v_ref

    def describe(self) -> str:
        where = f"at (mu, k) = ({self.mu:g}, {self.k:g})"
        if self.met:
            return f"{where} v1 reached v_ref = {self.v_ref:g} m/s in {self.time_to_band:.4g} s"
        if not self.feasible:
            return f"{where} {self.limit_reason}; v1 reached {self.final_speed:.4g} m/s"
        return (f"{where} v1 missed v_ref = {self.v_ref:g} m/s: {self.final_speed:.4g} m/s at the end of the run, "
                "not settled within the band")

    def as_dict(self) -> dict:
        return {"mu": self.mu, "k": self.k, "met": self.met, "feasible": self.feasible,
                "final_speed": self.final_speed, "time_to_band": self.time_to_band, "best_speed": self.best_speed,
                "text": self.describe()}


def _time_to_speed(pull: float, mass: float, mu_g: float, grade_force: float, v_target: float) -> float:
    """Fastest time from rest to ``v_target`` of a block of ``mass`` pulled by at most ``pull`` N against
    ``mu_g mass v + grade_force``: ``v' <= a - b v``; inf where ``v_target`` cannot be held."""
    a, b = (pull - grade_force) / mass, mu_g
    if not a - b * v_target > 0:
        return float("inf")
    return v_target / a if b == 0 else float(np.log(a / (a - b * v_target)) / b)


def _holdable_speed(pull: float, mass: float, mu: float, g: float, grade: float) -> float:
    """The highest speed at which ``pull`` N balances the resistance ``M g (mu v + grade)`` of ``mass``."""
    return float("inf") if mu == 0 else (pull / (g * mass) - grade) / mu


def speed_task_bound(plant: Plant, F_max, v_ref: float, band: float, grade: float,
                     deflection_max: float | None, F_min=None, coupler_limits=None) -> tuple[float, float, str]:
    """The shortest time in which any controller within the limits can bring the train from rest
    into the band around ``v_ref``, the highest speed the limits can hold, and which limit sets them.

    Bounds, each exact for its block: the whole train, pulled by the summed traction; and, with
    a deflection limit, for every coupler j the units ahead of it and the units behind it, each
    driven by its own powered units' traction plus at most ``k_j deflection_max`` through the
    coupler (in tension for the block behind, in compression for the block ahead; coupler
    damping neglected), and with coupler force limits ``coupler_limits = (f_min, f_max)`` (N,
    one per coupler) at most ``f_max_j`` in tension and ``-f_min_j`` in compression.  Resistance ``mu M g v`` and the grade ``M g grade`` act on every block.
    A negative ``v_ref`` is the same with the braking limits ``-F_min``.

    Returns
    -------
    time : float
        s; ``inf`` where the limits cannot hold the band's lower edge at all.
    best_speed : float
        m/s, the highest speed every block can be held at.
    reason : str
        The limit that sets ``time``, with its numbers.
    """
    direction = 1.0 if v_ref >= 0 else -1.0
    caps = np.asarray(F_max if direction > 0 else -np.asarray(F_min if F_min is not None else -np.asarray(F_max)),
                      dtype=float)
    speed, slope = abs(v_ref), direction * grade
    v_target = (1.0 - band) * speed
    masses = np.asarray(plant.masses)
    traction = np.zeros(plant.n_units)
    np.add.at(traction, list(plant.powered), np.broadcast_to(caps, (plant.n_inputs,)))
    mu_g = plant.mu * plant.g
    total = float(masses.sum())
    need = plant.g * total * (plant.mu * speed + slope)
    pull = float(traction.sum())
    time = _time_to_speed(pull, total, mu_g, plant.g * total * slope, v_target)
    best = _holdable_speed(pull, total, plant.mu, plant.g, slope)
    reason = (f"the force limit cannot hold v_ref = {v_ref:g} m/s: the resistance there is {need:.4g} N, the "
              f"limit {pull:.4g} N" if need > pull else
              f"the force limit ({pull:.4g} N) needs {time:.4g} s to bring the train into the band")
    if deflection_max is not None or coupler_limits is not None:
        for j, k in enumerate(plant.stiffness):
            for block, where in ((slice(j + 1, None), "behind"), (slice(0, j + 1), "ahead of")):
                # What coupler j can pass on to this block in the direction of travel: tension pulls the
                # units behind it, compression pushes the units ahead of it.
                through = []
                if deflection_max is not None:
                    through.append((k * deflection_max, f"k = {k:g} N/m, deflection_max = {deflection_max:g} m"))
                if coupler_limits is not None:
                    f_min, f_max = (np.asarray(f, dtype=float)[j] for f in coupler_limits)
                    pulls_behind = (direction > 0) == (where == "behind")
                    cap = f_max if pulls_behind else -f_min
                    through.append((float(cap), f"its {'tension' if cap == f_max else 'compression'} limit "
                                                f"{abs(cap):g} N"))
                cap, words = min(through)
                mass = float(masses[block].sum())
                own = float(traction[block].sum())
                drive = own + cap
                t_block = _time_to_speed(drive, mass, mu_g, plant.g * mass * slope, v_target)
                best = min(best, _holdable_speed(drive, mass, plant.mu, plant.g, slope))
                if t_block > time:
                    hold = plant.g * mass * (plant.mu * speed + slope)
                    time = t_block
                    reason = (f"the units {where} coupler {j + 1} ({words}) get at most {drive:.4g} N "
                              f"({own:.4g} N of their own traction and {cap:.4g} N through the coupler), " + (
                                  f"less than the {hold:.4g} N that hold them at v_ref" if not np.isfinite(t_block)
                                  else f"which bring them into the band in no less than {t_block:.4g} s"))
    return time, best, reason


def speed_task_result(policy, plant: Plant, run, band: float, grade: float) -> SpeedTaskResult:
    """Judge a speed-task run: v1 settled within ``band`` of v_ref by the end (settling time finite),
    and whether any controller within the limits could have done it in the run's time."""
    v_ref = policy.v_ref
    v1 = run.x[:, 1]
    t_band = settling_time(run.t, v1, v_ref, band)
    s = policy.settings
    couplers = None if s.coupler_force_max is None else (s.coupler_force_min, s.coupler_force_max)
    fastest, best, reason = speed_task_bound(plant, policy.F_max, v_ref, band, grade, s.deflection_max,
                                             policy.F_min, couplers)
    met = bool(np.isfinite(t_band))
    feasible = fastest < run.t[-1] or met     # a run that met the task proves it feasible
    if feasible:
        reason = ""
    elif np.isfinite(fastest):
        reason += f", longer than the run ({run.t[-1]:g} s)"
    else:
        reason += f"; the limits hold at most {best:.4g} m/s"
    return SpeedTaskResult(float(plant.mu), float(plant.k), float(v_ref), float(v1[-1]), float(t_band),
                           met, bool(feasible), reason, float(best))


def _frequency_data(design, plant):
    A = design.closed_loop_A(plant)
    extra = A.shape[0] - plant.n_states
    omega = default_omega(plant.A, 600)
    B0 = np.vstack([plant.B[:, :1], np.zeros((extra, 1))])
    pad = lambda C: np.hstack([C, np.zeros((C.shape[0], extra))])
    to_v1 = frequency_response(A, B0, pad(plant.C), omega)[:, 0, 0]
    to_def = (frequency_response(A, B0, pad(plant.deflection_matrix[:1]), omega)[:, 0, 0] if plant.n_units > 1
              else np.zeros_like(to_v1))
    loop = None
    if design.output_feedback is not None and plant.n_inputs == 1:
        A_L, B_L, K_L = design.output_feedback.loop(plant)
        loop = frequency_response(A_L, B_L, K_L, omega)[:, 0, 0]
    elif design.K is not None and plant.n_inputs == 1:
        loop = frequency_response(plant.A, plant.B, design.K, omega)[:, 0, 0]
    return FrequencyData(readonly(omega), readonly(to_v1), readonly(to_def), readonly(loop))
