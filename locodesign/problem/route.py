"""``[route]``, ``[resistance]`` and ``[couplers]``: the track and the real train (issue 14).

Declared in :mod:`.specs` (``RouteSpec``, ``ResistanceSpec``, ``CouplersSpec``) and built here,
with the plant, into a :class:`~locodesign.model.nonlinear.NonlinearTrain` by
:func:`build_train`, which also linearises the Davis law at the cruise speed for the
designs (their plant's ``mu``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .. import limits
from ..errors import ProblemError
from ..model.nonlinear import NonlinearTrain
from ..model.plant import Plant
from ..model.route import CouplerLaw, Davis, Route

def _per(value, count: int, key: str, what: str) -> np.ndarray:
    if isinstance(value, list):
        if len(value) != count:
            raise ProblemError(f"has {len(value)} entries, expected {count} (one per {what})", key=key)
        return np.asarray(value, dtype=float)
    return np.full(count, float(value))


def cruise_speed(spec) -> float:
    """``[route] v_ref``, or the first MPC design's v_ref."""
    if spec.route is not None and spec.route.v_ref is not None:
        return spec.route.v_ref
    for d in spec.design:
        if d.method == "mpc" and getattr(d, "v_ref", None) is not None and d.v_ref > 0:
            return d.v_ref
    raise ProblemError("the train needs a cruise speed to be driven at and linearised at: give [route] v_ref "
                       "(m/s)", key="route.v_ref")


def build_train(spec, plant: Plant) -> tuple[Plant, NonlinearTrain | None]:
    """The designs' plant (the Davis law linearised at the cruise speed) and the real train, or
    ``(plant, None)`` when the problem has no [route], [resistance] or [couplers]."""
    if spec.route is None and spec.resistance is None and spec.couplers is None:
        return plant, None
    v_ref = cruise_speed(spec)
    n = plant.n_units
    masses = np.asarray(plant.masses)
    if spec.resistance is not None:
        if "mu" in spec.plant.model_fields_set:
            raise ProblemError("[resistance] sets the friction (the designs use its Davis law linearised at the "
                               "cruise speed): give mu or [resistance], not both", key="plant.mu")
        r = spec.resistance
        davis = Davis(_per(r.A, n, "resistance.A", "unit"), _per(r.B, n, "resistance.B", "unit"),
                      _per(r.C, n, "resistance.C", "unit"))
        # The uniform mu whose friction has the same total slope at v_ref: per-unit differences and the
        # constant A - C v_ref^2 are model error the designs meet on the route.
        mu = float(davis.slope(v_ref).sum() / (plant.g * masses.sum()))
        plant = replace(plant, mu=mu)
    else:
        davis = Davis.viscous(masses, plant.mu, plant.g)
    c = spec.couplers
    slack = _per(c.slack if c is not None else 0.0, n - 1, "couplers.slack", "coupler")
    stiffening = tuple((float(p), float(k)) for p, k in (c.stiffening if c is not None else []))
    if stiffening and n < 2:
        raise ProblemError("a single-unit train has no coupler", key="couplers.stiffening")
    couplers = CouplerLaw(np.asarray(plant.stiffness), np.asarray(plant.coupler_damping), slack, stiffening)
    route = _route(spec, plant, v_ref)
    return plant, NonlinearTrain(plant, davis, couplers, route)


def _route(spec, plant: Plant, v_ref: float) -> Route:
    r = spec.route
    grade = tuple(tuple(p) for p in (r.grade if r is not None else [[0.0, 0.0]]))
    limit = tuple(tuple(p) for p in (r.speed_limit if r is not None else []))
    accel = r.accel if r is not None else 0.05
    last = max([p[0] for p in grade + limit] + [0.0])
    length = r.length if r is not None and r.length is not None else (
        1.25 * last if last > 0 else v_ref * spec.simulation.t_final)
    if last >= length:
        raise ProblemError(f"the route ends at {length:g} m, before the last position given ({last:g} m)",
                           key="route.length")
    t_max = r.t_max if r is not None and r.t_max is not None else min(
        limits.MAX_ROUTE_SECONDS, 2 * length / v_ref + 2 * v_ref / accel)
    if t_max > limits.MAX_ROUTE_SECONDS:
        raise ProblemError(f"{t_max:g} s is longer than the {limits.MAX_ROUTE_SECONDS:g} s a route run may take",
                           key="route.t_max")
    spacing = r.unit_spacing if r is not None else 1.0
    route = Route(grade=grade, speed_limit=limit, length=float(length), v_ref=float(v_ref), accel=float(accel),
                  margin=float(r.margin if r is not None else 0.02), unit_spacing=float(spacing),
                  lookahead=float(r.lookahead if r is not None else 2.0),
                  t_max=float(t_max), train_length=float(spacing * (plant.n_units - 1)))
    for i, d in enumerate(spec.design):
        if d.method != "mpc":
            continue
        if d.v_ref is None or not d.v_ref > 0:
            raise ProblemError("on a route an MPC design drives the speed task: give v_ref > 0 (m/s)",
                               key=f"design[{i}].v_ref")
        if t_max / d.dt > limits.MAX_CLOSED_LOOP_STEPS:
            raise ProblemError(f"route t_max / dt = {t_max / d.dt:.3g} steps, more than the "
                               f"{limits.MAX_CLOSED_LOOP_STEPS} a closed-loop run may have", key="route.t_max")
    return route
