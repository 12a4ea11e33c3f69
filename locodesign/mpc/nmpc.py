"""Nonlinear MPC of the speed task on the nonlinear train (``method = "mpc"``, ``model = "nonlinear"``).

The model is the train of :mod:`locodesign.model.nonlinear` made smooth for the
optimiser: Davis ``A tanh(v / 1 mm/s) + B v + C v sqrt(v^2 + eps^2)``; every coupler's
dead band and stiffening points as sums of ``k/2 [(d - e) + sqrt((d - e)^2 + eps^2)]``
terms (``eps`` = 1 mm: the force is within ``k eps / 2`` of the exact piecewise law);
and the route's grade and speed limits as sums of tanh steps 0.5 m wide (a lower limit
complete where it starts, a higher one starting after it), so the prediction *sees
the grade and the limits ahead* at every unit's predicted position.

The problem, multiple shooting with one RK4 step per sample ``dt`` and the move held:

    min  sum_k  w_v sum_i (v_i,k - v_t,k)^2 + w_d sum_j (v_j,k - v_j+1,k)^2
                + R (F_k - F_k-1)^2 + 1e-3 R F_k^2 + rho (s_k + s_k^2)
    s.t. x_0 = x,  x_k+1 = RK4(x_k, F_k),  F_min <= F_k <= F_max,  |F_k - F_k-1| <= dF_max,
         v_i,k <= limit(s_i,k) - margin + s_k,  s_k >= 0        (speed limits soft, exact L1 + L2)

with ``v_t,k`` the planned speed every design follows (``v_ref``, or over a route the target
speed at the engine's position advanced at its present speed: it brakes on the same curves
as the others, and the soft limits are the guard), solved by IPOPT (CasADi ``nlpsol``, SX expanded), warm-started from the previous
solution shifted by one sample (primal and dual).  A move is applied clipped to
``[F_min, F_max]`` (IPOPT may relax a bound by 1e-8 relative; the clip keeps it exact);
a step whose solve fails applies the next move of the last accepted plan (as the
linear MPC's shifted plan).  ``w_v`` and ``w_d`` are the spec's ``velocity_weight`` and
``deflection_weight`` (here on the coupler's *rate*: the model knows the grade, so the
steady deflection is not a fixed target); ``R`` is its force weight, on the move's change.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .controller import SHIFTED_PLAN, StepResult

SMOOTHING = 1e-3          # m and m/s: width of the smooth dead band and of |v|
STEP_WIDTH = 0.5          # m: width of a smoothed grade or limit step
SPEED_PENALTY = 1e3       # per m/s of speed over a limit (L1), and its square (L2)
NO_LIMIT = 1e3            # m/s: the limit where the route has none


@dataclass(frozen=True)
class NmpcPolicy:
    """A built nonlinear MPC: its linear twin (cruise state, limits, display gain) and the train it models.

    Attributes
    ----------
    linear : MpcPolicy
        The linear speed-task MPC of the same spec (its settings, its cruise state).
    model_plant : Plant
        The designs' plant.
    velocity_weight, deflection_weight : float
        Weights of the velocity error and of the couplers' rates.
    train : NonlinearTrain or None
        The train the prediction models (None: the plant's own, linear one).
    """

    linear: object
    model_plant: object
    velocity_weight: float
    deflection_weight: float
    train: object = None
    backend: str = "ipopt"
    _compiled: dict = field(default_factory=dict, compare=False, repr=False)

    route_aware = True   # it is given the true state (the route position included), not a shifted one

    @property
    def settings(self):
        return self.linear.settings

    @property
    def dt(self) -> float:
        return self.linear.dt

    @property
    def v_ref(self):
        return self.linear.v_ref

    @property
    def F_min(self) -> np.ndarray:
        return self.linear.F_min

    @property
    def F_max(self) -> np.ndarray:
        return self.linear.F_max

    @property
    def cruise_state(self):
        return self.linear.cruise_state

    def task_start(self, x0) -> np.ndarray:
        return self.linear.task_start(x0)

    def for_train(self, train) -> "NmpcPolicy":
        """The same MPC predicting with ``train`` (its route, resistance and couplers)."""
        return replace(self, train=train, _compiled={})

    def solver(self):
        """The compiled NLP (built on first use, once per policy)."""
        if "nlp" not in self._compiled:
            self._compiled["nlp"] = _Nlp(self)
        return self._compiled["nlp"]

    def new_controller(self, solvers=None):
        """Fresh run state: no warm start, no plan."""
        return NmpcController(self)

    def simulate(self, plant, x0, t_final: float, disturbance: float = 0.0, grade: float = 0.0, progress=None,
                 controller=None):
        """A closed-loop run on the linear ``plant`` (see :func:`locodesign.mpc.closed_loop.simulate`)."""
        from .closed_loop import simulate

        return simulate(controller or self.new_controller(), self, plant, x0, t_final, disturbance, grade, progress)


def _steps(pairs, before: float, width: float, lower_first: bool):
    """A smooth step profile ``f(s)`` from ``[[position, value], ...]`` (casadi or numpy ``s``)."""
    import casadi as ca

    def f(s):
        out = before
        previous = before
        for p, v in pairs:
            # a drop is complete where it starts (a limit), a rise starts after it
            shift = -2.0 * width if (lower_first and v < previous) else (2.0 * width if lower_first else 0.0)
            out = out + (v - previous) * 0.5 * (1 + ca.tanh((s - p - shift) / width))
            previous = v
        return out

    return f


class _Nlp:
    """The multiple-shooting NLP of a policy, as an IPOPT solver with its bounds."""

    def __init__(self, policy: NmpcPolicy):
        import casadi as ca

        from ..model.nonlinear import NonlinearTrain

        plant = policy.model_plant
        train = policy.train if policy.train is not None else NonlinearTrain.linear(plant)
        s = policy.settings
        n, m, H, dt = plant.n_states, plant.n_inputs, s.horizon, s.dt
        nu = plant.n_units
        masses = np.asarray(plant.masses)
        route = train.route
        offsets = train.spacing * np.arange(nu)
        davis = train.resistance
        couplers = train.couplers
        g = plant.g
        grade = (_steps(route.grade[1:], route.grade[0][1], STEP_WIDTH, False) if route is not None
                 else (lambda q: 0.0))
        limits = route is not None and bool(route.speed_limit)
        limit = _steps(route.speed_limit, route.speed_limit[0][1], STEP_WIDTH, True) if limits else None
        margin = route.margin if route is not None else 0.0

        def spring(d, j):
            k = couplers.stiffness[j]
            if couplers.linear:
                return k * d
            edges = [(0.5 * couplers.slack[j], k)]
            for p, kp in couplers.stiffening:
                edges.append((0.5 * couplers.slack[j] + p, kp - float(couplers._stiffness_before(p)[j])))
            out = 0
            for e, dk in edges:
                out = out + 0.5 * dk * ((d - e) + ca.sqrt((d - e) ** 2 + SMOOTHING ** 2)) \
                    + 0.5 * dk * ((d + e) - ca.sqrt((d + e) ** 2 + SMOOTHING ** 2))
            return out

        def rhs(x, F):
            pos, vel = x[0::2], x[1::2]
            force = []
            for i in range(nu):
                v = vel[i]
                r = davis.B[i] * v + davis.C[i] * v * ca.sqrt(v ** 2 + SMOOTHING ** 2)
                if davis.A[i]:
                    r = r + davis.A[i] * ca.tanh(v / 1e-3)
                gam = grade(pos[i] - offsets[i])
                f = -r - masses[i] * g * gam / ca.sqrt(1 + gam ** 2)
                force.append(f)
            for col, unit in enumerate(plant.powered):
                force[unit] = force[unit] + F[col]
            for j in range(nu - 1):
                c = spring(pos[j] - pos[j + 1], j) + couplers.damping[j] * (vel[j] - vel[j + 1])
                force[j] = force[j] - c
                force[j + 1] = force[j + 1] + c
            out = []
            for i in range(nu):
                out += [vel[i], force[i] / masses[i]]
            return ca.vertcat(*out)

        xs, Fs = ca.SX.sym("x", n), ca.SX.sym("F", m)
        k1 = rhs(xs, Fs)
        k2 = rhs(xs + dt / 2 * k1, Fs)
        k3 = rhs(xs + dt / 2 * k2, Fs)
        k4 = rhs(xs + dt * k3, Fs)
        step = ca.Function("step", [xs, Fs], [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        X = ca.SX.sym("X", n, H + 1)
        U = ca.SX.sym("U", m, H)
        S = ca.SX.sym("S", 1, H) if limits else ca.SX.zeros(1, 0)
        x0, F_prev = ca.SX.sym("x0", n), ca.SX.sym("Fp", m)
        target = ca.SX.sym("v_target", H)   # the planned speed at each predicted step (a parameter)
        scale = s.scale
        R = np.atleast_2d(s.R)
        cost, g_rows, lbg, ubg = 0, [X[:, 0] - x0], [0.0] * n, [0.0] * n
        rate = s.dF_max
        for k in range(H):
            g_rows.append(X[:, k + 1] - step(X[:, k], U[:, k]))
            lbg += [0.0] * n
            ubg += [0.0] * n
            prev = F_prev if k == 0 else U[:, k - 1]
            if rate is not None:
                g_rows.append(U[:, k] - prev)
                lbg += list(-rate)
                ubg += list(rate)
            dF = (U[:, k] - prev)
            cost = cost + ca.mtimes([dF.T, R, dF]) + 1e-3 * ca.mtimes([U[:, k].T, R, U[:, k]])
            vel = X[1::2, k + 1]
            cost = cost + policy.velocity_weight * ca.sumsqr(vel - target[k])
            if nu > 1:
                cost = cost + policy.deflection_weight * ca.sumsqr(vel[:-1] - vel[1:])
            if limits:
                pos = X[0::2, k + 1]
                for i in range(nu):
                    g_rows.append(vel[i] - (limit(pos[i] - offsets[i]) - margin) - S[0, k])
                    lbg.append(-np.inf)
                    ubg.append(0.0)
                cost = cost + SPEED_PENALTY * (S[0, k] + S[0, k] ** 2)
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        nlp = {"x": w, "p": ca.vertcat(x0, F_prev, target), "f": cost, "g": ca.vertcat(*g_rows)}
        opts = {"expand": True, "print_time": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-6, "acceptable_tol": 1e-4, "max_iter": 200,
                          "warm_start_init_point": "yes", "warm_start_bound_push": 1e-8,
                          "warm_start_mult_bound_push": 1e-8, "mu_init": 1e-4}}
        self.solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self.cold = ca.nlpsol("nmpc_cold", "ipopt", nlp, dict(opts, ipopt={k: v for k, v in opts["ipopt"].items()
                                                                          if not k.startswith(("warm", "mu_"))}))
        nX, nU, nS = n * (H + 1), m * H, (H if limits else 0)
        lbx = np.concatenate([np.full(nX, -np.inf), np.tile(s.F_min, H), np.zeros(nS)])
        ubx = np.concatenate([np.full(nX, np.inf), np.tile(s.F_max, H), np.full(nS, np.inf)])
        self.lbx, self.ubx, self.lbg, self.ubg = lbx, ubx, np.array(lbg), np.array(ubg)
        self.n, self.m, self.H, self.nX, self.nU, self.nS = n, m, H, nX, nU, nS
        self.step = step
        self.scale = scale
        self.route, self.dt = route, dt

    def targets(self, x, v_ref: float) -> np.ndarray:
        """The planned speed at each predicted step: v_ref, or over a route its target speed (the
        one every design follows, :meth:`~locodesign.model.route.Route.lookahead_target`) at the
        engine's position advanced at its present speed."""
        if self.route is None:
            return np.full(self.H, v_ref)
        ahead = x[0] + max(x[1], 0.0) * self.dt * np.arange(1, self.H + 1)
        return np.minimum(v_ref, self.route.lookahead_target(ahead, np.full(self.H, max(x[1], 0.0))))


class NmpcController:
    """One run of a nonlinear MPC: warm starts and the plan (mutable run state)."""

    def __init__(self, policy: NmpcPolicy):
        self.policy = policy
        self.nlp = policy.solver()
        self.F_prev = np.zeros(self.nlp.m)
        self._w = self._lam_x = self._lam_g = None
        self._plan = None
        self._plan_age = 0

    def _guess(self, x) -> np.ndarray:
        """The previous solution shifted by one sample, or the state held with the previous move."""
        nlp = self.nlp
        n, m, H = nlp.n, nlp.m, nlp.H
        if self._w is None:
            X = np.tile(np.asarray(x, dtype=float)[:, None], (1, H + 1))
            for k in range(H):
                X[:, k + 1] = np.asarray(nlp.step(X[:, k], self.F_prev)).ravel()
            U = np.tile(self.F_prev[:, None], (1, H))
            return np.concatenate([X.ravel(order="F"), U.ravel(order="F"), np.zeros(nlp.nS)])
        w = self._w
        X = w[:nlp.nX].reshape(n, H + 1, order="F")
        U = w[nlp.nX:nlp.nX + nlp.nU].reshape(m, H, order="F")
        S = w[nlp.nX + nlp.nU:]
        X = np.hstack([X[:, 1:], X[:, -1:]])
        X[:, 0] = x
        U = np.hstack([U[:, 1:], U[:, -1:]])
        S = np.concatenate([S[1:], S[-1:]]) if len(S) else S
        return np.concatenate([X.ravel(order="F"), U.ravel(order="F"), S])

    def step(self, x) -> StepResult:
        nlp = self.nlp
        x = np.asarray(x, dtype=float)
        p = np.concatenate([x, self.F_prev, nlp.targets(x, float(self.policy.v_ref))])
        w0 = self._guess(x)
        start = time.perf_counter()
        args = dict(x0=w0, p=p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
        warm = self._lam_x is not None
        solver = nlp.solver if warm else nlp.cold
        if warm:
            args.update(lam_x0=self._lam_x, lam_g0=self._lam_g)
        sol = solver(**args)
        stats = solver.stats()
        words, iterations = stats.get("return_status", ""), int(stats.get("iter_count", 0))
        if not stats.get("success", False) and warm:   # once more from the plain guess, cold
            sol = nlp.cold(x0=w0, p=p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
            stats = nlp.cold.stats()
            words = f"{stats.get('return_status', '')} (after {words})"
            iterations += int(stats.get("iter_count", 0))
        seconds = time.perf_counter() - start
        s = self.policy.settings
        if stats.get("success", False):
            w = np.asarray(sol["x"]).ravel()
            self._w, self._lam_x, self._lam_g = w, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel()
            moves = w[nlp.nX:nlp.nX + nlp.nU].reshape(nlp.m, nlp.H, order="F")
            self._plan, self._plan_age = moves, 0
            raw = moves[:, 0]
            F = np.clip(raw, s.F_min, s.F_max)
            violation = float(np.max(np.abs(raw - F), initial=0.0))
            return self._apply(StepResult(F, words, "ipopt", iterations, seconds, violation))
        self._w = self._lam_x = self._lam_g = None
        if self._plan is None or self._plan_age + 1 >= self._plan.shape[1]:
            return StepResult(None, f"no move: IPOPT {words}", "", iterations, seconds, float("inf"))
        self._plan_age += 1
        F = self._plan[:, self._plan_age]
        if s.dF_max is not None:
            F = np.clip(F, self.F_prev - s.dF_max, self.F_prev + s.dF_max)
        F = np.clip(F, s.F_min, s.F_max)
        return self._apply(StepResult(F, f"{SHIFTED_PLAN} (IPOPT {words})", SHIFTED_PLAN, iterations, seconds, 0.0))

    def _apply(self, result: StepResult) -> StepResult:
        self.F_prev = np.asarray(result.F, dtype=float)
        return result
