"""The locomotive model: an engine pulling cars through coupler springs.

Each mass i obeys ``M_i a_i = F_i + couplings - mu M_i g v_i`` (the paper's
equation (1), viscous rolling friction ``mu M g v``).  The state is
``x = [x1, v1, x2, v2, ..., xN, vN]`` (positions in m, velocities in m/s) and
the input is the traction force ``F`` (N) on each powered unit.  With the
defaults (paper Table 1: M1 = 50 kg, M2 = 25 kg, k = 5 N/m, mu = 0.002,
g = 9.8 m/s^2) it gives the paper's matrix (5) exactly.

The feedback convention used everywhere in locodesign is ``u = -K x``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ProblemError

if TYPE_CHECKING:
    from .sensors import Sensors

def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class StateSpace:
    """A continuous (``dt is None``) or discrete state-space model.

    Matrices are read-only numpy arrays.  Use :meth:`to_control` to hand the
    model to python-control.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()

    def __post_init__(self):
        for name in "ABCD":
            object.__setattr__(self, name, _readonly(np.atleast_2d(getattr(self, name))))

    def to_control(self):
        """The model as a ``control.StateSpace`` (imports python-control)."""
        import control

        return control.ss(
            self.A, self.B, self.C, self.D, 0 if self.dt is None else self.dt,
            states=list(self.state_names) or None,
            inputs=list(self.input_names) or None,
            outputs=list(self.output_names) or None,
        )


@dataclass(frozen=True)
class Plant:
    """An engine and ``N - 1`` cars in a line, joined by coupler springs.

    Parameters
    ----------
    masses : tuple of float
        Mass of each unit in kg, engine first (paper: ``(50.0, 25.0)``).
    stiffness : tuple of float
        Coupler spring constant of each of the ``N - 1`` couplings, N/m.
    mu : float
        Rolling friction coefficient; friction force is ``mu * M * g * v``.
    g : float
        Gravity, m/s^2.
    coupler_damping : tuple of float
        Viscous damping of each coupling, N s/m (0 in the paper).
    powered : tuple of int
        Indices of the units that apply a traction force (one input each).
    sensors : Sensors or None
        What the controllers may measure, with its noise (:mod:`.sensors`); None: the full state.

    Examples
    --------
    >>> p = Plant.paper()
    >>> p.A[1]
    array([-0.1   , -0.0196,  0.1   ,  0.    ])
    """

    masses: tuple[float, ...] = (50.0, 25.0)
    stiffness: tuple[float, ...] = (5.0,)
    mu: float = 0.002
    g: float = 9.8
    coupler_damping: tuple[float, ...] = ()
    powered: tuple[int, ...] = (0,)
    sensors: Sensors | None = None

    def __post_init__(self):
        masses = tuple(float(m) for m in self.masses)
        n_couplings = len(masses) - 1
        stiffness = tuple(float(s) for s in np.broadcast_to(self.stiffness, (n_couplings,)))
        damping = self.coupler_damping if len(self.coupler_damping) else (0.0,) * n_couplings
        damping = tuple(float(c) for c in np.broadcast_to(damping, (n_couplings,)))
        object.__setattr__(self, "masses", masses)
        object.__setattr__(self, "stiffness", stiffness)
        object.__setattr__(self, "coupler_damping", damping)
        object.__setattr__(self, "powered", tuple(int(i) for i in self.powered))
        self._validate()

    def _validate(self):
        if len(self.masses) < 1:
            raise ProblemError("a train needs at least one mass", key="plant.masses")
        if any(not m > 0 for m in self.masses):
            raise ProblemError(f"masses must be > 0 kg, got {list(self.masses)}", key="plant.masses")
        if any(not s > 0 for s in self.stiffness):
            raise ProblemError(f"coupler stiffness must be > 0 N/m, got {list(self.stiffness)}", key="plant.k")
        if any(not c >= 0 for c in self.coupler_damping):
            raise ProblemError("coupler damping must be >= 0 N s/m", key="plant.coupler_damping")
        if not self.mu >= 0:
            raise ProblemError(f"mu must be >= 0, got {self.mu}", key="plant.mu")
        if not self.g > 0:
            raise ProblemError(f"g must be > 0 m/s^2, got {self.g}", key="plant.g")
        if not self.powered or len(set(self.powered)) != len(self.powered) or any(
            not 0 <= i < len(self.masses) for i in self.powered
        ):
            raise ProblemError(
                f"powered units must be distinct indices in 0..{len(self.masses) - 1}, got {list(self.powered)}",
                key="plant.powered",
            )

    # -- construction -----------------------------------------------------
    @classmethod
    def paper(cls) -> "Plant":
        """The paper's engine-car model, Table 1."""
        return cls()

    @classmethod
    def train(cls, n_units: int, engine_mass: float = 50.0, car_mass: float = 25.0,
              k: float = 5.0, mu: float = 0.002, g: float = 9.8,
              coupler_damping: float = 0.0, powered: tuple[int, ...] = (0,)) -> "Plant":
        """A uniform train: one engine and ``n_units - 1`` equal cars."""
        masses = (engine_mass,) + (car_mass,) * (n_units - 1)
        return cls(masses, (k,) * (n_units - 1), mu, g, (coupler_damping,) * (n_units - 1), powered)

    def with_parameters(self, mu: float | None = None, k: float | None = None, masses=None) -> "Plant":
        """A copy with another friction coefficient, every stiffness set to ``k``, and/or other
        masses (one per unit, kg: a train with other loads)."""
        changes = {}
        if mu is not None:
            changes["mu"] = float(mu)
        if k is not None:
            changes["stiffness"] = (float(k),) * len(self.stiffness)
        if masses is not None:
            masses = tuple(float(m) for m in masses)
            if len(masses) != self.n_units:
                raise ProblemError(f"masses has {len(masses)} entries, expected {self.n_units} (one per unit)")
            changes["masses"] = masses
        return replace(self, **changes)

    # -- sizes and names ----------------------------------------------------
    @property
    def n_units(self) -> int:
        return len(self.masses)

    @property
    def n_states(self) -> int:
        return 2 * self.n_units

    @property
    def n_inputs(self) -> int:
        return len(self.powered)

    @property
    def k(self) -> float:
        """The coupler stiffness when all couplings share one value (else the first)."""
        return self.stiffness[0] if self.stiffness else float("nan")

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(f"{q}{i + 1}" for i in range(self.n_units) for q in ("x", "v"))

    @property
    def input_names(self) -> tuple[str, ...]:
        return ("F",) if self.n_inputs == 1 else tuple(f"F{i + 1}" for i in self.powered)

    # -- matrices -------------------------------------------------------------
    def _coupling_matrix(self, values) -> np.ndarray:
        """Force matrix of springs (or dampers) between neighbouring units.

        Row i, column j: force on unit i per unit displacement (velocity) of j.
        """
        n = self.n_units
        L = np.zeros((n, n))
        for j, c in enumerate(values):
            L[j, j] -= c
            L[j + 1, j + 1] -= c
            L[j, j + 1] += c
            L[j + 1, j] += c
        return L

    def _assemble(self, stiffness_forces: np.ndarray, velocity_forces: np.ndarray,
                  kinematics: bool = True) -> np.ndarray:
        """State matrix from force-per-position and force-per-velocity matrices.

        Divides by the masses (rather than multiplying by 1/M) so that entries
        are bit-for-bit the paper's ``k/M1`` etc.
        """
        n = self.n_units
        masses = np.asarray(self.masses)[:, None]
        A = np.zeros((2 * n, 2 * n))
        if kinematics:
            A[0::2, 1::2] = np.eye(n)
        A[1::2, 0::2] = stiffness_forces / masses
        A[1::2, 1::2] = velocity_forces / masses
        return A

    @cached_property
    def A(self) -> np.ndarray:
        """State matrix; for N = 2 the paper's matrix (5)."""
        A = self._assemble(self._coupling_matrix(self.stiffness), self._coupling_matrix(self.coupler_damping))
        A[1::2, 1::2] -= self.mu * self.g * np.eye(self.n_units)
        return _readonly(A)

    @cached_property
    def B(self) -> np.ndarray:
        """Input matrix: 1/M_i in the velocity row of each powered unit."""
        B = np.zeros((self.n_states, self.n_inputs))
        for col, unit in enumerate(self.powered):
            B[2 * unit + 1, col] = 1.0 / self.masses[unit]
        return _readonly(B)

    def output_matrix(self, output: str) -> np.ndarray:
        """Row vector C of a named output.

        ``"v1"`` is the engine velocity (the paper's output);
        ``"coupler_deflection"`` is ``x1 - x2``; ``"deflection<j>"`` is the
        j-th coupler's ``x_j - x_{j+1}``; ``"coupler_force<j>"`` the force in it,
        ``k_j (x_j - x_{j+1}) + c_j (v_j - v_{j+1})`` (N, tension positive: what a
        draft-gear load cell measures); any state name (``"x2"``) is that state.
        """
        C = np.zeros((1, self.n_states))
        if output == "coupler_deflection" and self.n_units > 1:
            output = "deflection1"
        if output.startswith("coupler_force") and output[13:].isdigit():
            j = int(output[13:])
            if not 1 <= j < self.n_units:
                raise ProblemError(f"unknown output {output!r}: the train has {self.n_units - 1} couplings")
            C[0, 2 * (j - 1)], C[0, 2 * j] = self.stiffness[j - 1], -self.stiffness[j - 1]
            C[0, 2 * j - 1], C[0, 2 * j + 1] = self.coupler_damping[j - 1], -self.coupler_damping[j - 1]
            return _readonly(C)
        if output.startswith("deflection") and output[10:].isdigit():
            j = int(output[10:])
            if not 1 <= j < self.n_units:
                raise ProblemError(f"unknown output {output!r}: the train has {self.n_units - 1} couplings")
            C[0, 2 * (j - 1)] = 1.0
            C[0, 2 * j] = -1.0
            return _readonly(C)
        if output in self.state_names:
            C[0, self.state_names.index(output)] = 1.0
            return _readonly(C)
        raise ProblemError(
            f"unknown output {output!r}; expected one of v1, coupler_deflection, deflection<j>, coupler_force<j>, "
            + ", ".join(self.state_names)
        )

    def sensor_matrix(self, outputs) -> np.ndarray:
        """Rows of the named outputs (see :meth:`output_matrix`): ``y = C x``, shape ``(len(outputs), n)``."""
        return _readonly(np.vstack([self.output_matrix(o) for o in outputs]))

    @cached_property
    def rigid_direction(self) -> np.ndarray:
        """The rigid-body mode: every position moved alike, ``A r = 0`` (unit length)."""
        r = np.zeros(self.n_states)
        r[0::2] = 1.0
        return _readonly(r / np.linalg.norm(r))

    @cached_property
    def relative_coordinates(self) -> np.ndarray:
        """``T`` with ``z = T x = [deflections, velocities]``: everything but the train's position.

        ``T A = (T A T^+) T`` exactly (positions enter only through deflections), so z has a
        closed model; a sensor or a gain that does not see the position factors through T.
        """
        return _readonly(np.vstack([self.deflection_matrix, np.eye(self.n_states)[1::2]]))

    @cached_property
    def force_input(self) -> np.ndarray:
        """``E``: a force (N) on each unit, one column per unit (process noise, disturbances)."""
        E = np.zeros((self.n_states, self.n_units))
        E[1::2] = np.diag(1.0 / np.asarray(self.masses))
        return _readonly(E)

    @cached_property
    def C(self) -> np.ndarray:
        """The paper's output y = v1."""
        return self.output_matrix("v1")

    @property
    def D(self) -> np.ndarray:
        return _readonly(np.zeros((1, self.n_inputs)))

    @cached_property
    def deflection_matrix(self) -> np.ndarray:
        """Rows ``x_j - x_{j+1}``: every coupler's deflection, m."""
        rows = [self.output_matrix(f"deflection{j}")[0] for j in range(1, self.n_units)]
        return _readonly(np.array(rows).reshape(-1, self.n_states))

    @cached_property
    def coupler_force_matrix(self) -> np.ndarray:
        """Rows ``k_j (x_j - x_{j+1}) + c_j (v_j - v_{j+1})``: every coupler's force, N (tension positive)."""
        rows = [self.output_matrix(f"coupler_force{j}")[0] for j in range(1, self.n_units)]
        return _readonly(np.array(rows).reshape(-1, self.n_states))

    def state_space(self, output: str = "v1") -> StateSpace:
        """The plant from F to a named output (default the paper's v1)."""
        return StateSpace(self.A, self.B, self.output_matrix(output), np.zeros((1, self.n_inputs)),
                          None, self.state_names, self.input_names, (output,))

    # -- structure used by robust designs and sweeps ------------------------------
    def affine_split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A0, A_mu, A_k)`` with ``A(mu, k) = A0 + mu A_mu + k A_k``.

        ``k`` scales every coupling together (all share one stiffness when
        the split is used over a box).  Exact: A has no products of mu and k.
        """
        n = self.n_units
        zeros = np.zeros((n, n))
        A_mu = np.zeros((2 * n, 2 * n))
        A_mu[1::2, 1::2] = -self.g * np.eye(n)
        A_k = self._assemble(self._coupling_matrix(np.ones(n - 1)), zeros, kinematics=False)
        A0 = self._assemble(zeros, self._coupling_matrix(self.coupler_damping))
        return _readonly(A0), _readonly(A_mu), _readonly(A_k)

    def A_at(self, mu, k) -> np.ndarray:
        """State matrices at arrays of (mu, k): shape ``broadcast(mu, k).shape + (n, n)``."""
        A0, A_mu, A_k = self.affine_split()
        mu = np.asarray(mu, dtype=float)[..., None, None]
        k = np.asarray(k, dtype=float)[..., None, None]
        return A0 + mu * A_mu + k * A_k

    def discretize(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold ``(Ad, Bd)`` at sample time ``dt`` seconds (exact)."""
        return zoh(self.A, self.B, dt)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation through one matrix exponential."""
    from scipy.linalg import expm

    if not dt > 0:
        raise ProblemError(f"dt must be > 0 s, got {dt}", key="dt")
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return _readonly(E[:n, :n]), _readonly(E[:n, n:])
