"""The track and the real couplers: grade and speed limits along a route, Davis resistance, slack couplers.

Positions along the route are the engine's, from 0 (m).  Unit ``i`` (from 0) starts
``i * unit_spacing`` behind the engine, so its route position is
``s_i = x_i - i * unit_spacing`` with ``x_i`` its displacement (the state's position).

- **Grade** is piecewise constant in position, ``[[position, grade], ...]`` "from that
  position on" (the first value also holds behind the first position).  On unit i it
  pulls ``-M_i g sin(atan(grade(s_i)))`` (exact for a straight incline).
- **Speed limits** are piecewise constant too; a limit applies to the whole train (the
  lowest limit over the stretch the train covers, engine to tail), as a driver must.
- **Davis resistance** per unit ``A + B |v| + C v^2``, opposing the motion:
  ``A tanh(v / v_eps) + B v + C v |v|``.  ``B v`` and ``C v |v|`` are the exact odd
  extension; the constant ``A`` is *smoothed* with ``v_eps = 1 mm/s`` (documented in
  docs/usage.md), so the right-hand side is continuous at a standstill (an exact sign
  would need stiction logic the route never needs: it starts pulling at t = 0).
  The linearisation at a cruise speed ``v0 > 0`` is the viscous ``B + 2 C v0`` N s/m with the
  constant ``A - C v0^2`` (a force the offset-free designs estimate).
- **Couplers**: a dead band of total free travel ``slack`` (``|delta| <= slack / 2`` carries
  no spring force), then the spring ``k`` on the travel beyond it, optionally stiffening:
  piecewise linear ``[[travel, stiffness], ...]`` (the stiffness from that travel beyond the
  slack on, tension and compression alike).  The viscous coupler damping of the plant acts
  throughout (as in the linear model).  The force is continuous; its kinks are where the
  simulator stops and restarts (:mod:`.nonlinear`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

A_SMOOTHING_SPEED = 1e-3   # m/s: the Davis constant A acts as A tanh(v / this)


def _pieces(pairs) -> tuple[np.ndarray, np.ndarray]:
    pairs = np.asarray(pairs, dtype=float).reshape(-1, 2)
    return pairs[:, 0].copy(), pairs[:, 1].copy()


@dataclass(frozen=True)
class Route:
    """Grade and speed limits by position, the cruise speed and how the reference is planned.

    Attributes
    ----------
    grade : tuple of (float, float)
        ``(position m, grade rise/run)`` from that position on; sorted.
    speed_limit : tuple of (float, float)
        ``(position m, limit m/s)`` from that position on; empty: no limit.
    length : float
        Where the route ends, m (the run stops when the engine gets there).
    v_ref : float
        Cruise speed, m/s: the speed the train is driven at where the limits allow.
    accel : float
        Acceleration and deceleration of the planned reference, m/s^2 (braking curves use half).
    margin : float
        The reference stays this far below a limit, m/s.
    unit_spacing : float
        Distance between neighbouring units' centres, m.
    t_max : float
        The longest a run may take, s; a train that has not arrived by then missed the route.
    train_length : float
        Engine to tail, m (``(N - 1) unit_spacing``).
    lookahead : float
        s: the planned run and an MPC's target take the target speed this far ahead (``s + v lookahead``),
        so that following it with a lag of about that much keeps the limits.
    """

    grade: tuple = ((0.0, 0.0),)
    speed_limit: tuple = ()
    length: float = 100.0
    v_ref: float = 1.0
    accel: float = 0.05
    margin: float = 0.02
    unit_spacing: float = 1.0
    t_max: float = 600.0
    train_length: float = 0.0
    lookahead: float = 2.0

    # -- the track -----------------------------------------------------------------------
    def grade_at(self, s) -> np.ndarray:
        """Grade (rise over run) at route positions ``s`` (m)."""
        pos, val = _pieces(self.grade)
        i = np.searchsorted(pos, np.asarray(s, dtype=float), side="right") - 1
        return val[np.clip(i, 0, len(val) - 1)]

    @property
    def grade_breaks(self) -> np.ndarray:
        """Positions where the grade changes (m): the kinks a unit's grade force jumps at."""
        pos, val = _pieces(self.grade)
        return pos[1:][np.diff(val) != 0]

    def limit_at(self, s) -> np.ndarray:
        """Speed limit at route positions ``s`` (m/s; inf where there is none)."""
        s = np.asarray(s, dtype=float)
        if not self.speed_limit:
            return np.full(s.shape, np.inf)
        pos, val = _pieces(self.speed_limit)
        i = np.searchsorted(pos, s, side="right") - 1
        return np.where(i >= 0, val[np.clip(i, 0, len(val) - 1)], np.inf)

    def train_limit_at(self, s) -> np.ndarray:
        """The limit the whole train must keep with the engine at ``s``: the lowest over [s - train_length, s]."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        out = self.limit_at(s)
        if not self.speed_limit or self.train_length <= 0:
            return out
        pos, _ = _pieces(self.speed_limit)
        out = np.minimum(out, self.limit_at(s - self.train_length))
        for p in pos:   # a lower limit that starts inside the window
            inside = (p > s - self.train_length) & (p <= s)
            out = np.where(inside, np.minimum(out, self.limit_at(np.full(s.shape, p))), out)
        return out

    # -- the planned speed ------------------------------------------------------------------
    def target_speed(self, s) -> np.ndarray:
        """The speed to drive at with the engine at ``s`` (m/s): the cruise speed, below every limit the
        train is under by ``margin``, and on a braking curve (deceleration ``accel / 2``) before every
        lower limit ahead, so that the train is down to it where it starts."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        v = np.minimum(self.v_ref, self.train_limit_at(s) - self.margin)
        if self.speed_limit:
            b = 0.5 * self.accel
            pos, val = _pieces(self.speed_limit)
            for p, lim in zip(pos, val):
                ahead = s < p
                curve = np.sqrt(np.maximum(lim - self.margin, 0.0) ** 2 + 2 * b * np.maximum(p - s, 0.0))
                v = np.where(ahead, np.minimum(v, curve), v)
        return np.maximum(v, 0.0)

    def _target_scalar(self, s: float) -> float:
        """:meth:`target_speed` at one position, in plain Python (the reference's ODE calls it often)."""
        v = self.v_ref
        lims = self.speed_limit
        if lims:
            low = s - self.train_length
            for i, (p, lim) in enumerate(lims):
                end = lims[i + 1][0] if i + 1 < len(lims) else float("inf")
                if p <= s and end > low:   # the train is on this limit's stretch
                    v = min(v, lim - self.margin)
                elif s < p:                # a limit ahead: its braking curve
                    v = min(v, (max(lim - self.margin, 0.0) ** 2 + self.accel * (p - s)) ** 0.5)
        return max(v, 0.0)

    def lookahead_target(self, s, v) -> np.ndarray:
        """The target speed with ``lookahead`` seconds of anticipation at speed ``v``:
        ``min(target(s), target(s + max(v, 0) lookahead))`` (a lower speed ahead is anticipated, a
        higher one is not: the train speeds up once its tail is past the limit)."""
        s = np.asarray(s, dtype=float)
        ahead = s + np.maximum(np.asarray(v, dtype=float), 0.0) * self.lookahead
        return np.minimum(self.target_speed(s), self.target_speed(ahead))

    def reference(self, t_final: float):
        """The planned run from rest: ``s' = v``, ``v' = clip((lookahead_target(s, v) - v) / lookahead,
        -accel, accel)`` (a first-order follower lags a ramp by about its time constant, which the
        lookahead makes up for).

        Returns ``ref(t) -> (s, v, a)`` (floats, at one time), from a dense solution of that ODE (its own
        run, before and independent of any train).
        """
        from scipy.integrate import solve_ivp

        tau = self.lookahead

        def accel(s, v):
            target = min(self._target_scalar(s), self._target_scalar(s + max(v, 0.0) * tau))
            a = (target - v) / tau
            return min(max(a, -self.accel), self.accel)

        def rhs(t, y):
            return [y[1], accel(y[0], y[1])]

        sol = solve_ivp(rhs, (0.0, t_final), [0.0, 0.0], method="RK45", dense_output=True, max_step=0.25,
                        rtol=1e-9, atol=1e-11)

        def ref(t):
            s, v = sol.sol(min(max(float(t), 0.0), t_final))
            return float(s), float(v), accel(float(s), float(v))

        return ref


@dataclass(frozen=True)
class Davis:
    """Davis resistance per unit, ``A + B |v| + C v^2`` opposing the motion (N; arrays, one per unit)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    @classmethod
    def viscous(cls, masses, mu: float, g: float) -> "Davis":
        """The paper's friction ``mu M g v`` as a Davis law (A = C = 0)."""
        m = np.asarray(masses, dtype=float)
        return cls(np.zeros_like(m), mu * g * m, np.zeros_like(m))

    def force(self, v) -> np.ndarray:
        """Resistance of each unit at velocities ``v`` (N, positive when it opposes forward motion)."""
        v = np.asarray(v, dtype=float)
        out = self.B * v + self.C * v * np.abs(v)
        if np.any(self.A):
            out = out + self.A * np.tanh(v / A_SMOOTHING_SPEED)
        return out

    def slope(self, v0: float) -> np.ndarray:
        """The viscous coefficient of the linearisation at ``v0`` (N s/m per unit): ``B + 2 C |v0|``."""
        return self.B + 2.0 * self.C * abs(v0)


@dataclass(frozen=True)
class CouplerLaw:
    """Coupler force ``spring(delta) + damping * delta'`` (tension positive, N), one law per coupler.

    Arrays have one entry per coupler; ``stiffening`` is one law for every coupler.
    """

    stiffness: np.ndarray
    damping: np.ndarray
    slack: np.ndarray
    stiffening: tuple = ()   # ((travel beyond the slack m, stiffness N/m), ...), sorted

    @property
    def linear(self) -> bool:
        return not np.any(self.slack) and not self.stiffening

    def _travel_law(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(travel points, stiffness from there on) beyond the dead band of coupler j."""
        points = [0.0] + [p for p, _ in self.stiffening]
        k = [self.stiffness[j]] + [s for _, s in self.stiffening]
        return np.array(points), np.array(k)

    def breaks(self, j: int) -> np.ndarray:
        """The deflections (m, sorted) where coupler j's spring force has a kink: the dead-band edges
        and the stiffening points, in tension and in compression."""
        half = 0.5 * self.slack[j]
        points, _ = self._travel_law(j)
        edges = half + points
        edges = edges[edges > 0]
        return np.concatenate([-edges[::-1], edges])

    def spring(self, delta) -> np.ndarray:
        """Spring force of each coupler at deflections ``delta`` (last axis: couplers), N."""
        delta = np.asarray(delta, dtype=float)
        if self.linear:
            return self.stiffness * delta
        travel = np.maximum(np.abs(delta) - 0.5 * self.slack, 0.0)   # beyond the dead band
        f = self.stiffness * travel
        for p, k in self.stiffening:   # each stiffening point adds (k - k_before) on the travel beyond it
            f = f + (k - self._stiffness_before(p)) * np.maximum(travel - p, 0.0)
        return np.sign(delta) * f

    def _stiffness_before(self, point: float):
        """The stiffness just below a stiffening point (per coupler)."""
        before = self.stiffness
        for p, k in self.stiffening:
            if p >= point:
                break
            before = np.full_like(self.stiffness, k)
        return before

    def energy(self, delta) -> np.ndarray:
        """Potential energy stored in the springs, J (summed over couplers on the last axis).

        The dead band is elastic-free travel, so the energy is that of the travel beyond it."""
        delta = np.asarray(delta, dtype=float)
        travel = np.maximum(np.abs(delta) - 0.5 * self.slack, 0.0)
        e = 0.5 * self.stiffness * travel ** 2
        for p, k in self.stiffening:
            e = e + 0.5 * (k - self._stiffness_before(p)) * np.maximum(travel - p, 0.0) ** 2
        return e.sum(axis=-1)

    def deflection_for(self, force) -> np.ndarray:
        """Steady deflection of the *linear* spring at ``force`` (N): ``force / k`` (the feedforward's model)."""
        return np.asarray(force, dtype=float) / self.stiffness
