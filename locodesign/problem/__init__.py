"""Problem files: TOML -> a validated :class:`Problem`.

The keys are the contract in DESIGN.md, declared once in :mod:`.specs` (every
section and every design method a pydantic model with ``extra="forbid"``), so an
unknown key, a wrong type or a non-physical value is refused with the file, the
key path (``design[2].R``) and what was expected, as one :class:`ProblemError`
(:mod:`.messages`).  Checks that need the plant's size (the length of ``x0``,
the shape of ``Q``, the number of poles) run after the plant is built, each
method's in its own spec class (:meth:`.specs.DesignSpec.check`), with the same
kind of error.  Sizes are capped (:mod:`locodesign.limits`) before any other
check, so that a huge array is refused fast and no error line echoes it.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .. import limits
from ..errors import ProblemError
from ..model.plant import Plant
from ..model.uncertainty import Box
from .messages import first_error
from .route import build_train
from .specs import (REGISTRY, DesignSpec, H2Spec, HinfSpec, LmiRegionSpec, LqrSpec, MpcSpec, OpenLoopSpec,
                    OutputFeedbackSpec, PlaceSpec, PlantSpec, RobustPlaceSpec, SimulationSpec, SweepSpec,
                    UncertaintySpec, methods, problem_model, register, unregister)

__all__ = ["DesignSpec", "H2Spec", "HinfSpec", "LmiRegionSpec", "LqrSpec", "MpcSpec", "OpenLoopSpec",
           "OutputFeedbackSpec", "PlaceSpec", "PlantSpec", "Problem", "ProblemError", "REGISTRY", "RobustPlaceSpec",
           "SimulationSpec", "SweepSpec", "UncertaintySpec", "closed_loop_work", "load_problem", "methods",
           "problem_from_dict", "register", "unregister"]


# -- the validated problem -------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """A validated problem: the plant, the box, the designs and the run settings."""

    plant: Plant
    designs: tuple[Any, ...]
    simulation: SimulationSpec
    box: Box | None = None
    sweep: SweepSpec | None = None
    path: str | None = None
    train: Any = None
    """The real train over the route (:class:`~locodesign.model.nonlinear.NonlinearTrain`) when the
    file has [route], [resistance] or [couplers]; then ``plant`` is its linearisation at the cruise speed."""

    def design_spec(self, name: str):
        for spec in self.designs:
            if spec.name == name:
                return spec
        raise ProblemError(f"no design named {name!r}; the problem has " +
                           ", ".join(repr(s.name) for s in self.designs), key="--design", file=self.path)

    @property
    def x0(self) -> np.ndarray:
        """Initial state of the regulation task (default: the paper's impulse, v1 = 1/M1)."""
        if self.simulation.x0 is not None:
            return np.asarray(self.simulation.x0, dtype=float)
        return np.asarray(self.plant.B[:, 0], dtype=float)


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem file.

    Raises
    ------
    ProblemError
        With the file, the key path and what was expected.
    """
    path = str(path)
    try:
        data = tomllib.loads(_read_text(path))
    except ProblemError as e:
        raise e.in_file(path) from None
    except tomllib.TOMLDecodeError as e:
        raise ProblemError(f"not valid TOML: {e}", file=path) from None
    except RecursionError:
        raise ProblemError("not valid TOML: nested too deeply", file=path) from None
    try:
        return problem_from_dict(data, path)
    except ProblemError as e:
        raise e.in_file(path) from None


def _read_text(path: str) -> str:
    """The file's text: a regular UTF-8 file of at most ``MAX_FILE_BYTES``."""
    try:
        if os.path.isdir(path):
            raise ProblemError("is a directory, expected a TOML problem file")
        if os.path.exists(path) and not os.path.isfile(path):   # a FIFO or a device: never opened
            raise ProblemError("is not a regular file, expected a TOML problem file")
        with open(path, "rb") as f:
            raw = f.read(limits.MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ProblemError("no such file") from None
    except OSError as e:
        raise ProblemError(f"cannot read: {e.strerror}") from None
    if len(raw) > limits.MAX_FILE_BYTES:
        raise ProblemError(f"is larger than {limits.MAX_FILE_BYTES} bytes, the most a problem file may have")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProblemError(f"not a text file: byte {e.start} is not UTF-8 (TOML files are UTF-8)") from None


def problem_from_dict(data: dict, path: str | None = None) -> Problem:
    """Validate an already-parsed problem (the same checks as :func:`load_problem`)."""
    if not isinstance(data, dict):
        raise ProblemError(f"expected a table of sections, got {type(data).__name__}")
    _check_sizes(data, "")
    try:
        spec = problem_model().model_validate(data)
    except ValidationError as e:
        raise first_error(e, data) from None
    try:
        plant = spec.plant.build()
    except ProblemError as e:
        raise ProblemError(e.message, key=e.key or "plant") from None
    if spec.sensors is not None:
        plant = _with_sensors(plant, spec.sensors)
    box = spec.uncertainty.build() if spec.uncertainty else None
    plant, train = build_train(spec, plant)
    _check_against_plant(spec, plant)
    _check_run_sizes(spec)
    if train is not None:
        _check_route_work(spec, train.route.t_max)
    return Problem(plant, tuple(spec.design), spec.simulation, box, spec.sweep, path, train)


def _check_sizes(value, key: str) -> None:
    """Refuse any array or string beyond the caps, before pydantic sees (and echoes) it."""
    if isinstance(value, dict):
        for k, v in value.items():
            _check_sizes(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, list):
        cap = limits.MAX_DESIGNS if key == "design" else limits.MAX_LIST_LENGTH
        if len(value) > cap:
            raise ProblemError(f"has {len(value)} entries, more than the {cap} allowed", key=key)
        for i, v in enumerate(value):
            _check_sizes(v, f"{key}[{i}]")
    elif (isinstance(value, (int, float)) and not isinstance(value, bool) and not key.endswith("seed")
          and abs(value) > limits.MAX_MAGNITUDE):
        raise ProblemError(f"{value:.3g} is larger in magnitude than the {limits.MAX_MAGNITUDE:g} any number here "
                           "may be", key=key)
    elif isinstance(value, str) and len(value) > limits.MAX_TEXT_LENGTH:
        raise ProblemError(f"is {len(value)} characters long, more than the {limits.MAX_TEXT_LENGTH} allowed",
                           key=key)


def _check_run_sizes(spec) -> None:
    """Caps on the samples and steps that the run settings ask for (see :mod:`locodesign.limits`)."""
    if spec.sweep is not None and spec.sweep.points > limits.MAX_SWEEP_POINTS:
        sw = spec.sweep
        raise ProblemError(f"{sw.mu.n} x {sw.k.n} grid + {sw.samples} samples = {sw.points} points, more than the "
                           f"{limits.MAX_SWEEP_POINTS} a sweep may have", key="sweep")
    sim = spec.simulation
    if sim.dt is not None and sim.t_final / sim.dt > limits.MAX_RESPONSE_SAMPLES:
        raise ProblemError(f"t_final / dt = {sim.t_final / sim.dt:.3g} samples, more than the "
                           f"{limits.MAX_RESPONSE_SAMPLES} a response may have", key="simulation.dt")
    for i, d in enumerate(spec.design):
        dt = getattr(d, "dt", None) if d.method == "mpc" else None
        if dt is None:
            continue
        steps = sim.t_final / dt
        if steps > limits.MAX_CLOSED_LOOP_STEPS:
            raise ProblemError(f"simulation.t_final / dt = {steps:.3g} steps, more than the "
                               f"{limits.MAX_CLOSED_LOOP_STEPS} a closed-loop run may have", key=f"design[{i}].dt")
        work = closed_loop_work(d, sim.t_final)
        if work > limits.MAX_MPC_WORK:
            raise ProblemError(f"t_final / dt x (horizon x scenarios)^2 = {work:.3g}, more than the "
                               f"{limits.MAX_MPC_WORK:.3g} a closed-loop run may cost; shorten simulation.t_final "
                               "or the horizon", key=f"design[{i}].horizon")


def _check_route_work(spec, t_max: float) -> None:
    """Every MPC design's run over the route within the cap on one closed-loop run's cost."""
    for i, d in enumerate(spec.design):
        if d.method == "mpc" and closed_loop_work(d, t_max) > limits.MAX_MPC_WORK:
            raise ProblemError(f"route t_max / dt x (horizon x scenarios)^2 = {closed_loop_work(d, t_max):.3g}, more "
                               f"than the {limits.MAX_MPC_WORK:.3g} a closed-loop run may cost; shorten [route] "
                               "t_max or the horizon", key=f"design[{i}].horizon")


def closed_loop_work(spec, t_final: float) -> float:
    """The cost of one closed-loop run of an MPC spec, in the units of ``MAX_MPC_WORK``:
    one dense QP per step, its size the horizon times the scenarios of a robust
    (multi-stage) MPC, its cost growing with the square of that size."""
    scenarios = 1 if not getattr(spec, "robust", False) else 5 if getattr(spec, "scenarios", "grid") == "vertices" else 9
    return t_final / spec.dt * (getattr(spec, "horizon", 1) * scenarios) ** 2


def _with_sensors(plant: Plant, section) -> Plant:
    """The plant with what its controllers measure; unknown outputs refused naming the key."""
    from dataclasses import replace

    sensors = section.build()
    for i, name in enumerate(sensors.measured):
        try:
            plant.output_matrix(name)
        except ProblemError as e:
            raise ProblemError(e.message, key=f"sensors.measured[{i}]") from None
    return replace(plant, sensors=sensors)


def _check_against_plant(spec, plant: Plant) -> None:
    """Checks across sections, then every design's own (:meth:`.specs.DesignSpec.check`)."""
    names = [d.name for d in spec.design]
    for i, d in enumerate(spec.design):
        if names.index(d.name) != i:
            raise ProblemError(f"duplicate design name {d.name!r} (also design[{names.index(d.name)}])",
                               key=f"design[{i}].name")
    if spec.simulation.x0 is not None and len(spec.simulation.x0) != plant.n_states:
        raise ProblemError(f"has {len(spec.simulation.x0)} entries, expected {plant.n_states} (one per state "
                           f"{', '.join(plant.state_names)})", key="simulation.x0")
    loads = spec.uncertainty.mass if spec.uncertainty is not None else []
    for i, load in enumerate(loads):
        if load.units[1] >= plant.n_units:
            raise ProblemError(f"unit {load.units[1]} does not exist: the train has units 0 to {plant.n_units - 1}",
                               key=f"uncertainty.mass[{i}].units")
        for j, earlier in enumerate(loads[:i]):   # a unit in two blocks would take the later range unsaid
            if load.units[0] <= earlier.units[1] and earlier.units[0] <= load.units[1]:
                raise ProblemError(f"units {load.units} overlap uncertainty.mass[{j}] ({earlier.units}): give each "
                                   "unit one range", key=f"uncertainty.mass[{i}].units")
    if spec.sweep is not None and spec.sweep.trains and (spec.uncertainty is None or not spec.uncertainty.mass):
        raise ProblemError("sampled trains need uncertain loads: [uncertainty] mass = [{ units = [first, last], "
                           "range = [low, high] }]", key="sweep.trains")
    if spec.sweep is not None and plant.n_units < 2:
        raise ProblemError("a single-unit train has no coupler, so there is no k to sweep", key="sweep.k")
    for i, d in enumerate(spec.design):
        d.check(plant, spec, f"design[{i}]")
