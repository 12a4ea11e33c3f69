"""The nonlinear train: Davis resistance, grade by each unit's position, slack and stiffening couplers.

Unit ``i`` obeys ``M_i v_i' = F_i + f_{i-1} - f_i - R_i(v_i) - M_i g sin(atan(grade(s_i)))``
with ``f_j`` the force in coupler j (tension positive, :class:`~.route.CouplerLaw`),
``R_i`` its Davis resistance (:class:`~.route.Davis`) and ``s_i`` its route position
(:class:`~.route.Route`).  With the paper's friction, linear couplers and no route this
is exactly ``x' = A x + B u`` of :class:`~.plant.Plant`.

**Integration** (:func:`simulate`): scipy's ``solve_ivp`` (DOP853, rtol 1e-9 by default)
on the global right-hand side, with *events at the kinks*: for every coupler the band
of its deflection between two kinks (dead-band edges, stiffening points) and for every
unit the grade segment it is on; a run stops where one is left and restarts from there,
so no step straddles a kink or a jump of the grade force.  The right-hand side is the
true piecewise law everywhere, so a kink the event search misses costs accuracy (the
step-size control sees it), never correctness.

Why solve_ivp with events and not a CasADi integrator (measured, docs/performance.md):
on a free 4-unit train with slack (60 s) CVODES on a compiled SX right-hand side is
about 50 times faster (0.016 s against 0.87 s), but it steps across the kinks with its
error control alone: at rtol 1e-11 its energy drifts 1.3e-8 of the total, the restarted
DOP853 1.8e-10 (momentum 1e-13 both).  The exact-at-the-kinks integrator is the reference
the Done-when lines are checked with; a route run costs seconds either way (2-4 s for the
paper's train), mostly per-sample overhead of the MPC loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .plant import Plant
from .route import A_SMOOTHING_SPEED, CouplerLaw, Davis, Route

EVENT_TOLERANCE = 1e-10   # m: a kink this close to the restart state is the one just crossed
MAX_RESTARTS = 200_000    # kink restarts of one run (a chattering coupler would otherwise never end)
# Evaluations of the train's right-hand side per simulated second (at least one second's worth per
# call): a route run of the paper's train takes about 400; a stiff law (a Davis A of 1e6 N on a
# 50 kg engine) would otherwise step on for hours.  Beyond it the run fails, and says why.
MAX_RHS_PER_SECOND = 20_000


@dataclass(frozen=True)
class NonlinearTrain:
    """The train for closed-loop runs over a route (the designs' model is its linearisation).

    Attributes
    ----------
    plant : Plant
        Masses, stiffness, coupler damping, powered units, g (its mu is the designs' linearised one).
    resistance : Davis
        Resistance of every unit (default: the paper's ``mu M g v``).
    couplers : CouplerLaw
        Slack and stiffening of every coupler.
    route : Route or None
        Grade and speed limits; None: a flat track with no limit.
    """

    plant: Plant
    resistance: Davis
    couplers: CouplerLaw
    route: Route | None = None

    @classmethod
    def linear(cls, plant: Plant, route: Route | None = None) -> "NonlinearTrain":
        """The plant as it is: viscous friction ``mu M g v`` and ideal springs (for tests and defaults)."""
        n_c = plant.n_units - 1
        return cls(plant, Davis.viscous(plant.masses, plant.mu, plant.g),
                   CouplerLaw(np.asarray(plant.stiffness), np.asarray(plant.coupler_damping), np.zeros(n_c)),
                   route)

    @property
    def masses(self) -> np.ndarray:
        return np.asarray(self.plant.masses)

    @property
    def n_units(self) -> int:
        return self.plant.n_units

    @property
    def spacing(self) -> float:
        return self.route.unit_spacing if self.route is not None else 0.0

    def describe(self) -> dict:
        """The train and its route as results.json keeps them (``problem.route``, docs/usage.md)."""
        r = self.route
        return {"grade": [list(p) for p in r.grade], "speed_limit": [list(p) for p in r.speed_limit],
                "length": r.length, "v_ref": r.v_ref, "accel": r.accel, "margin": r.margin,
                "lookahead": r.lookahead, "unit_spacing": r.unit_spacing, "t_max": r.t_max,
                "resistance": {"A": self.resistance.A.tolist(), "B": self.resistance.B.tolist(),
                               "C": self.resistance.C.tolist()},
                "slack": self.couplers.slack.tolist(), "stiffening": [list(p) for p in self.couplers.stiffening],
                "linearised_mu": self.plant.mu}

    # -- forces ------------------------------------------------------------------------------
    def unit_positions(self, x) -> np.ndarray:
        """Route position of every unit (m): its displacement less its start behind the engine."""
        x = np.asarray(x, dtype=float)
        return x[..., 0::2] - self.spacing * np.arange(self.n_units)

    def coupler_forces(self, x) -> np.ndarray:
        """Force in every coupler, N (tension positive); ``x`` may be a stack of states (last axis)."""
        x = np.asarray(x, dtype=float)
        delta = x[..., 0:-2:2] - x[..., 2::2]
        rate = x[..., 1:-2:2] - x[..., 3::2]
        return self.couplers.spring(delta) + self.couplers.damping * rate

    def grade_forces(self, x) -> np.ndarray:
        """``-M_i g sin(atan(grade))`` at every unit's position, N."""
        if self.route is None:
            return np.zeros(np.shape(x)[:-1] + (self.n_units,))
        grade = self.route.grade_at(self.unit_positions(x))
        return -self.masses * self.plant.g * grade / np.sqrt(1.0 + grade ** 2)

    def traction(self, F) -> np.ndarray:
        """The traction ``F`` of the powered units as a force on every unit."""
        out = np.zeros(self.n_units)
        out[list(self.plant.powered)] = F
        return out

    @cached_property
    def _constants(self) -> dict:
        """What :meth:`rhs` needs, as plain arrays (it is called some 10^5 times a run)."""
        r, c = self.resistance, self.couplers
        masses = self.masses
        out = {"inv_m": 1.0 / masses, "A": r.A, "B": r.B, "C": r.C, "has_A": bool(np.any(r.A)),
               "powered": np.asarray(self.plant.powered, dtype=int), "k": c.stiffness, "damping": c.damping,
               "half": 0.5 * c.slack, "linear": c.linear,
               "stiffening": [(p, k - c._stiffness_before(p)) for p, k in c.stiffening],
               "offsets": self.spacing * np.arange(self.n_units), "grade_pos": None}
        if self.route is not None:
            pos = np.array([p for p, _ in self.route.grade], dtype=float)
            grade = np.array([g for _, g in self.route.grade], dtype=float)
            out["grade_pos"] = pos
            # the grade force of every unit on every segment: -M g sin(atan(grade))
            out["grade_force"] = -np.outer(self.plant.g * grade / np.sqrt(1.0 + grade ** 2), masses)
        return out

    def rhs(self, x, F) -> np.ndarray:
        """``x'`` at state ``x`` with traction ``F`` (one per powered unit, N)."""
        q = self._constants
        v = x[1::2]
        force = -(q["B"] * v + q["C"] * v * np.abs(v))
        if q["has_A"]:
            force -= q["A"] * np.tanh(v / A_SMOOTHING_SPEED)
        force[q["powered"]] += F
        if q["grade_pos"] is not None:
            seg = np.searchsorted(q["grade_pos"], x[0::2] - q["offsets"], side="right") - 1
            force += q["grade_force"][np.maximum(seg, 0), np.arange(len(v))]
        if len(v) > 1:
            delta = x[0:-2:2] - x[2::2]
            if q["linear"]:
                f = q["k"] * delta
            else:
                travel = np.maximum(np.abs(delta) - q["half"], 0.0)
                f = q["k"] * travel
                for p, dk in q["stiffening"]:
                    f = f + dk * np.maximum(travel - p, 0.0)
                f = np.sign(delta) * f
            f = f + q["damping"] * (v[:-1] - v[1:])
            force[:-1] -= f
            force[1:] += f
        dx = np.empty_like(x)
        dx[0::2] = v
        dx[1::2] = force * q["inv_m"]
        return dx

    def rhs_reference(self, x, F) -> np.ndarray:
        """:meth:`rhs` from the force laws as written (:meth:`coupler_forces`, :meth:`grade_forces`,
        :class:`~.route.Davis`): the test that the fast one is the same."""
        x = np.asarray(x, dtype=float)
        force = self.traction(F) - self.resistance.force(x[1::2]) + self.grade_forces(x)
        if self.n_units > 1:
            f = self.coupler_forces(x)
            force[:-1] -= f
            force[1:] += f
        dx = np.empty_like(x)
        dx[0::2] = x[1::2]
        dx[1::2] = force / self.masses
        return dx

    def energy(self, x) -> np.ndarray:
        """Kinetic plus spring energy, J (no grade): conserved by a free train with ideal couplers."""
        x = np.asarray(x, dtype=float)
        kinetic = 0.5 * (self.masses * x[..., 1::2] ** 2).sum(axis=-1)
        if self.n_units < 2:
            return kinetic
        return kinetic + self.couplers.energy(x[..., 0:-2:2] - x[..., 2::2])

    # -- the kinks -------------------------------------------------------------------------------
    def _events(self, x, dx, stop_position: float | None, kinks: bool = True):
        """Event functions from state ``x`` (rate ``dx``): leaving the current kink band of each
        coupler, the current grade segment of each unit (with ``kinks``), and the engine reaching
        ``stop_position`` (always last)."""
        events = []
        if kinks and self.n_units > 1 and not self.couplers.linear:
            delta = x[0:-2:2] - x[2::2]
            rate = dx[0:-2:2] - dx[2::2]
            for j in range(self.n_units - 1):
                band = _band(self.couplers.breaks(j), delta[j], rate[j])
                if band is not None:
                    events.append(_band_event(lambda y, j=j: y[2 * j] - y[2 * j + 2], *band))
        breaks = self.route.grade_breaks if self.route is not None and kinks else np.zeros(0)
        if len(breaks):
            s = self.unit_positions(x)
            for i in range(self.n_units):
                band = _band(breaks, s[i], x[2 * i + 1])
                if band is not None:
                    offset = self.spacing * i
                    events.append(_band_event(lambda y, i=i, o=offset: y[2 * i] - o, *band))
        if stop_position is not None:
            def arrive(t, y):
                return stop_position - y[0]
            arrive.terminal, arrive.direction = True, -1
            events.append(arrive)
        return events


def _band(breaks: np.ndarray, value: float, rate: float):
    """``(low, high)`` of the band between kinks that ``value`` is in (moving at ``rate``: a value on
    a kink belongs to the band it moves into); None without kinks."""
    if not len(breaks):
        return None
    i = int(np.searchsorted(breaks, value, side="right"))
    on = np.nonzero(np.abs(breaks - value) <= EVENT_TOLERANCE * (1.0 + np.abs(breaks)))[0]
    if len(on):
        i = int(on[0]) + (1 if rate >= 0 else 0)
    low = breaks[i - 1] if i > 0 else -np.inf
    high = breaks[i] if i < len(breaks) else np.inf
    return low, high


def _band_event(quantity, low: float, high: float):
    """A terminal event that fires when ``quantity(y)`` leaves ``[low, high]`` (positive inside)."""
    def event(t, y):
        q = quantity(y)
        return min(q - low, high - q)
    event.terminal, event.direction = True, -1
    return event


@dataclass(frozen=True)
class Trajectory:
    """A run of :func:`simulate`: samples ``t`` (s), plant states ``x`` and controller states ``z``
    (one row per sample), the state where it ended (``t_end``, ``y_end``), whether the stop
    position was reached, and the cost: kink restarts and right-hand-side evaluations."""

    t: np.ndarray
    x: np.ndarray
    z: np.ndarray
    t_end: float
    y_end: np.ndarray
    arrived: bool
    restarts: int
    nfev: int


def simulate(train: NonlinearTrain, x0, t_span, control, z0=None, t_eval=None, stop_position=None,
             rtol: float = 1e-9, atol: float = 1e-11, events: bool = True, method: str = "DOP853") -> Trajectory:
    """Integrate the train under ``control(t, x, z) -> (F, z')`` from ``x0`` over ``t_span``.

    Parameters
    ----------
    train : NonlinearTrain
    x0 : array_like
        Plant state at ``t_span[0]``.
    t_span : (float, float)
        Start and end, s.
    control : callable
        ``(t, x, z) -> (F, dz)``: the traction of every powered unit (N) and the rate of the
        controller's own states ``z`` (an observer, work integrals; may be empty).
    z0 : array_like, optional
        Controller states at the start (default none).
    t_eval : array_like, optional
        Where to sample (default: the ends).
    stop_position : float, optional
        Stop when the engine's route position reaches it (m).
    rtol, atol : float
        solve_ivp's tolerances.
    events : bool
        Stop and restart at every kink (see the module doc); False: the error control alone.
    method : str
        solve_ivp's method.

    Returns
    -------
    Trajectory
    """
    from scipy.integrate import solve_ivp

    n = train.plant.n_states
    x0 = np.asarray(x0, dtype=float)
    z0 = np.zeros(0) if z0 is None else np.asarray(z0, dtype=float)
    y = np.concatenate([x0, z0])
    t0, t1 = float(t_span[0]), float(t_span[1])
    t_eval = np.array([t0, t1]) if t_eval is None else np.asarray(t_eval, dtype=float)
    nfev = [0]
    budget = MAX_RHS_PER_SECOND * max(1.0, t1 - t0)

    def fun(t, y):
        nfev[0] += 1
        if nfev[0] > budget:
            raise RuntimeError(f"the train's integration needed more than {budget:.3g} evaluations of its "
                               f"model by t = {t:.6g} s (a stiff resistance or coupler law): not finished")
        F, dz = control(t, y[:n], y[n:])
        return np.concatenate([train.rhs(y[:n], F), np.asarray(dz, dtype=float)])

    ts, ys = [], []
    t, restarts, arrived = t0, 0, False
    while True:
        x = y[:n]
        F, _ = control(t, x, y[n:])
        evs = train._events(x, train.rhs(x, F), stop_position, kinks=events)
        pending = t_eval[(t_eval > t) & (t_eval < t1)] if ts else t_eval[(t_eval >= t) & (t_eval < t1)]
        wanted_end = bool(np.any(t_eval == t1))
        sol = solve_ivp(fun, (t, t1), y, method=method, t_eval=np.append(pending, t1), events=evs or None,
                        rtol=rtol, atol=atol)
        if sol.status < 0:
            raise RuntimeError(f"the train's integration failed at t = {t:g} s: {sol.message}")
        st, sy = np.asarray(sol.t, dtype=float), np.asarray(sol.y, dtype=float).reshape(len(y), -1)
        keep = st < t1 if not wanted_end else np.ones(len(st), dtype=bool)
        ts.append(st[keep])
        ys.append(sy.T[keep])
        if sol.status == 0:
            y, t = sol.y[:, -1], t1
            break
        fired = [(te[0], k) for k, te in enumerate(sol.t_events) if len(te)]
        t_event, k = min(fired)
        y, t = sol.y_events[k][0], float(t_event)
        restarts += 1
        if restarts > MAX_RESTARTS:
            raise RuntimeError(f"more than {MAX_RESTARTS} kink restarts by t = {t:g} s (a chattering coupler)")
        if stop_position is not None and k == len(evs) - 1:
            arrived = True
            break
    T = np.concatenate(ts)
    Y = np.vstack(ys)
    return Trajectory(T, Y[:, :n], Y[:, n:], t, np.asarray(y), arrived, restarts, nfev[0])
