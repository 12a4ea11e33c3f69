"""Result types of every design: :class:`Design`, :class:`SolverInfo`, :class:`Certificate`.

A design function returns a frozen :class:`Design`; it never prints or plots.
The gain follows the convention ``u = -K x`` (K has one row per input, one
column per state).  A design whose spec cannot be met has ``status =
"infeasible"`` and the solver's words in ``solver.status`` / ``message``; only
a crash raises.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

import numpy as np

from .model.plant import Plant

Status = Literal["ok", "infeasible", "failed"]


def readonly(a) -> np.ndarray | None:
    """A read-only float (or complex) copy of ``a``; ``None`` stays ``None``."""
    if a is None:
        return None
    a = np.array(a)
    if a.dtype.kind not in "fc":
        a = a.astype(float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SolverInfo:
    """What the numerical backend said.

    Attributes
    ----------
    name : str
        Backend, e.g. ``"scipy.linalg.solve_continuous_are"``, ``"CLARABEL"``, ``"ipopt"``.
    status : str
        The solver's own word for how it ended (``"optimal"``, ``"Solve_Succeeded"``).
    iterations : int or None
        Iterations used, where the solver reports them.
    solve_time : float or None
        Seconds inside the solver.
    build_time : float or None
        Seconds spent building the formulation.
    """

    name: str
    status: str = ""
    iterations: int | None = None
    solve_time: float | None = None
    build_time: float | None = None


@dataclass(frozen=True)
class Certificate:
    """An independent numpy re-check of what the design claims.

    Attributes
    ----------
    kind : str
        What was checked: ``"eigenvalues"``, ``"riccati"``, ``"lmi"``, ``"mpc"``.
    passed : bool
        Whether every check is within ``tolerance``.
    checks : Mapping[str, float]
        Named residuals or margins (e.g. ``"riccati_residual"``, ``"max_lmi_eig"``,
        ``"worst_spectral_abscissa"``), each with its meaning in ``notes``.
    tolerance : float
        The tolerance the checks were judged with.
    notes : str
        One sentence on what was checked and how.
    """

    kind: str
    passed: bool
    checks: Mapping[str, float] = field(default_factory=dict)
    tolerance: float = 0.0
    notes: str = ""


@dataclass(frozen=True, kw_only=True)
class Design:
    """One controller for one plant.

    Attributes
    ----------
    name, method : str
        The design's name in the problem file and its method.
    plant : Plant
        The model it was designed for.
    status : {"ok", "infeasible", "failed"}
    K : ndarray or None
        State-feedback gain, ``u = -K x`` (shape ``(n_inputs, n_states)``).  For
        MPC, the gain it applies when no constraint is active.
    solver : SolverInfo or None
    certificate : Certificate or None
    message : str
        Why it is infeasible or failed, in the solver's words; empty when ok.
    details : Mapping
        Method-specific results: requested vs achieved poles, LMI bounds,
        the worst case over the box, ...
    controller : object or None
        For MPC, the compiled controller (a policy ``x -> F``) used in closed loop.
    dt : float or None
        Sample time of a sampled-data design (MPC): K then acts on the ZOH model and
        the modal table maps the discrete poles through ``s = log(z)/dt``.
    """

    name: str
    method: str
    plant: Plant
    status: Status = "ok"
    K: np.ndarray | None = None
    solver: SolverInfo | None = None
    certificate: Certificate | None = None
    message: str = ""
    details: Mapping[str, Any] = field(default_factory=dict)
    controller: Any = None
    dt: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "K", readonly(None if self.K is None else np.atleast_2d(self.K)))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def closed_loop_A(self, plant: Plant | None = None) -> np.ndarray:
        """``A - B K`` on ``plant`` (default: the design plant); ``A`` when K is None."""
        plant = plant or self.plant
        return np.asarray(plant.A) if self.K is None else plant.A - plant.B @ self.K

    def modal_table(self, plant: Plant | None = None):
        """The modal table of ``A - B K`` on ``plant`` (``A`` for the open loop);
        ``None`` for a design that is not ok or has no gain."""
        from .analysis.modal import matrix_modal_table, modal_table, rigid_modes, rigid_tolerance

        if self.status != "ok" or (self.K is None and self.method != "open-loop"):
            return None
        if self.dt is not None:
            Ad, Bd = (plant or self.plant).discretize(self.dt)
            Acl_d = Ad - Bd @ self.K
            # A rigid-body mode of the sampled loop is an exact z = 1.
            return modal_table(np.linalg.eigvals(Acl_d), dt=self.dt, tol=rigid_tolerance((plant or self.plant).A),
                               rigid=rigid_modes(Acl_d - np.eye(len(Acl_d))))
        return matrix_modal_table(self.closed_loop_A(plant))

    def closed_loop(self, output: str = "v1"):
        """The closed loop from a force disturbance on the powered units to ``output``,
        as a ``control.StateSpace`` (for anything locodesign does not do itself)."""
        from .model.plant import StateSpace

        p = self.plant
        return StateSpace(self.closed_loop_A(), p.B, p.output_matrix(output), np.zeros((1, p.n_inputs)),
                          None, p.state_names, p.input_names, (output,)).to_control()
