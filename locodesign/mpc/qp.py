"""The condensed MPC quadratic program, built once in numpy.

Model: zero-order hold at ``dt`` of the plant, in *task coordinates* ``z = T x``
with error ``e = z - z_ss`` and input error ``F - F_ss``:

- regulation (the paper's impulse): ``T = I``, ``z_ss = 0``, ``F_ss = 0``;
- speed task (``v_ref``): ``z = [deflections, velocities]`` (positions drop out,
  so the rigid-body mode is not in the cost), ``z_ss`` has every velocity at
  ``v_ref`` and each coupler stretched to pull the resistance of the units behind
  it, ``F_ss`` the traction that holds the train at ``v_ref``.

Offset-free speed tracking (Pannocchia & Rawlings 2003; Maeder, Borrelli &
Morari 2009): the speed task's model carries an unknown constant force ``d_i``
on every unit (a grade, a wrong mu), estimated on line by
:class:`~locodesign.mpc.observer.DisturbanceObserver`.  The steady state is
affine in it, ``z_ss = z0 + Zd d``, ``F_ss = f0 + Fd d``, and in error
coordinates the disturbance cancels from the prediction, so the QP only sees
``d`` through its target.  With several powered units the steady traction is
split by the input weight, ``F_ss = R^-1 1 (1' R^-1 1)^-1 F_total``.

Cost ``sum_{i<N} e_i'Q e_i + (F_i - F_ss)'R(F_i - F_ss) + e_N'P e_N`` with P from the
discrete Riccati equation (so the unconstrained MPC *is* the infinite-horizon
LQR).  The decision vector is ``w = [u~_0 .. u~_{N-1}, s~]`` with each force
scaled, ``F_j = scale_j u~_j`` (``scale_j = max(F_max_j, -F_min_j)``, so
``F_min_j/scale_j <= u~_j <= F_max_j/scale_j`` is well conditioned whatever the
masses), and deflection slacks ``s = deflection_max s~ >= 0`` with an exact L1
penalty (plus a tiny quadratic so that H is positive definite for DAQP); in a
multi-stage problem one slack per checked step bounds every scenario's
violation, so the penalty falls on the worst scenario and the QP stays small.

In-train (coupler) force limits ``f_min_j <= k_j delta_j + c_j (v_j - v_j+1) <= f_max_j``
(the plant's ``coupler_force<j>`` outputs, N, tension positive) are soft too, in rows
scaled by ``1/fscale_j`` (``fscale_j = max(f_max_j, -f_min_j)``) on the checked steps
(:func:`coupler_checked_steps`), with one slack ``s = max(fscale) s~ >= 0`` (N) that
bounds the worst excess of every coupler, step and scenario, so the QP is never
infeasible because of them and grows by one variable.  Its L1 penalty is exact away
from infeasibility; where it is not, the controller's hard re-solve makes it so (see
:func:`coupler_penalty`).

Everything the state enters is affine in ``theta = [x, F_prev, 1, d_1, .., d_S]``
(one disturbance estimate per scenario): ``g = G theta``,
``lba = lba0 + La theta``, ``uba = uba0 + Ua theta``.  Multi-stage (robust) MPC
stacks one such scenario per (mu, k) with the first move shared
(non-anticipativity), see :func:`multi_stage`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import solve_discrete_are

from ..model.plant import Plant, zoh

SLACK_QUADRATIC = 1e-6   # relative to the L1 penalty: keeps H positive definite
DENSE_CHECK_STEPS = 10   # multi-stage: deflection limits on every one of the first steps, then once per block
COUPLER_DENSE_STEPS = 10  # coupler force limits on every one of the first steps of the horizon ...
COUPLER_STRIDE = 5        # ... then on every 5th (the prediction is smooth at that scale: see coupler_checked_steps)
COUPLER_PENALTY_RATIO = 1e4   # automatic coupler penalty per scaled slack: this times the largest diagonal of H


@dataclass(frozen=True)
class Task:
    """Task coordinates ``z = T x`` and the steady state to regulate to.

    The steady state is affine in the disturbance estimate ``d`` (one force per
    unit, N; none for regulation): ``z_ss = z0 + Zd d``, ``F_ss = f0 + Fd d``.
    ``E`` is where ``d`` enters the continuous model, in task coordinates.
    """

    T: np.ndarray
    z0: np.ndarray
    Zd: np.ndarray
    f0: np.ndarray
    Fd: np.ndarray
    E: np.ndarray
    deflection_rows: np.ndarray   # rows of z giving each coupler deflection
    names: tuple[str, ...]
    v_ref: float | None = None

    @property
    def n_disturbances(self) -> int:
        return self.Zd.shape[1]

    def z_ss(self, d=None) -> np.ndarray:
        return self.z0 if d is None or not self.n_disturbances else self.z0 + self.Zd @ d

    def F_ss(self, d=None) -> np.ndarray:
        return self.f0 if d is None or not self.n_disturbances else self.f0 + self.Fd @ d


def regulation_task(plant: Plant) -> Task:
    """Back to rest: ``T = I``, no disturbance model."""
    n, m = plant.n_states, plant.n_inputs
    return Task(np.eye(n), np.zeros(n), np.zeros((n, 0)), np.zeros(m), np.zeros((m, 0)), np.zeros((n, 0)),
                plant.deflection_matrix, plant.state_names)


def traction_split(R: np.ndarray) -> np.ndarray:
    """Weights ``w`` (sum 1) that share a total steady traction among the powered units at least cost ``F'RF``."""
    ones = np.ones(R.shape[0])
    w = np.linalg.solve(R, ones)
    return w / (ones @ w)


def speed_task(plant: Plant, v_ref: float, R: np.ndarray | None = None) -> Task:
    """Coordinates ``[d_1 .. d_{N-1}, v_1 .. v_N]`` and the cruise at ``v_ref``, offset-free.

    Unit ``i`` in steady state: ``F_i + d_i - c_i v + k_{i-1} delta_{i-1} - k_i delta_i = 0``
    with ``c_i = mu M_i g``, so the coupler behind unit ``j`` carries
    ``k_j delta_j = sum_{i > j} (c_i v - F_i - d_i)`` (viscous coupler damping carries
    nothing when all velocities are equal) and the total traction is ``sum_i (c_i v - d_i)``.
    """
    nu, m = plant.n_units, plant.n_inputs
    R = np.eye(m) if R is None else np.asarray(R, dtype=float)
    T = np.vstack([plant.deflection_matrix, np.eye(plant.n_states)[1::2]])
    c = plant.mu * plant.g * np.asarray(plant.masses)
    split = traction_split(R)
    f0 = split * c.sum() * v_ref
    Fd = -np.outer(split, np.ones(nu))
    # Traction on each unit (N x ...): zero on unpowered units.
    on_unit = np.zeros((nu, m))
    on_unit[list(plant.powered), np.arange(m)] = 1.0
    unit_f0, unit_Fd = on_unit @ f0, on_unit @ Fd
    behind = np.triu(np.ones((nu - 1, nu)), k=1)   # row j sums units j+1 .. N (0-based: units > j)
    k = np.asarray(plant.stiffness)[:, None] if nu > 1 else np.zeros((0, 1))
    delta0 = (behind @ (c * v_ref - unit_f0))[:, None] / k if nu > 1 else np.zeros((0, 1))
    delta_d = (behind @ (-unit_Fd - np.eye(nu))) / k if nu > 1 else np.zeros((0, nu))
    z0 = np.concatenate([delta0.ravel(), np.full(nu, float(v_ref))])
    Zd = np.vstack([delta_d, np.zeros((nu, nu))])
    E = np.zeros((plant.n_states, nu))
    E[1::2] = np.diag(1.0 / np.asarray(plant.masses))
    rows = np.eye(len(z0))[: nu - 1]
    names = tuple(f"d{j + 1}" for j in range(nu - 1)) + tuple(f"v{i + 1}" for i in range(nu))
    return Task(T, z0, Zd, f0, Fd, T @ E, rows, names, float(v_ref))


def task_model(plant: Plant, task: Task, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH model ``z+ = Ad z + Bd F + Ed d`` of ``z = T x``: exact, because A depends on positions
    only through deflections."""
    Tp = np.linalg.pinv(task.T)
    Az = task.T @ plant.A @ Tp
    if not np.allclose(Az @ task.T, task.T @ plant.A, atol=1e-12 * max(1.0, np.abs(plant.A).max())):
        raise ValueError("the task coordinates do not give a closed model")
    Bz = np.hstack([task.T @ plant.B, task.E])
    Ad, Bdd = zoh(Az, Bz, dt)
    m = plant.n_inputs
    return Ad, Bdd[:, :m], Bdd[:, m:]


@dataclass(frozen=True)
class MpcSettings:
    """The numbers of one MPC problem (see :class:`locodesign.problem.MpcSpec`).

    ``F_min`` and ``F_max`` hold one bound per powered unit (N); ``dF_max`` one rate
    limit per powered unit (N per sample) or None.
    """

    dt: float
    horizon: int
    F_min: np.ndarray
    F_max: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dF_max: np.ndarray | None = None
    deflection_max: float | None = None
    deflection_penalty: float = 1e4
    deflection_soft: bool = True
    coupler_force_max: np.ndarray | None = None
    coupler_force_min: np.ndarray | None = None
    coupler_penalty: float | None = None
    move_block: int = 1

    @property
    def coupler_scale(self) -> np.ndarray | None:
        """Per coupler, the force (N) that a scaled coupler row or slack of 1 stands for."""
        if self.coupler_force_max is None:
            return None
        return np.maximum(self.coupler_force_max, -np.asarray(self.coupler_force_min))

    @property
    def scale(self) -> np.ndarray:
        """Per powered unit, the force that scaled move 1 stands for (N)."""
        return np.maximum(self.F_max, -self.F_min)


@dataclass(frozen=True)
class CondensedQP:
    """``min 1/2 w'Hw + (G theta)'w``, ``lbx <= w <= ubx``, ``lba0 + La theta <= A w <= uba0 + Ua theta``.

    ``theta = [x, F_prev, 1, d_1 .. d_S]``; the first ``n_inputs`` entries of ``w``
    are the scaled first move, ``F = scale * w[:n_inputs]``.
    """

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
    scale: np.ndarray       # F = scale * w[:m], per input
    n_inputs: int
    n_states: int           # length of x in theta
    n_disturbances: int = 0  # per scenario
    n_scenarios: int = 1
    plan: np.ndarray | None = None   # (N m, nw): the nominal scenario's move sequence in newtons
    F_min: np.ndarray | None = None  # the force limits in newtons, exactly (scale * lbx may round past them)
    F_max: np.ndarray | None = None
    coupler_slacks: slice | None = None       # the entry of w that is the coupler slack s~
    coupler_rho: float | None = None          # its L1 penalty (cost per max(fscale) newtons)

    def coupler_slack(self, w) -> float:
        """The coupler slack of ``w`` (scaled: 1 is the largest coupler force scale), 0 without."""
        if self.coupler_slacks is None:
            return 0.0
        return float(max(0.0, np.max(np.asarray(w)[self.coupler_slacks])))

    def hardened(self) -> "CondensedQP | None":
        """The same QP with hard coupler limits: without the coupler slacks (their columns dropped, not
        fixed at 0: a pair of opposite bounds on one variable is degenerate for an active-set solver,
        and CVXPY's DAQP data then came back "infeasible" where the hard QP is not); None without them."""
        if self.coupler_slacks is None:
            return None
        keep = np.setdiff1d(np.arange(self.H.shape[0]), np.arange(self.H.shape[0])[self.coupler_slacks])
        return replace(self, H=self.H[np.ix_(keep, keep)], G=self.G[keep], A=self.A[:, keep], lbx=self.lbx[keep],
                       ubx=self.ubx[keep], plan=None if self.plan is None else self.plan[:, keep],
                       coupler_slacks=None, coupler_rho=None)

    def theta(self, x, F_prev, disturbances=None) -> np.ndarray:
        parts = [np.asarray(x, dtype=float), np.asarray(F_prev, dtype=float).reshape(self.n_inputs), [1.0]]
        if self.n_disturbances:
            d = np.zeros(self.n_scenarios * self.n_disturbances) if disturbances is None else disturbances
            parts.append(np.asarray(d, dtype=float).ravel())
        return np.concatenate(parts)

    def bounds(self, theta):
        return self.lba0 + self.La @ theta, self.uba0 + self.Ua @ theta

    def first_move(self, w) -> np.ndarray:
        return self.scale * np.asarray(w)[: self.n_inputs]

    def unconstrained_first_move(self) -> np.ndarray:
        """``dF0/dtheta`` with no constraint active: ``-(H^-1 G)`` first rows, in newtons."""
        return -self.scale[:, None] * np.linalg.solve(self.H, self.G)[: self.n_inputs]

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
    """P of the discrete Riccati equation (symmetrised): the terminal cost that makes MPC the infinite-horizon LQR."""
    P = solve_discrete_are(Ad, Bd, Q, R)
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class ScenarioPieces:
    """One scenario's cost and prediction as affine maps of theta and the scaled moves U~."""

    H: np.ndarray
    G: np.ndarray
    L: np.ndarray       # e_{1..N} = L theta + Gs U~
    Gs: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Ed: np.ndarray      # disturbance input of the discrete task model
    P: np.ndarray
    task: Task
    Zmap: np.ndarray    # z_ss = Zmap theta (the target enters through the constant and d_j)


def scenario_qp(plant: Plant, task: Task, s: MpcSettings, index: int = 0, n_scenarios: int = 1) -> ScenarioPieces:
    """The cost and constraint pieces of scenario ``index``, as affine maps of theta and U~."""
    Ad, Bd, Ed = task_model(plant, task, s.dt)
    n, m = Bd.shape
    N = s.horizon
    P = terminal_weight(Ad, Bd, s.Q, s.R)
    Phi, Gamma = _prediction(Ad, Bd, N)
    nx, nd = plant.n_states, task.n_disturbances
    n_theta = nx + m + 1 + n_scenarios * nd
    one = nx + m
    d_cols = slice(one + 1 + index * nd, one + 1 + (index + 1) * nd)
    # z_ss and F_ss as maps of theta: the constant column and this scenario's disturbance columns
    Zmap = np.zeros((n, n_theta))
    Zmap[:, one] = task.z0
    Zmap[:, d_cols] = task.Zd
    Fmap = np.zeros((m, n_theta))
    Fmap[:, one] = task.f0
    Fmap[:, d_cols] = task.Fd
    E0 = -Zmap.copy()                 # e_0 = T x - z_ss
    E0[:, :nx] = task.T
    Uss = np.tile(Fmap, (N, 1))       # F_ss at every step of the horizon
    S = np.kron(np.eye(N), np.diag(s.scale))
    L = Phi @ E0 - Gamma @ Uss        # stacked errors e_1..e_N = L theta + Gs U~
    Gs = Gamma @ S
    Qbar = np.kron(np.eye(N), s.Q)
    Qbar[-n:, -n:] = P
    Rbar = np.kron(np.eye(N), s.R)
    H = 2 * (Gs.T @ Qbar @ Gs + S @ Rbar @ S)
    G = 2 * (Gs.T @ Qbar @ L - S @ Rbar @ Uss)
    return ScenarioPieces(H, G, L, Gs, Ad, Bd, Ed, P, task, Zmap)


def blocking_matrix(n_steps: int, block: int) -> np.ndarray:
    """``(n_steps, n_blocks)``: move blocking, each block holds one force for ``block`` steps."""
    n_blocks = -(-n_steps // block)
    M = np.zeros((n_steps, n_blocks))
    for i in range(n_steps):
        M[i, i // block] = 1.0
    return M


def checked_steps(horizon: int, block: int) -> np.ndarray:
    """Prediction steps (1-based) whose deflection is limited: all of them for one scenario;
    with move blocking the first ``DENSE_CHECK_STEPS`` and then the last step of each block
    (a held move makes the prediction smooth in between: the deflection oscillates with a
    period of seconds, a block is half a second)."""
    if block <= 1:
        return np.arange(1, horizon + 1)
    dense = np.arange(1, min(DENSE_CHECK_STEPS, horizon) + 1)
    sparse = np.arange(DENSE_CHECK_STEPS + block, horizon + 1, block)
    return np.unique(np.concatenate([dense, sparse, [horizon]]))


def coupler_checked_steps(horizon: int) -> np.ndarray:
    """Prediction steps (1-based) whose coupler forces are limited: each of the first
    ``COUPLER_DENSE_STEPS``, then every ``COUPLER_STRIDE``-th and the last.

    The closed loop only ever applies the first move, so what it holds at the samples is
    the limit at step 1 (checked, with its successors, every step); the later rows are
    the look-ahead that keeps the limit reachable.  Between the sparse rows a coupler
    force moves little at 0.1 s samples where the chain modes are seconds long (the
    paper's units: k = 5 N/m, tens of kg; a stiff real draft gear is faster), and a row
    every step of a 50-step horizon on 19 couplers would be 1900 rows.  The price:
    a plan may ride over the limit between the sparse rows and find it out of reach when
    they come close (docs/performance.md); the closed loop measures and reports that.
    """
    dense = np.arange(1, min(COUPLER_DENSE_STEPS, horizon) + 1)
    sparse = np.arange(COUPLER_DENSE_STEPS + COUPLER_STRIDE, horizon + 1, COUPLER_STRIDE)
    return np.unique(np.concatenate([dense, sparse, [horizon]]))


def coupler_force_rows(plant: Plant, task: Task) -> np.ndarray:
    """The plant's ``coupler_force<j>`` outputs (N, tension positive) as rows on the task coordinates z.

    ``C_f = C_z T``: a coupler force depends on deflections and velocities only, which every
    task's coordinates hold (checked).
    """
    C = plant.sensor_matrix([f"coupler_force{j}" for j in range(1, plant.n_units)])
    Cz = C @ np.linalg.pinv(task.T)
    if not np.allclose(Cz @ task.T, C, atol=1e-9 * max(1.0, np.abs(C).max())):
        raise ValueError("the coupler forces are not functions of the task coordinates")
    return Cz


def coupler_penalty(s: MpcSettings, H_moves: np.ndarray) -> float:
    """The L1 penalty ``rho`` of the coupler slack ``s~`` (cost per ``max(fscale)`` newtons of the worst excess).

    Given ``coupler_penalty`` (cost per newton): that times ``max(fscale)``.  By default
    ``COUPLER_PENALTY_RATIO`` times the largest diagonal entry of the moves' Hessian.  The
    penalty is exact (the soft QP's answer is the hard QP's) where ``rho`` exceeds the sum of
    the hard QP's multipliers of the coupler rows (the slack bounds the L-infinity norm of
    the excesses, whose dual norm is the L1 norm of the multipliers).  In scaled units a
    multiplier is the cost of tightening a limit by its force scale, of the order of ``H``
    times the move it takes (at most the width of the force box, 2), so the ratio leaves
    a wide margin in the ordinary case; but near infeasibility the multipliers grow
    without bound (1.4e6 against a default rho of 1.3e6 on one step of the 20-unit bench),
    so no fixed penalty is exact for every state.  That is why the controller solves the
    hard QP again on every step whose answer uses the slack
    (:meth:`locodesign.mpc.controller.MpcController.step`): rho only matters where the
    hard QP is infeasible, where it weighs the excess against the cost.
    """
    if s.coupler_penalty is not None:
        return float(s.coupler_penalty) * float(s.coupler_scale.max())
    return COUPLER_PENALTY_RATIO * float(np.max(np.diag(H_moves)))


def multi_stage(plants: list[Plant], tasks: list[Task], s: MpcSettings,
                branch_block: int = 1) -> tuple[CondensedQP, list[ScenarioPieces]]:
    """One condensed QP over scenarios that share the first move (robust horizon 1).

    With one scenario it is the ordinary MPC.  ``w = [u~_0, rest_1, .., rest_S, slacks]``;
    with ``branch_block > 1`` each scenario's later moves are held for that many steps
    (move blocking), which keeps the dense QP small enough for a sample time of 0.1 s;
    one scenario holds them for ``s.move_block`` steps (1: every move free).
    Force limits hold exactly either way (a held force is one of the variables).
    """
    S = len(plants)
    pieces = [scenario_qp(p, t, s, j, S) for j, (p, t) in enumerate(zip(plants, tasks))]
    m = pieces[0].Bd.shape[1]
    N = s.horizon
    block_size = branch_block if S > 1 else s.move_block
    block = blocking_matrix(N - 1, block_size)
    expand = np.kron(block, np.eye(m))            # (N-1) m x n_rest
    n_rest = expand.shape[1]
    n_moves = m + S * n_rest
    nd = tasks[0].n_disturbances
    n_theta = plants[0].n_states + m + 1 + S * nd
    steps = checked_steps(N, block_size)
    n_defl = pieces[0].task.deflection_rows.shape[0] if s.deflection_max is not None else 0
    n_slack = len(steps) * n_defl if s.deflection_soft else 0   # shared by the scenarios: the worst one pays
    n_couplers = plants[0].n_units - 1 if s.coupler_force_max is not None else 0
    c_steps = coupler_checked_steps(N)
    n_cslack = 1 if n_couplers else 0    # one slack: the worst excess of every coupler, step and scenario
    couplers = slice(n_moves + n_slack, n_moves + n_slack + n_cslack)
    nw = n_moves + n_slack + n_cslack
    H = np.zeros((nw, nw))
    G = np.zeros((nw, n_theta))
    rows_A, lo0, La, up0, Ua = [], [], [], [], []
    scale_rows = np.tile(s.scale, N)
    plan = None
    for j, pc in enumerate(pieces):
        # U~_j = E_j w
        E = np.zeros((N * m, nw))
        E[:m, :m] = np.eye(m)
        E[m:, m + j * n_rest: m + (j + 1) * n_rest] = expand
        if j == 0:
            plan = scale_rows[:, None] * E
        H += E.T @ pc.H @ E / S
        G += E.T @ pc.G / S
        if s.dF_max is not None:
            # F_i - F_{i-1} in [-dF, dF]; F_{-1} = F_prev (theta)
            D = (np.eye(N * m) - np.eye(N * m, k=-m)) * scale_rows[None, :]
            rows = D @ E
            prev = np.zeros((N * m, n_theta))
            prev[:m, plants[0].n_states:plants[0].n_states + m] = np.eye(m)
            limit = np.tile(s.dF_max, N)
            if j > 0:   # the first move's rate row is the same for every scenario
                rows, prev, limit = rows[m:], prev[m:], limit[m:]
            # Inside a held block (move blocking) the rate row is 0 <= dF: drop it.
            keep = np.any(rows != 0, axis=1) | np.any(prev != 0, axis=1)
            rows, prev, limit = rows[keep], prev[keep], limit[keep]
            rows_A.append(rows)
            lo0.append(-limit)
            up0.append(limit)
            La.append(prev)
            Ua.append(prev)
        if n_defl:
            # |C_d z_i| <= d_max + s_i at the checked steps; z_i = e_i + z_ss, slack s = d_max s~
            nz = pc.L.shape[0] // N
            pick = np.zeros((len(steps) * nz, N * nz))
            for r, i in enumerate(steps):
                pick[r * nz:(r + 1) * nz, (i - 1) * nz: i * nz] = np.eye(nz)
            Cd = np.kron(np.eye(len(steps)), pc.task.deflection_rows) @ pick
            offset = np.kron(np.ones((len(steps), 1)), pc.task.deflection_rows @ pc.Zmap)
            dmap = Cd @ pc.L + offset
            slack = np.zeros((len(steps) * n_defl, nw))
            if s.deflection_soft:
                slack[:, n_moves:n_moves + n_slack] = -s.deflection_max * np.eye(n_slack)
            for sign in (1.0, -1.0):
                rows_A.append(sign * Cd @ pc.Gs @ E + slack)
                lo0.append(np.full(len(steps) * n_defl, -np.inf))
                La.append(np.zeros((len(steps) * n_defl, n_theta)))
                up0.append(np.full(len(steps) * n_defl, s.deflection_max))
                Ua.append(-sign * dmap)
        if n_couplers:
            # f_min <= C_f z_i <= f_max at the checked steps, in rows scaled by 1/fscale
            Cz = coupler_force_rows(plants[j], pc.task) / s.coupler_scale[:, None]
            nz = pc.L.shape[0] // N
            pick = np.zeros((len(c_steps) * nz, N * nz))
            for r, i in enumerate(c_steps):
                pick[r * nz:(r + 1) * nz, (i - 1) * nz: i * nz] = np.eye(nz)
            Cf = np.kron(np.eye(len(c_steps)), Cz) @ pick
            fmap = Cf @ pc.L + np.kron(np.ones((len(c_steps), 1)), Cz @ pc.Zmap)
            moves = Cf @ pc.Gs @ E
            # slack s~ in units of the largest force scale: s = max(fscale) s~ newtons on every coupler
            slack = np.zeros((len(c_steps) * n_couplers, nw))
            slack[:, couplers] = np.tile(s.coupler_scale.max() / s.coupler_scale, len(c_steps))[:, None]
            n_rows = len(c_steps) * n_couplers
            upper = np.tile(s.coupler_force_max / s.coupler_scale, len(c_steps))
            lower = np.tile(s.coupler_force_min / s.coupler_scale, len(c_steps))
            rows_A += [moves - slack, moves + slack]
            lo0 += [np.full(n_rows, -np.inf), lower]
            up0 += [upper, np.full(n_rows, np.inf)]
            La += [np.zeros((n_rows, n_theta)), -fmap]
            Ua += [-fmap, np.zeros((n_rows, n_theta))]
    rho_c = None
    if n_couplers:
        rho_c = coupler_penalty(s, H[:n_moves, :n_moves])
        G[couplers, plants[0].n_states + m] += rho_c
        H[couplers, couplers] += SLACK_QUADRATIC * rho_c
    if n_slack:
        rho = s.deflection_penalty * s.deflection_max   # penalty per unit of scaled slack
        deflections = slice(n_moves, n_moves + n_slack)
        G[deflections, plants[0].n_states + m] += rho
        H[deflections, deflections] += SLACK_QUADRATIC * rho * np.eye(n_slack)
    H = 0.5 * (H + H.T)
    A = np.vstack(rows_A) if rows_A else np.zeros((0, nw))
    cat = lambda parts, width: np.vstack(parts) if parts else np.zeros((0, width))
    lb_moves = np.concatenate([s.F_min / s.scale, np.tile(s.F_min / s.scale, S * (n_rest // m))])
    ub_moves = np.concatenate([s.F_max / s.scale, np.tile(s.F_max / s.scale, S * (n_rest // m))])
    lbx = np.concatenate([lb_moves, np.zeros(n_slack + n_cslack)])
    ubx = np.concatenate([ub_moves, np.full(n_slack + n_cslack, np.inf)])
    qp = CondensedQP(H, G, A, np.concatenate(lo0) if lo0 else np.zeros(0), cat(La, n_theta),
                     np.concatenate(up0) if up0 else np.zeros(0), cat(Ua, n_theta), lbx, ubx, n_moves,
                     np.asarray(s.scale, dtype=float), m, plants[0].n_states, nd, S, plan,
                     np.asarray(s.F_min, dtype=float), np.asarray(s.F_max, dtype=float),
                     couplers if n_couplers else None, rho_c)
    return qp, pieces
