"""``[route]``, ``[resistance]`` and ``[couplers]``: the track and the real train (issue 14).

Declared here as strict pydantic sections (the conventions of :mod:`.specs`, which adds them
to its ``SECTIONS`` and to the problem's model; this module is imported from there) and built,
with the plant, into a :class:`~locodesign.model.nonlinear.NonlinearTrain` by
:func:`build_train`, which also linearises the Davis law at the cruise speed for the
designs (their plant's ``mu``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated

import numpy as np
from pydantic import Field, field_validator

from .. import limits
from ..errors import ProblemError
from ..model.nonlinear import NonlinearTrain
from ..model.plant import Plant
from ..model.route import CouplerLaw, Davis, Route
from .specs import Spec

Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]
MAX_ROUTE_SECONDS = 1000.0   # t_max: OUTPUT_STEP-spaced samples of a continuous run stay within MAX_RESPONSE_SAMPLES


def _sorted_pairs(pairs, what: str):
    positions = [p[0] for p in pairs]
    if any(b <= a for a, b in zip(positions, positions[1:])):
        raise ValueError(f"{what} positions must increase, got {positions}")
    return pairs


class RouteSpec(Spec):
    """``[route]``: grade and speed limits by the engine's position (m, from 0), and how the run is planned."""

    grade: list[Pair] = Field([[0.0, 0.0]], min_length=1)
    """``[[position m, grade rise/run], ...]``, each from that position on (the first also behind it);
    positions increasing, |grade| <= 0.1."""
    speed_limit: list[Pair] = []
    """``[[position m, limit m/s], ...]``, each from that position on (none before the first); the
    whole train keeps a limit, engine to tail."""
    length: Positive | None = None
    """Where the route ends, m (default: 1.25 times the last position given, or v_ref times
    [simulation] t_final on a plain track)."""
    v_ref: Positive | None = None
    """Cruise speed, m/s: what the train is driven at where the limits allow, and where the Davis
    law is linearised for the designs (default: the v_ref of the first MPC design)."""
    accel: Positive = 0.05
    """Acceleration and deceleration of the planned run, m/s^2 (its braking curves use half of it)."""
    margin: NonNegative = 0.02
    """The planned speed stays this far below every limit, m/s."""
    lookahead: Positive = 2.0
    """The planned run and an MPC's target take the target speed this many seconds ahead (the time
    constant the planned speed follows it with), s."""
    unit_spacing: NonNegative = 1.0
    """Distance between neighbouring units' centres, m: where each unit meets the grade and the limits."""
    t_max: Positive | None = None
    """The longest a run may take, s (default 2 length / v_ref + 2 v_ref / accel, at most 1000 s); a
    train not at the end by then has missed the route."""

    @field_validator("grade")
    @classmethod
    def _grade(cls, v):
        for p in v:
            if abs(p[1]) > 0.1:
                raise ValueError(f"a grade of {p[1]:g} (rise over run) is steeper than 0.1")
        return _sorted_pairs(v, "grade")

    @field_validator("speed_limit")
    @classmethod
    def _limit(cls, v):
        for p in v:
            if not p[1] > 0:
                raise ValueError(f"a speed limit must be > 0 m/s, got {p[1]:g}")
        return _sorted_pairs(v, "speed_limit")


class ResistanceSpec(Spec):
    """``[resistance]``: the Davis law ``A + B |v| + C v^2`` of every unit (N), opposing the motion;
    absent: the paper's ``mu M g v``."""

    A: NonNegative | list[NonNegative] = 0.0
    """Constant part, N: one number or one per unit (smoothed as A tanh(v / 1 mm/s) at a standstill)."""
    B: NonNegative | list[NonNegative] = 0.0
    """Linear part, N s/m: one number or one per unit."""
    C: NonNegative | list[NonNegative] = 0.0
    """Quadratic part, N s^2/m^2: one number or one per unit."""


class CouplersSpec(Spec):
    """``[couplers]``: slack (a dead band) and an optional stiffening law of the couplers."""

    slack: NonNegative | list[NonNegative] = 0.0
    """Total free travel of each coupler, m (|deflection| <= slack / 2 carries no spring force): one
    number or one per coupler."""
    stiffening: list[Pair] = []
    """``[[travel m, stiffness N/m], ...]``: beyond the slack by that travel the spring has that
    stiffness (piecewise linear, the same in tension and compression, every coupler); below the
    first travel it is [plant] k."""

    @field_validator("stiffening")
    @classmethod
    def _stiffening(cls, v):
        for p in v:
            if not p[0] > 0 or not p[1] > 0:
                raise ValueError(f"each [travel, stiffness] must have both > 0, got {p}")
        return _sorted_pairs(v, "stiffening")


SECTIONS = {"route": RouteSpec, "resistance": ResistanceSpec, "couplers": CouplersSpec}
"""The sections of this module (each optional)."""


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
        MAX_ROUTE_SECONDS, 2 * length / v_ref + 2 * v_ref / accel)
    if t_max > MAX_ROUTE_SECONDS:
        raise ProblemError(f"{t_max:g} s is longer than the {MAX_ROUTE_SECONDS:g} s a route run may take",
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
