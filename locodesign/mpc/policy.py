"""A built MPC, frozen: the QP, its scenarios and limits, and what makes a fresh controller per run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.plant import Plant
from .qp import CondensedQP, MpcSettings, ScenarioPieces, Task


@dataclass(frozen=True)
class MpcPolicy:
    """Everything a closed-loop run of one MPC design needs; no run state.

    Attributes
    ----------
    backend : {"daqp", "casadi", "cvxpy", "clipped-lqr"}
    qp : CondensedQP
        The condensed QP (for clipped LQR: the one it is compared with).
    pieces : tuple of ScenarioPieces
        Per scenario (nominal first) its discrete task model and target.
    settings : MpcSettings
        Sample time, horizon, weights and the force limits per powered unit.
    model_plant : Plant
        The nominal model the design was made for.
    observer_time_constant : float or None
        Time constant (s) of the disturbance observer of offset-free tracking;
        None without one (regulation).
    K_task : ndarray or None
        Clipped LQR: the discrete LQR gain in task coordinates.
    softened : CondensedQP or None
        With a hard deflection limit: the same QP with the limit soft, the fallback of a
        step whose hard limit no move can meet.
    hardened : CondensedQP or None
        With coupler force limits: the same QP with them hard (without their slack), solved
        on a step whose soft answer used a slack: where it is feasible its answer is the one
        an exact penalty gives, whatever the multipliers.
    """

    backend: str
    qp: CondensedQP
    pieces: tuple[ScenarioPieces, ...]
    settings: MpcSettings
    model_plant: Plant
    observer_time_constant: float | None = None
    K_task: np.ndarray | None = None
    softened: CondensedQP | None = None
    hardened: CondensedQP | None = None
    _compiled: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def task(self) -> Task:
        return self.pieces[0].task

    @property
    def dt(self) -> float:
        return self.settings.dt

    @property
    def v_ref(self) -> float | None:
        return self.task.v_ref

    @property
    def F_min(self) -> np.ndarray:
        return self.settings.F_min

    @property
    def F_max(self) -> np.ndarray:
        return self.settings.F_max

    @property
    def cruise_state(self) -> np.ndarray | None:
        """A full state at the speed task's steady state on the nominal model (no disturbance):
        positions with the steady deflections, x_N = 0."""
        if self.v_ref is None:
            return None
        plant, z = self.model_plant, self.task.z0
        x = np.zeros(plant.n_states)
        x[1::2] = z[plant.n_units - 1:]
        deflections = z[: plant.n_units - 1]
        x[0::2] = np.concatenate([np.cumsum(deflections[::-1])[::-1], [0.0]])
        return x

    def task_start(self, x0) -> np.ndarray:
        """Where the task's run starts: ``x0`` for regulation, rest for the speed task."""
        return np.zeros(self.model_plant.n_states) if self.v_ref is not None else np.asarray(x0, dtype=float)

    def solver_chain(self) -> list:
        """The backend's solvers in the order a step tries them (fresh run state each call)."""
        from .backends import ClarabelSolver, CasadiSolver, CompiledCvxpy, CvxpySolver, DaqpSolver

        qp = self.qp
        if self.backend == "daqp":
            return [DaqpSolver(qp, warm=True), DaqpSolver(qp, warm=False), ClarabelSolver(qp)]
        if self.backend == "casadi":
            if "casadi" not in self._compiled:   # the conic Function keeps no state between calls: build once
                self._compiled["casadi"] = CasadiSolver(qp)
            return [self._compiled["casadi"], ClarabelSolver(qp)]
        if self.backend == "cvxpy":
            if "cvxpy" not in self._compiled:   # canonicalising is the slow part: once per design
                self._compiled["cvxpy"] = CompiledCvxpy(qp)
            compiled = self._compiled["cvxpy"]
            return [CvxpySolver(compiled, "DAQP"), CvxpySolver(compiled, "CLARABEL")]
        raise ValueError(f"no QP solvers for backend {self.backend!r}")

    def hardened_chain(self) -> list:
        """The backend's own solver on the hardened QP (empty without coupler limits)."""
        from .backends import CasadiSolver, CompiledCvxpy, CvxpySolver, DaqpSolver

        qp = self.hardened
        if qp is None or self.backend == "clipped-lqr":
            return []
        if self.backend == "daqp":
            return [DaqpSolver(qp, warm=True)]
        key = f"{self.backend} hardened"
        if key not in self._compiled:
            self._compiled[key] = CasadiSolver(qp) if self.backend == "casadi" else CompiledCvxpy(qp)
        compiled = self._compiled[key]
        return [compiled] if self.backend == "casadi" else [CvxpySolver(compiled, "DAQP")]

    def softened_chain(self) -> list:
        """Solvers of the softened QP (empty without a hard deflection limit)."""
        from .backends import ClarabelSolver, DaqpSolver

        if self.softened is None:
            return []
        return [DaqpSolver(self.softened, warm=False), ClarabelSolver(self.softened)]

    def new_observer(self):
        """A fresh estimator: a Kalman filter per scenario model from the plant's sensors; without
        sensors the disturbance observer of offset-free tracking (the state is measured), or None."""
        if self.model_plant.sensors is not None:
            from .observer import KalmanEstimator

            return KalmanEstimator(self, self.model_plant.sensors)
        if self.observer_time_constant is None or not self.task.n_disturbances:
            return None
        from .observer import DisturbanceObserver

        return DisturbanceObserver([(p.Ad, p.Bd, p.Ed) for p in self.pieces], self.task.T, self.dt,
                                   self.observer_time_constant)

    def new_controller(self, solvers=None):
        """Fresh run state: warm starts, the disturbance estimate and the plan start empty."""
        from .controller import ClippedLqrController, MpcController

        if self.backend == "clipped-lqr":
            return ClippedLqrController(self)
        return MpcController(self, solvers)

    def simulate(self, plant: Plant, x0, t_final: float, disturbance: float = 0.0, grade: float = 0.0,
                 progress=None, controller=None):
        """A closed-loop run on ``plant`` (see :func:`locodesign.mpc.closed_loop.simulate`)."""
        from .closed_loop import simulate

        return simulate(controller or self.new_controller(), self, plant, x0, t_final, disturbance, grade,
                        progress)
