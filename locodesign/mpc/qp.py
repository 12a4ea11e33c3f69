"""The condensed MPC quadratic program, built once in numpy.

Model: zero-order hold at ``dt`` of the plant, in *task coordinates* ``z = T x``
with error ``e = z - z_ss`` and input error ``F - F_ss``:

- regulation (the paper's impulse): ``T = I``, ``z_ss = 0``, ``F_ss = 0``;
- speed task (``v_ref``): ``z = [deflections, velocities]`` (positions drop out,
  so the rigid-body mode is not in the cost), ``z_ss`` has every velocity at
  ``v_ref`` and each coupler stretched to pull the friction of the cars behind
  it, ``F_ss = mu g sum(M) v_ref``.

Cost ``sum_{i<N} e_i'Q e_i + (F_i - F_ss)'R(F_i - F_ss) + e_N'P e_N`` with P from the
discrete Riccati equation (so the unconstrained MPC *is* the infinite-horizon
LQR).  The decision vector is ``w = [u~_0 .. u~_{N-1}, s~]`` with the force
scaled, ``F = F_max u~`` (``|u~| <= 1``: well conditioned whatever the masses),
and deflection slacks ``s = deflection_max s~ >= 0`` with an exact L1 penalty
(plus a tiny quadratic so that H is positive definite for DAQP); in a
multi-stage problem one slack per step bounds every scenario's violation, so
the penalty falls on the worst scenario and the QP stays small.

Everything the state enters is affine in ``theta = [x, F_prev, 1]``:
``g = G theta``, ``lba = lba0 + La theta``, ``uba = uba0 + Ua theta``.
Multi-stage (robust) MPC stacks one such scenario per (mu, k) with the first
move shared (non-anticipativity), see :func:`multi_stage`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from ..errors import ProblemError
from ..plant import Plant, zoh

SLACK_QUADRATIC = 1e-6   # relative to the L1 penalty: keeps H positive definite


@dataclass(frozen=True)
class Task:
    """Task coordinates ``z = T x`` and the steady state ``(z_ss, F_ss)`` to regulate to."""

    T: np.ndarray
    z_ss: np.ndarray
    F_ss: np.ndarray
    deflection_rows: np.ndarray   # rows of z giving each coupler deflection
    names: tuple[str, ...]


def regulation_task(plant: Plant) -> Task:
    n = plant.n_states
    return Task(np.eye(n), np.zeros(n), np.zeros(plant.n_inputs), plant.deflection_matrix, plant.state_names)


def speed_task(plant: Plant, v_ref: float) -> Task:
    """Coordinates ``[d_1 .. d_{N-1}, v_1 .. v_N]`` and the cruise at ``v_ref``."""
    if plant.n_inputs != 1 or plant.powered != (0,):
        raise ProblemError("the speed task (v_ref) needs the engine as the only powered unit", key="v_ref")
    nu = plant.n_units
    T = np.vstack([plant.deflection_matrix, np.eye(plant.n_states)[1::2]])
    friction = plant.mu * plant.g * np.asarray(plant.masses) * v_ref
    # Coupler j pulls every car behind it: k_j d_j = friction of units j+1 .. N (viscous coupler
    # damping carries nothing in steady state, when all velocities are equal).
    deflections = np.array([friction[j + 1:].sum() / plant.stiffness[j] for j in range(nu - 1)])
    z_ss = np.concatenate([deflections, np.full(nu, v_ref)])
    rows = np.eye(len(z_ss))[: nu - 1]
    names = tuple(f"d{j + 1}" for j in range(nu - 1)) + tuple(f"v{i + 1}" for i in range(nu))
    return Task(T, z_ss, np.array([friction.sum()]), rows, names)


def task_model(plant: Plant, task: Task, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH model of ``z = T x``: exact, because A depends on positions only through deflections."""
    Tp = np.linalg.pinv(task.T)
    Az = task.T @ plant.A @ Tp
    if not np.allclose(Az @ task.T, task.T @ plant.A, atol=1e-12 * max(1.0, np.abs(plant.A).max())):
        raise ProblemError("the task coordinates do not give a closed model")
    return zoh(Az, task.T @ plant.B, dt)


@dataclass(frozen=True)
class MpcSettings:
    """The numbers of one MPC problem (see :class:`locodesign.problem.MpcSpec`)."""

    dt: float
    horizon: int
    F_max: float
    Q: np.ndarray
    R: np.ndarray
    dF_max: float | None = None
    deflection_max: float | None = None
    deflection_penalty: float = 1e4
    deflection_soft: bool = True


@dataclass(frozen=True)
class CondensedQP:
    """``min 1/2 w'Hw + (G theta)'w``, ``lbx <= w <= ubx``, ``lba0 + La theta <= A w <= uba0 + Ua theta``."""

    H: np.ndarray
    G: np.ndarray
    A: np.ndarray
    lba0: np.ndarray
    La: np.ndarray
    uba0: np.ndarray
    Ua: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    n_moves: int            # entries of w that are scaled forces (the rest are slacks)
    F_scale: float          # F = F_scale * w[:m]
    n_inputs: int
    n_states: int           # length of x in theta

    def theta(self, x, F_prev) -> np.ndarray:
        return np.concatenate([np.asarray(x, dtype=float), np.atleast_1d(F_prev).astype(float), [1.0]])

    def bounds(self, theta):
        return self.lba0 + self.La @ theta, self.uba0 + self.Ua @ theta

    def unconstrained_first_move(self) -> np.ndarray:
        """``dF0/dtheta`` with no constraint active: ``-(H^-1 G)`` first rows, scaled to newtons."""
        return -self.F_scale * np.linalg.solve(self.H, self.G)[: self.n_inputs]

    def violations(self, w, theta) -> tuple[float, float]:
        """Largest violation by ``w`` of the bounds (scaled force) and of the rows
        (rate rows in N, deflection rows in m)."""
        moves = slice(0, self.n_moves)     # slack bounds (s >= 0) are part of the soft limit, not hard
        bound = float(max(0.0, np.max(self.lbx[moves] - w[moves]), np.max(w[moves] - self.ubx[moves])))
        row = 0.0
        if self.A.size:
            lba, uba = self.bounds(theta)
            Aw = self.A @ w
            row = float(max(0.0, np.max(lba - Aw), np.max(Aw - uba)))
        return bound, row

    def violation(self, w, theta) -> float:
        return max(self.violations(w, theta))


def _prediction(Ad, Bd, N):
    """``Phi`` (N n x n) and ``Gamma`` (N n x N m): stacked ``x_1 .. x_N`` from ``x_0`` and the moves."""
    n, m = Bd.shape
    Phi = np.zeros((N * n, n))
    Gamma = np.zeros((N * n, N * m))
    P = np.eye(n)
    powers = [np.eye(n)]
    for i in range(N):
        P = Ad @ P
        Phi[i * n:(i + 1) * n] = P
        powers.append(P)
    for i in range(N):
        for j in range(i + 1):
            Gamma[i * n:(i + 1) * n, j * m:(j + 1) * m] = powers[i - j] @ Bd
    return Phi, Gamma


def terminal_weight(Ad, Bd, Q, R) -> np.ndarray:
    P = solve_discrete_are(Ad, Bd, Q, R)
    return 0.5 * (P + P.T)


def scenario_qp(plant: Plant, task: Task, s: MpcSettings) -> "ScenarioPieces":
    """The cost and constraint pieces of one scenario, as affine maps of theta and U~."""
    Ad, Bd = task_model(plant, task, s.dt)
    n, m = Bd.shape
    N = s.horizon
    P = terminal_weight(Ad, Bd, s.Q, s.R)
    Phi, Gamma = _prediction(Ad, Bd, N)
    nx = plant.n_states
    n_theta = nx + m + 1
    # e_0 = T x - z_ss  ->  as a map of theta
    E0 = np.zeros((n, n_theta))
    E0[:, :nx] = task.T
    E0[:, -1] = -task.z_ss
    # U (newtons) = F_max U~ ; V = U - F_ss (each step)
    Uss = np.zeros((N * m, n_theta))
    Uss[:, -1] = np.tile(task.F_ss, N)
    # stacked errors e_1..e_N = L theta + Gs U~
    L = Phi @ E0 - Gamma @ Uss
    Gs = Gamma * s.F_max
    Qbar = np.kron(np.eye(N), s.Q)
    Qbar[-n:, -n:] = P
    Rbar = np.kron(np.eye(N), s.R)
    H = 2 * (Gs.T @ Qbar @ Gs + s.F_max**2 * Rbar)
    G = 2 * (Gs.T @ Qbar @ L - s.F_max * Rbar @ Uss)
    return ScenarioPieces(H, G, L, Gs, Ad, Bd, P, task)


@dataclass(frozen=True)
class ScenarioPieces:
    H: np.ndarray
    G: np.ndarray
    L: np.ndarray       # e_{1..N} = L theta + Gs U~
    Gs: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    P: np.ndarray
    task: Task


def blocking_matrix(n_steps: int, block: int) -> np.ndarray:
    """``(n_steps, n_blocks)``: move blocking, each block holds one force for ``block`` steps."""
    n_blocks = -(-n_steps // block)
    M = np.zeros((n_steps, n_blocks))
    for i in range(n_steps):
        M[i, i // block] = 1.0
    return M


def multi_stage(plants: list[Plant], tasks: list[Task], s: MpcSettings,
                branch_block: int = 1) -> tuple[CondensedQP, list[ScenarioPieces]]:
    """One condensed QP over scenarios that share the first move (robust horizon 1).

    With one scenario it is the ordinary MPC.  ``w = [u~_0, rest_1, .., rest_S, slacks]``;
    with ``branch_block > 1`` each scenario's later moves are held for that many steps
    (move blocking), which keeps the dense QP small enough for a sample time of 0.1 s.
    Force limits hold exactly either way (a held force is one of the variables).
    """
    pieces = [scenario_qp(p, t, s) for p, t in zip(plants, tasks)]
    S = len(pieces)
    m = pieces[0].Bd.shape[1]
    N = s.horizon
    block = blocking_matrix(N - 1, branch_block if S > 1 else 1)
    expand = np.kron(block, np.eye(m))            # (N-1) m x n_rest
    n_rest = expand.shape[1]
    n_moves = m + S * n_rest
    n_theta = plants[0].n_states + m + 1
    n_defl = pieces[0].task.deflection_rows.shape[0] if s.deflection_max is not None else 0
    n_slack = N * n_defl if s.deflection_soft else 0   # shared by the scenarios: the worst one pays
    nw = n_moves + n_slack
    H = np.zeros((nw, nw))
    G = np.zeros((nw, n_theta))
    rows_A, lo0, La, up0, Ua = [], [], [], [], []
    selections = []
    for j, pc in enumerate(pieces):
        # U~_j = E_j w
        E = np.zeros((N * m, nw))
        E[:m, :m] = np.eye(m)
        E[m:, m + j * n_rest: m + (j + 1) * n_rest] = expand
        selections.append(E)
        H += E.T @ pc.H @ E / S
        G += E.T @ pc.G / S
        if s.dF_max is not None:
            # F_i - F_{i-1} in [-dF, dF]; F_{-1} = F_prev (theta)
            D = (np.eye(N * m) - np.eye(N * m, k=-m)) * s.F_max
            rows = D @ E
            prev = np.zeros((N * m, n_theta))
            prev[:m, plants[0].n_states:plants[0].n_states + m] = np.eye(m)
            if j > 0:   # the first move's rate row is the same for every scenario
                rows, prev = rows[m:], prev[m:]
            # Inside a held block (move blocking) the rate row is 0 <= dF: drop it.
            keep = np.any(rows != 0, axis=1) | np.any(prev != 0, axis=1)
            rows, prev = rows[keep], prev[keep]
            rows_A.append(rows)
            lo0.append(np.full(len(rows), -s.dF_max))
            up0.append(np.full(len(rows), s.dF_max))
            La.append(prev)
            Ua.append(prev)
        if n_defl:
            # |C_d (e_i + z_ss)| <= d_max + s_i  (i = 1..N), slack s = d_max s~
            Cd = np.kron(np.eye(N), pc.task.deflection_rows)
            offset = np.zeros((N * n_defl, n_theta))
            offset[:, -1] = np.tile(pc.task.deflection_rows @ pc.task.z_ss, N)
            dmap = Cd @ pc.L + offset
            slack = np.zeros((N * n_defl, nw))
            if s.deflection_soft:
                slack[:, n_moves:] = -s.deflection_max * np.eye(N * n_defl)
            for sign in (1.0, -1.0):
                rows_A.append(sign * Cd @ pc.Gs @ E + slack)
                lo0.append(np.full(N * n_defl, -np.inf))
                La.append(np.zeros((N * n_defl, n_theta)))
                up0.append(np.full(N * n_defl, s.deflection_max))
                Ua.append(-sign * dmap)
    if n_slack:
        rho = s.deflection_penalty * s.deflection_max   # penalty per unit of scaled slack
        G[n_moves:, -1] += rho
        H[n_moves:, n_moves:] += SLACK_QUADRATIC * rho * np.eye(n_slack)
    H = 0.5 * (H + H.T)
    A = np.vstack(rows_A) if rows_A else np.zeros((0, nw))
    cat = lambda parts, width: np.vstack(parts) if parts else np.zeros((0, width))
    lbx = np.concatenate([-np.ones(n_moves), np.zeros(n_slack)])
    ubx = np.concatenate([np.ones(n_moves), np.full(n_slack, np.inf)])
    qp = CondensedQP(H, G, A, np.concatenate(lo0) if lo0 else np.zeros(0), cat(La, n_theta),
                     np.concatenate(up0) if up0 else np.zeros(0), cat(Ua, n_theta), lbx, ubx, n_moves,
                     s.F_max, m, plants[0].n_states)
    return qp, pieces
