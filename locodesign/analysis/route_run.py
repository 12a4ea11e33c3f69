"""Every design driven over the route on the nonlinear train (:mod:`locodesign.model.nonlinear`).

The train starts at rest at position 0 and is driven to the end of the route, where the
run stops (or at ``t_max``: then it missed the route).  Every design is designed on the
linear model (its ``mu`` the Davis law linearised at the cruise speed); here it meets
the real one.

**A linear design** (any static gain ``u = -K x``, an observer or a full-order output
feedback) tracks the *planned run* of :meth:`~locodesign.model.route.Route.reference`:
the reference ``(s_r, v_r, a_r)`` accelerates at ``accel`` to the cruise speed, keeps
``margin`` below every limit and brakes on a curve before every lower one.  The force is

    F = F_ff(t) - K (x - x_ref(t))      (an output feedback: y = C_y (x - x_ref) into its controller)

with ``x_ref`` the units at ``s_r`` less the steady coupler deflections ``f_j / k_j`` and
every velocity ``v_r`` (a coupler-force sensor reads the real, nonlinear force, less the
linear spring's at the planned deflection), and ``F_ff`` the force that holds the planned run on the route: the
Davis resistance at ``v_r``, the grade at every unit's planned position and ``sum M a_r``,
shared equally by the powered units.  The gain's position columns act on the position
error from the plan (the timetable), so the loop about the plan is the designed ``A - B K``;
the controller is continuous (no force limit: the designs have none).

**An MPC design** (the speed task, offset-free) keeps its sample time, limits and
disturbance observer; each sample it is told the target speed ``v_t`` (the speed planned
``lookahead`` seconds ahead of the engine) by shifting the velocities it sees by
``v_ref - v_t``: its error coordinates are then those of the cruise at ``v_t``, and the
steady traction at ``v_t`` differs from that at ``v_ref`` by a force its disturbance
estimate takes up (as it takes up the grade, the Davis constant and the model error).
The train is integrated between samples with the move held.  (An MPC with [sensors] estimates
its state from the linear outputs ``C_y x`` of the real state: its Kalman filter takes a state.)

Metrics (docs/metrics.md, "Route"): time to the end, traction and braking work (the
integral of the positive and of the negative part of ``F v`` over the powered units, J),
peak tensile and compressive force of every coupler (N, at the output samples), the
largest speed over a limit (any unit at its own position, m/s) and the distance the
engine covers while some unit is over (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


SPEED_TOLERANCE = 1e-6   # m/s: an excess below this is integration noise, not a violation
COUPLER_TOLERANCE = 1e-6  # N: the same for an MPC's coupler force limits (as mpc.closed_loop.LIMIT_TOL)
OUTPUT_STEP = 0.05       # s: samples of a continuous controller's run
MPC_SUBSAMPLES = 4       # output samples per MPC sample interval


@dataclass(frozen=True)
class RouteRun:
    """A run over the route: samples, what happened, and its metrics.

    Attributes
    ----------
    t : ndarray
        Sample times, s.
    x : ndarray
        Plant states (one row per sample).
    F : ndarray
        Traction of every powered unit, N (one row per sample; an MPC move is held until the next).
    coupler_force : ndarray
        Force in every coupler, N, tension positive (one row per sample).
    position : ndarray
        The engine's route position, m.
    status : str
        ``"ok"``, ``"speed-limit"`` (a limit was exceeded), ``"limit exceeded"`` (an MPC's coupler
        force limit was), ``"missed"`` (not at the end by ``t_max``) or ``"failed"`` (a controller
        step gave no move).
    message : str
        Why, when not ok.
    metrics : Mapping
        Scalar metrics (docs/metrics.md, "Route").
    peak_tension, peak_compression : tuple of float
        Per coupler, the largest tension and the largest compression (both >= 0), N.
    restarts : int
        Kink restarts of the integration.
    """

    t: np.ndarray
    x: np.ndarray
    F: np.ndarray
    coupler_force: np.ndarray
    position: np.ndarray
    status: str
    message: str = ""
    metrics: Mapping[str, float] = field(default_factory=dict)
    peak_tension: tuple = ()
    peak_compression: tuple = ()
    restarts: int = 0

    def __post_init__(self):
        for name in ("t", "x", "F", "coupler_force", "position"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def as_dict(self) -> dict:
        """What results.json keeps of the run (its ``route`` entry): no samples."""
        return {"status": self.status, "message": self.message, "metrics": dict(self.metrics),
                "peak_tension": list(self.peak_tension), "peak_compression": list(self.peak_compression),
                "restarts": self.restarts}


def drives(design) -> bool:
    """Whether a design has a controller to drive the route with (the open loop does not)."""
    return design.status == "ok" and (design.controller is not None or design.K is not None
                                      or design.output_feedback is not None)


def run_route(design, train, progress=None) -> RouteRun:
    """Drive ``design`` over ``train.route`` (see the module doc).

    Parameters
    ----------
    design : Design
        An ok design with a gain, an output-feedback controller or an MPC policy.
    train : NonlinearTrain
        The real train and its route.
    progress : callable, optional
        ``progress(done, total)`` in MPC samples.

    Returns
    -------
    RouteRun
    """
    if design.controller is not None:
        return _sampled_run(design.controller, train, progress)
    return _continuous_run(design, train)


# -- a linear controller about the planned run ---------------------------------------------------
def _feedforward(train, s, v, a):
    """Force per unit that holds the planned run (s, v, a) and the steady coupler deflections."""
    masses = train.masses
    x = np.zeros(train.plant.n_states)
    x[0::2] = s
    x[1::2] = v
    need = train.resistance.force(np.full(train.n_units, v)) - train.grade_forces(x) + masses * a
    powered = list(train.plant.powered)
    traction = np.zeros(train.n_units)
    traction[powered] = need.sum() / len(powered)
    # coupler j carries what the units behind it need beyond their own traction
    transmitted = np.cumsum((need - traction)[::-1])[::-1][1:]
    deflection = train.couplers.deflection_for(transmitted) if train.n_units > 1 else np.zeros(0)
    return traction[powered], deflection


def _reference_state(train, s, v, deflection) -> np.ndarray:
    x = np.zeros(train.plant.n_states)
    x[0::2] = s - np.concatenate([[0.0], np.cumsum(deflection)])
    x[1::2] = v
    return x


def _continuous_run(design, train) -> RouteRun:
    from ..model.nonlinear import simulate

    plant, route = train.plant, train.route
    of = design.output_feedback
    if of is not None:
        Ac, Bc, Cc, Dc, Cy = of.A, of.B, of.C, of.D, of.sensors.C(plant)
    else:
        n = plant.n_states
        Ac, Bc, Cc, Dc, Cy = (np.zeros((0, 0)), np.zeros((0, n)), np.zeros((plant.n_inputs, 0)),
                              -np.asarray(design.K), np.eye(n))
    nc = Ac.shape[0]
    ref = route.reference(route.t_max)
    powered = list(plant.powered)
    # A coupler-force sensor (a draft-gear load cell) reads the real force, slack and all; its
    # reference is the linear spring's force at the planned deflection.
    load_cells = [] if of is None else [(i, int(name[13:]) - 1) for i, name in enumerate(of.sensors.measured)
                                        if name.startswith("coupler_force") and name[13:].isdigit()]

    def law(t, x, z):
        s, v, a = ref(t)
        ff, deflection = _feedforward(train, s, v, a)
        x_ref = _reference_state(train, s, v, deflection)
        y = Cy @ (x - x_ref)
        if load_cells:
            force = train.coupler_forces(x)
            for i, j in load_cells:
                y[i] = force[j] - Cy[i] @ x_ref
        xc = z[:nc]
        return ff + Cc @ xc + Dc @ y, Ac @ xc + Bc @ y

    def control(t, x, z):
        F, dxc = law(t, x, z)
        power = F * x[1::2][powered]
        return F, np.concatenate([dxc, [np.maximum(power, 0.0).sum(), np.maximum(-power, 0.0).sum()]])

    t_eval = np.arange(0.0, route.t_max, OUTPUT_STEP)
    traj = simulate(train, np.zeros(plant.n_states), (0.0, route.t_max), control, z0=np.zeros(nc + 2),
                    t_eval=t_eval, stop_position=route.length)
    t = np.append(traj.t, traj.t_end) if traj.t[-1] < traj.t_end else traj.t
    X = np.vstack([traj.x, traj.y_end[:plant.n_states]]) if len(t) > len(traj.t) else traj.x
    Z = np.vstack([traj.z, traj.y_end[plant.n_states:]]) if len(t) > len(traj.t) else traj.z
    F = np.array([law(tk, xk, zk)[0] for tk, xk, zk in zip(t, X, Z)]).reshape(len(t), -1)
    work = traj.y_end[plant.n_states + nc:]
    return _finish(train, t, X, F, traj.arrived, float(work[0]), float(work[1]), traj.restarts, "", {})


# -- an MPC policy, sampled -------------------------------------------------------------------------
def _sampled_run(policy, train, progress=None) -> RouteRun:
    from ..model.nonlinear import simulate

    plant, route = train.plant, train.route
    aware = getattr(policy, "route_aware", False)   # a nonlinear MPC predicts with the train and its route
    if aware:
        policy = policy.for_train(train)
    dt = policy.dt
    steps = int(np.ceil(route.t_max / dt - 1e-9))
    controller = policy.new_controller()
    x = np.zeros(plant.n_states)
    ts, xs, moves = [0.0], [x], []
    traction = braking = 0.0
    restarts, arrived, message = 0, False, ""
    powered = list(plant.powered)
    solve_times = []
    for k in range(steps):
        if progress is not None:
            progress(k + 1, steps)
        seen = x.copy()
        if not aware:
            seen[1::2] += policy.v_ref - float(route.lookahead_target(x[0], x[1])[0])
        result = controller.step(seen)
        solve_times.append(result.solve_time)
        if not result.ok:
            message = f"route run, step {k} (t = {k * dt:g} s): {result.status}"
            break
        F = np.asarray(result.F, dtype=float)
        moves.append(F)
        t0 = k * dt
        t_eval = t0 + dt * np.arange(1, MPC_SUBSAMPLES + 1) / MPC_SUBSAMPLES
        traj = simulate(train, x, (t0, t0 + dt), lambda t, x, z: (F, ()), t_eval=t_eval,
                        stop_position=route.length)
        restarts += traj.restarts
        moved = traj.y_end[0::2][powered] - x[0::2][powered]
        traction += float(np.maximum(F * moved, 0.0).sum())   # F is held: its work is F times the distance
        braking += float(np.maximum(-F * moved, 0.0).sum())
        ts += list(traj.t) + ([traj.t_end] if traj.arrived else [])
        xs += list(traj.x) + ([traj.y_end] if traj.arrived else [])
        x = traj.y_end
        if traj.arrived:
            arrived = True
            break
    t, X = np.array(ts), np.array(xs)
    # The move held at each sample: that of the interval the sample starts (the last one at the end);
    # the sample where a step gave no move has none.
    index = np.floor(t / dt + 1e-9).astype(int)
    held = np.vstack(moves + [np.full(plant.n_inputs, np.nan)]) if moves else np.full((1, plant.n_inputs), np.nan)
    index = np.where(index >= len(moves), len(moves) - 1 if not message else len(moves), index)
    F = held[np.clip(index, 0, len(held) - 1)]
    extra = {"route_max_force_violation": float(max(0.0, np.nanmax(F - policy.F_max, initial=0.0),
                                                    np.nanmax(policy.F_min - F, initial=0.0))),
             "route_median_step_s": float(np.median(solve_times)) if solve_times else float("nan")}
    s = policy.settings
    if getattr(s, "coupler_force_max", None) is not None and plant.n_units > 1:
        # the design's in-train force limits, measured on the real train's coupler forces
        force = train.coupler_forces(X)
        extra["route_coupler_excess"] = float(max(0.0, np.max(force - s.coupler_force_max),
                                                  np.max(np.asarray(s.coupler_force_min) - force)))
    return _finish(train, t, X, F, arrived, traction, braking, restarts, message, extra)


# -- the metrics ------------------------------------------------------------------------------------
def _finish(train, t, X, F, arrived, traction, braking, restarts, message, extra) -> RouteRun:
    route = train.route
    coupler = train.coupler_forces(X) if train.n_units > 1 else np.zeros((len(t), 0))
    tensile = tuple(float(max(0.0, c.max())) for c in coupler.T)
    compressive = tuple(float(max(0.0, -c.min())) for c in coupler.T)
    positions = train.unit_positions(X)
    excess = (X[:, 1::2] - route.limit_at(positions)).max(axis=1)
    max_excess = float(max(0.0, excess.max()))
    engine = X[:, 0]
    over = excess > SPEED_TOLERANCE
    # distance over a limit: each sample interval counted by the share of its ends that are over
    distance = float(np.sum(0.5 * (over[1:].astype(float) + over[:-1]) * np.abs(np.diff(engine))))
    finite_F = F[np.all(np.isfinite(F), axis=1)]
    metrics = {
        "route_time": float(t[-1]) if arrived else float("inf"),
        "route_reached": float(arrived),
        "route_distance": float(engine[-1]),
        "route_traction_work": traction,
        "route_braking_work": braking,
        "route_peak_force": float(np.abs(finite_F).max()) if finite_F.size else 0.0,
        "route_peak_tension": max(tensile, default=0.0),
        "route_peak_compression": max(compressive, default=0.0),
        "route_max_speed_excess": max_excess,
        "route_distance_over_limit": distance,
        "route_restarts": float(restarts),
    }
    metrics.update(extra)
    status, words = "ok", [message] if message else []
    if message:
        status = "failed"
    elif not arrived:
        status = "missed"
        words.append(f"the train had covered {engine[-1]:.4g} m of the {route.length:g} m route at t_max = "
                     f"{route.t_max:g} s")
    if max_excess > SPEED_TOLERANCE:
        status = "speed-limit" if status == "ok" else status
        words.append(f"over a speed limit by up to {max_excess:.3g} m/s, for {distance:.3g} m")
    coupler_excess = extra.get("route_coupler_excess", 0.0)
    if coupler_excess > COUPLER_TOLERANCE:
        status = "limit exceeded" if status == "ok" else status
        words.append(f"a coupler force over the design's limit by up to {coupler_excess:.3g} N")
    return RouteRun(t=t, x=X, F=F, coupler_force=coupler, position=engine, status=status, message="; ".join(words),
                    metrics=metrics, peak_tension=tensile, peak_compression=compressive, restarts=restarts)
