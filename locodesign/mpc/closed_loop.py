"""Closed-loop runs of a controller on the continuous plant.

Between samples the plant is integrated exactly (zero-order hold of the true
plant, which may have other mu and k than the controller's model); one move
per sample, ``round(t_final / dt)`` moves.  A step whose solution fails its
check stops the run cleanly: the record keeps everything up to it, and says
at which step and in the solver's words.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..plant import Plant


@dataclass(frozen=True)
class ClosedLoopRun:
    """A sampled closed-loop run.  ``F[k]`` is held on ``[t_k, t_k+1)``; the last entry
    is the move the controller would apply at ``t_final``."""

    t: np.ndarray
    x: np.ndarray
    F: np.ndarray
    status: tuple[str, ...]
    iterations: np.ndarray
    solve_time: np.ndarray
    max_violation: float
    force_violation: float
    failed_step: int | None = None
    message: str = ""
    deflection: np.ndarray = field(default=None)

    @property
    def ok(self) -> bool:
        return self.failed_step is None


def simulate(controller, model_plant: Plant, plant: Plant, x0, t_final: float, dt: float,
             disturbance: float = 0.0, F_max: float | None = None, F_prev0=0.0, progress=None) -> ClosedLoopRun:
    """Run ``controller.step(x, F_prev)`` on ``plant`` from ``x0`` for ``t_final`` seconds.

    ``disturbance`` is a constant force (N) added to the engine's traction,
    unknown to the controller (the step response).  ``progress(k, steps)`` is
    called before each step.
    """
    Ad, Bd = plant.discretize(dt)
    steps = int(round(t_final / dt))
    n = plant.n_states
    X = np.zeros((steps + 1, n))
    F = np.zeros((steps + 1, plant.n_inputs))
    X[0] = x0
    status, iterations, times = [], [], []
    max_violation = 0.0
    F_prev = np.atleast_1d(F_prev0).astype(float)
    if hasattr(controller, "reset"):
        controller.reset()
    d = np.zeros(plant.n_inputs)
    d[0] = disturbance
    failed, message = None, ""
    last = steps
    for k in range(steps + 1):
        if progress is not None:
            progress(k, steps)
        result = controller.step(X[k], F_prev)
        status.append(result.status)
        iterations.append(result.iterations)
        times.append(result.solve_time)
        max_violation = max(max_violation, result.violation)
        if not result.ok:
            failed, message = k, f"step {k} (t = {k * dt:g} s): {result.status}"
            last = k
            break
        F[k] = result.F
        F_prev = result.F
        if k < steps:
            X[k + 1] = Ad @ X[k] + Bd @ (F[k] + d)
            if not np.all(np.isfinite(X[k + 1])):
                failed, message = k + 1, f"step {k + 1}: the state is not finite"
                last = k + 1
                break
    t = np.arange(last + 1) * dt
    F = F[: last + 1]
    force_violation = 0.0 if F_max is None else float(max(0.0, np.abs(F).max() - F_max)) if len(F) else 0.0
    return ClosedLoopRun(t, X[: last + 1], F, tuple(status), np.array(iterations), np.array(times), max_violation,
                         force_violation, failed, message,
                         X[: last + 1] @ plant.deflection_matrix.T if plant.n_units > 1 else None)
