"""Closed-loop runs of a controller on the continuous plant.

Between samples the plant is integrated exactly (zero-order hold of the true
plant, which may have other mu and k than the controller's model, with any
external forces held constant); one move per sample, ``round(t_final / dt)``
moves.  Every step records the move it applied, the words of what produced
it and its source (a solver, or the shifted plan when every solver failed),
so a run says how many steps were recovered or fell back.  Only a step that
could apply no move at all stops the run; that step has no move (NaN, null
in JSON), never a made-up one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.plant import Plant, zoh

LIMIT_TOL = 1e-6   # N, m: a closed-loop run holds a limit when it exceeds it by no more


@dataclass(frozen=True)
class ClosedLoopRun:
    """A sampled closed-loop run.

    ``F[k]`` (N, one column per powered unit) is held on ``[t_k, t_k+1)``; the last
    row is the move the controller would apply at ``t_final``, or NaN at a step
    where the run stopped.  ``source[k]`` names the solver whose answer was used,
    ``"shifted plan"`` for a fallback, ``""`` for the stopping step.  ``coupler_force[k]``
    (N, tension positive) is every coupler's force at sample k on the simulated plant;
    ``coupler_excess`` the largest amount by which one left the design's coupler limits
    (0 within, or without limits) and ``coupler_excess_at`` where: (sample, coupler), 0-based;
    ``hardened_steps`` counts the steps whose soft answer used the coupler slack and were solved
    again with the coupler limits hard (and feasible).
    """

    t: np.ndarray
    x: np.ndarray
    F: np.ndarray
    status: tuple[str, ...]
    source: tuple[str, ...]
    iterations: np.ndarray
    solve_time: np.ndarray
    max_violation: float
    force_violation: float
    failed_step: int | None = None
    message: str = ""
    deflection: np.ndarray | None = None
    recovered_steps: int = 0
    fallback_steps: int = 0
    softened_steps: int = 0
    deflection_excess: float = 0.0
    coupler_force: np.ndarray | None = None
    coupler_excess: float = 0.0
    coupler_excess_at: tuple[int, int] | None = None
    hardened_steps: int = 0

    @property
    def ok(self) -> bool:
        return self.failed_step is None

    @property
    def applied(self) -> np.ndarray:
        """Mask of the steps that applied a move."""
        return np.all(np.isfinite(self.F), axis=1)


def external_forces(plant: Plant, disturbance: float = 0.0, grade: float = 0.0) -> np.ndarray:
    """Constant forces on each unit (N) that no controller model knows: ``disturbance`` on the
    engine (the step response) and an uphill ``grade`` (rise over run), ``-M_i g grade`` on unit i."""
    f = -np.asarray(plant.masses) * plant.g * grade
    f[0] += disturbance
    return f


def force_violation(F: np.ndarray, F_min, F_max) -> float:
    """Largest amount (N) by which an applied move leaves ``[F_min, F_max]`` (0 within)."""
    F = np.asarray(F, dtype=float)
    F = F[np.all(np.isfinite(F), axis=1)] if F.ndim == 2 else F
    if not F.size:
        return 0.0
    return float(max(0.0, np.max(F - F_max), np.max(np.asarray(F_min) - F)))


def coupler_excess(forces: np.ndarray, f_min, f_max) -> tuple[float, tuple[int, int] | None]:
    """Largest amount (N) by which a coupler force (rows: samples, columns: couplers) leaves
    ``[f_min, f_max]``, and where (sample, coupler); ``(0, None)`` within."""
    over = np.maximum(np.asarray(forces) - f_max, np.asarray(f_min) - np.asarray(forces))
    if not over.size or not over.max() > 0:
        return 0.0, None
    k, j = np.unravel_index(int(np.argmax(over)), over.shape)
    return float(over[k, j]), (int(k), int(j))


def simulate(controller, policy, plant: Plant, x0, t_final: float, disturbance: float = 0.0,
             grade: float = 0.0, progress=None) -> ClosedLoopRun:
    """Run ``controller.step(x)`` on ``plant`` from ``x0`` for ``t_final`` seconds.

    ``disturbance`` (N on the engine) and ``grade`` are unknown to the controller.
    ``progress(k, steps)`` is called before each step.
    """
    dt = policy.dt
    n, m = plant.n_states, plant.n_inputs
    E = np.zeros((n, plant.n_units))
    E[1::2] = np.diag(1.0 / np.asarray(plant.masses))
    Ad, Bd = zoh(plant.A, np.hstack([plant.B, E]), dt)
    Bd, Ed = Bd[:, :m], Bd[:, m:]
    drift = Ed @ external_forces(plant, disturbance, grade)
    steps = int(round(t_final / dt))
    X = np.zeros((steps + 1, n))
    F = np.full((steps + 1, m), np.nan)
    X[0] = x0
    status, source, iterations, times = [], [], [], []
    recovered = softened = hardened = 0
    max_violation = 0.0
    failed, message = None, ""
    last = steps
    for k in range(steps + 1):
        if progress is not None:
            progress(k, steps)
        result = controller.step(X[k])
        status.append(result.status)
        source.append(result.source)
        iterations.append(result.iterations)
        times.append(result.solve_time)
        if not result.ok:
            failed, message, last = k, f"step {k} (t = {k * dt:g} s): {result.status}", k
            break
        max_violation = max(max_violation, result.violation)
        recovered += result.recovered
        softened += result.softened
        hardened += result.hardened
        F[k] = result.F
        if k < steps:
            X[k + 1] = Ad @ X[k] + Bd @ F[k] + drift
            if not np.all(np.isfinite(X[k + 1])):
                failed, message, last = k + 1, f"step {k + 1}: the state is not finite", k + 1
                status.append("the state is not finite")
                source.append("")
                iterations.append(0)
                times.append(0.0)
                break
    t = np.arange(last + 1) * dt
    F, X = F[: last + 1], X[: last + 1]
    fallback = sum(1 for s in source if s == "shifted plan")
    deflection = X @ plant.deflection_matrix.T if plant.n_units > 1 else None
    limit = policy.settings.deflection_max
    # Measured on the trajectory, not taken from the QP: what the train did, whatever produced the moves.
    excess = 0.0 if limit is None or deflection is None else float(max(0.0, np.abs(deflection).max() - limit))
    # The coupler forces of the simulated (true) plant at the samples, its own k and damping.
    forces = X @ plant.sensor_matrix([f"coupler_force{j}" for j in range(1, plant.n_units)]).T \
        if plant.n_units > 1 else None
    s = policy.settings
    c_excess, where = (0.0, None) if s.coupler_force_max is None or forces is None else \
        coupler_excess(forces, s.coupler_force_min, s.coupler_force_max)
    run = ClosedLoopRun(t, X, F, tuple(status), tuple(source), np.array(iterations), np.array(times),
                        max_violation, force_violation(F, policy.F_min, policy.F_max), failed, message,
                        deflection, recovered, fallback, softened, excess, forces, c_excess, where,
                        hardened)
    return run
