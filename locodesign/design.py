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
from .notebook import html_table, number_text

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
class LinearController:
    """A linear output-feedback controller on the plant's sensors.

    ``y = C_y x`` (the sensors), ``xc' = A xc + B y``, ``u = C xc + D y``: for an
    observer-based design xc is the estimate (of the full state, or of the relative
    coordinates the sensors can see) and ``D = 0``; a static controller has no state
    (``A`` is 0 x 0) and ``u = D y``.

    Attributes
    ----------
    A, B, C, D : ndarray
        The controller's state space (A: (nc, nc), B: (nc, p), C: (m, nc), D: (m, p)).
    sensors : Sensors
        What it measures (:class:`~locodesign.model.sensors.Sensors`).
    kind : str
        ``"observer"``, ``"full-order"`` (H2 / H-infinity synthesis) or ``"static"``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sensors: Any
    kind: str = "observer"

    def __post_init__(self):
        for name in "ABCD":
            object.__setattr__(self, name, readonly(np.asarray(getattr(self, name), dtype=float)))

    @property
    def order(self) -> int:
        """Number of controller states."""
        return self.A.shape[0]

    def closed_loop(self, plant: Plant) -> tuple[np.ndarray, np.ndarray]:
        """``(A_cl, F_rows)`` of plant and controller on ``[x; xc]``: ``[x; xc]' = A_cl [x; xc]`` and
        the force ``u = F_rows [x; xc]``."""
        Cy = self.sensors.C(plant)
        A_cl = np.block([[plant.A + plant.B @ self.D @ Cy, plant.B @ self.C], [self.B @ Cy, self.A]])
        return A_cl, np.hstack([self.D @ Cy, self.C])

    def loop(self, plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_L, B_L, K_L)`` of the loop broken at the plant input, ``L(s) = K_L (sI - A_L)^-1 B_L``
        (negative feedback, as ``u = -K x`` gives ``L = K (sI - A)^-1 B``)."""
        Cy = self.sensors.C(plant)
        n = plant.n_states
        A_L = np.block([[plant.A, np.zeros((n, self.order))], [self.B @ Cy, self.A]])
        B_L = np.vstack([plant.B, np.zeros((self.order, plant.n_inputs))])
        return A_L, B_L, -np.hstack([self.D @ Cy, self.C])

    def noise_inputs(self, plant: Plant) -> tuple[np.ndarray, np.ndarray]:
        """``(G_n, G_w)``: how sensor noise ``n`` (y + n) and process forces ``w`` (one per unit)
        enter ``[x; xc]`` of the closed loop."""
        G_n = np.vstack([plant.B @ self.D, self.B])
        G_w = np.vstack([plant.force_input, np.zeros((self.order, plant.n_units))])
        return G_n, G_w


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
    output_feedback : LinearController or None
        A design that measures only some outputs: its controller (K is then the
        state feedback it approximates, or ``D C_y`` of a static one, for display).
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
    output_feedback: LinearController | None = None

    def __post_init__(self):
        object.__setattr__(self, "K", readonly(None if self.K is None else np.atleast_2d(self.K)))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def dynamic(self) -> bool:
        """Whether the controller has states of its own (an observer, a full-order controller)."""
        return self.output_feedback is not None and self.output_feedback.order > 0

    @property
    def measures(self) -> str:
        """What the controller measures: "full state", or the sensors' names (MPC estimates its
        state from the plant's sensors when it has them)."""
        if self.output_feedback is not None:
            return ", ".join(self.output_feedback.sensors.measured)
        if self.controller is not None and self.plant.sensors is not None:
            return ", ".join(self.plant.sensors.measured)
        return "full state"

    def summary_rows(self) -> list[list[str]]:
        """``[what, text]`` rows of what a reader asks first: method, status, measures, K, the
        certificate, the solver (for notebooks, :meth:`_repr_html_`)."""
        rows = [["method", self.method], ["status", self.status + (f": {self.message}" if self.message else "")],
                ["measures", self.measures]]
        if self.K is not None:
            rows.append(["K", "; ".join("[" + ", ".join(number_text(v, 6) for v in row) + "]" for row in self.K)])
        if self.certificate is not None:
            c = self.certificate
            checks = ", ".join(f"{k} = {number_text(v, 3)}" for k, v in c.checks.items())
            rows.append(["certificate", f"{'PASSED' if c.passed else 'FAILED'} ({c.kind}: {checks})"])
        if self.solver is not None:
            rows.append(["solver", f"{self.solver.name}, {self.solver.status}"])
        return rows

    def __repr__(self) -> str:
        passed = None if self.certificate is None else self.certificate.passed
        gain = "" if self.K is None else f", K={np.array2string(self.K, precision=4, separator=', ')}"
        return (f"Design({self.name!r}, method={self.method!r}, status={self.status!r}, measures={self.measures!r}"
                f"{gain}, certificate_passed={passed})")

    def _repr_html_(self) -> str:
        return html_table(["", ""], self.summary_rows(), f"design {self.name}")

    def closed_loop_A(self, plant: Plant | None = None) -> np.ndarray:
        """The closed loop's state matrix on ``plant`` (default: the design plant): ``A - B K``; with
        an output-feedback controller, plant and controller on ``[x; xc]``; ``A`` when there is no gain."""
        plant = plant or self.plant
        if self.output_feedback is not None:
            return self.output_feedback.closed_loop(plant)[0]
        return np.asarray(plant.A) if self.K is None else plant.A - plant.B @ self.K

    def force_rows(self, plant: Plant | None = None) -> np.ndarray | None:
        """Rows R with the force ``u = R x_cl`` on the closed loop's state (None without feedback)."""
        plant = plant or self.plant
        if self.output_feedback is not None:
            return self.output_feedback.closed_loop(plant)[1]
        return None if self.K is None else -np.asarray(self.K)

    def closed_loop_state(self, x) -> np.ndarray:
        """A plant state as a closed-loop state: the controller's own states start at 0."""
        extra = self.output_feedback.order if self.output_feedback is not None else 0
        return np.concatenate([np.asarray(x, dtype=float), np.zeros(extra)])

    def controller_system(self):
        """The controller as a ``control.StateSpace`` from the measured outputs to the force
        (``u = -K x`` as a static system from the state when the full state is measured)."""
        import control

        of = self.output_feedback
        if of is None:
            if self.K is None:
                raise ValueError(f"{self.name} has no controller")
            return control.ss([], [], [], -np.asarray(self.K), inputs=list(self.plant.state_names),
                              outputs=list(self.plant.input_names))
        return control.ss(of.A, of.B, of.C, of.D, inputs=list(of.sensors.measured),
                          outputs=list(self.plant.input_names))

    def modal_table(self, plant: Plant | None = None):
        """The modal table of ``A - B K`` on ``plant`` (``A`` for the open loop);
        ``None`` for a design that is not ok or has no gain."""
        from .analysis.modal import matrix_modal_table, modal_table, rigid_modes, rigid_tolerance

        if self.status != "ok" or (self.K is None and self.method != "open-loop" and self.output_feedback is None):
            return None
        if self.dt is not None:
            Ad, Bd = (plant or self.plant).discretize(self.dt)
            Acl_d = Ad - Bd @ self.K
            # A rigid-body mode of the sampled loop is an exact z = 1.
            return modal_table(np.linalg.eigvals(Acl_d), dt=self.dt, tol=rigid_tolerance((plant or self.plant).A),
                               rigid=rigid_modes(Acl_d - np.eye(len(Acl_d))))
        table = matrix_modal_table(self.closed_loop_A(plant))
        observer = self.details.get("observer_poles") if self.dynamic and plant in (None, self.plant) else None
        if observer is not None:
            from dataclasses import replace

            table = replace(table, origin=_origins(table, observer))
        return table

    def closed_loop(self, output: str = "v1"):
        """The closed loop from a force disturbance on the powered units to ``output``,
        as a ``control.StateSpace`` (for anything locodesign does not do itself); with a
        dynamic controller its states come after the plant's."""
        from .model.plant import StateSpace

        p = self.plant
        A = self.closed_loop_A()
        extra = A.shape[0] - p.n_states
        B = np.vstack([p.B, np.zeros((extra, p.n_inputs))])
        C = np.hstack([p.output_matrix(output), np.zeros((1, extra))])
        names = p.state_names + tuple(f"xc{i + 1}" for i in range(extra))
        return StateSpace(A, B, C, np.zeros((1, p.n_inputs)), None, names, p.input_names, (output,)).to_control()


def _origins(table, observer_poles) -> tuple[str, ...]:
    """Per row of ``table``: "controller" for the observer's poles, "plant" for the others (the
    state feedback's): by the separation principle the closed loop's poles are exactly those two sets."""
    from scipy.optimize import linear_sum_assignment

    observer_poles = np.asarray(observer_poles, dtype=complex)
    rows, _ = linear_sum_assignment(np.abs(np.asarray(table.poles)[:, None] - observer_poles[None, :]))
    return tuple("controller" if i in set(rows.tolist()) else "plant" for i in range(len(table.poles)))
