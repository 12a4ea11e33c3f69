"""Problem files: TOML -> a validated :class:`Problem`.

The keys are the contract in DESIGN.md.  Every section and every design
method is a pydantic model with ``extra="forbid"``, so an unknown key, a wrong
type or a non-physical value is refused with the file, the key path
(``design[2].R``) and what was expected, as one :class:`ProblemError`.
Checks that need the plant's size (the length of ``x0``, the shape of ``Q``,
the number of poles) run after the plant is built, with the same kind of error.

TOML has types and they are kept (pydantic's strict mode): a boolean is never
a number, a string never a number or a boolean; an integer is accepted where
a float is expected (``M1 = 50``).  Every float must be finite.  Sizes are
capped (:mod:`locodesign.limits`) before any other check, so that a huge array
is refused fast and no error line echoes it.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .. import limits
from ..errors import ProblemError, clip
from ..model.plant import Plant
from ..model.uncertainty import Box, Interval

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
NonPositive = Annotated[float, Field(le=0)]
Seed = Annotated[int, Field(ge=0)]          # numpy's generators take no negative seed
Matrix = Union[float, list[float], list[list[float]]]


class _Spec(BaseModel):
    # strict: TOML's types are kept (no bool or string becomes a number; an int is a float);
    # allow_inf_nan=False: every float field, in every spec, is finite.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# -- sections ---------------------------------------------------------------------
class PlantSpec(_Spec):
    """``[plant]``: paper Table 1 by default; ``masses`` / ``k`` lists make a train."""

    M1: Positive | None = None
    M2: Positive | None = None
    masses: list[Positive] | None = Field(None, min_length=1, max_length=limits.MAX_UNITS)
    k: Positive | list[Positive] = 5.0
    mu: NonNegative = 0.002
    g: Positive = 9.8
    coupler_damping: NonNegative | list[NonNegative] = 0.0
    powered: list[Annotated[int, Field(ge=0)]] = [0]

    @model_validator(mode="after")
    def _one_way_to_give_masses(self):
        if self.masses is not None and (self.M1 is not None or self.M2 is not None):
            raise ValueError("give either M1 and M2 or masses, not both")
        return self

    def build(self) -> Plant:
        masses = self.masses or [50.0 if self.M1 is None else self.M1, 25.0 if self.M2 is None else self.M2]
        n_couplings = len(masses) - 1
        for key, value in (("k", self.k), ("coupler_damping", self.coupler_damping)):
            if isinstance(value, list) and len(value) != n_couplings:
                raise ProblemError(f"has {len(value)} entries, expected {n_couplings} (one per coupling)",
                                   key=f"plant.{key}")
        return Plant(tuple(masses), tuple(np.broadcast_to(self.k, (n_couplings,))), self.mu, self.g,
                     tuple(np.broadcast_to(self.coupler_damping, (n_couplings,))), tuple(self.powered))


class UncertaintySpec(_Spec):
    """``[uncertainty]``: the box of mu and k for robust designs and sweeps."""

    mu: Annotated[list[NonNegative], Field(min_length=2, max_length=2)]
    k: Annotated[list[Positive], Field(min_length=2, max_length=2)]

    @field_validator("mu", "k")
    @classmethod
    def _ordered(cls, v):
        if v[0] > v[1]:
            raise ValueError(f"lower bound {v[0]} exceeds upper bound {v[1]}")
        return v

    def build(self) -> Box:
        return Box(Interval(*self.mu), Interval(*self.k))


class SimulationSpec(_Spec):
    """``[simulation]``: horizon and initial state of closed-loop runs."""

    t_final: Positive = 60.0
    x0: list[float] | None = None
    dt: Positive | None = None
    settling_band: Annotated[float, Field(gt=0, lt=1)] = 0.02
    grade: Annotated[float, Field(ge=-0.1, le=0.1)] = 0.0


class AxisSpec(_Spec):
    min: NonNegative
    max: NonNegative
    n: Annotated[int, Field(ge=1, le=100_000)]

    @model_validator(mode="after")
    def _ordered(self):
        if self.min > self.max:
            raise ValueError(f"min {self.min} exceeds max {self.max}")
        return self

    def values(self) -> np.ndarray:
        return np.linspace(self.min, self.max, self.n)


class SweepSpec(_Spec):
    """``[sweep]``: a grid of (mu, k) and optionally a seeded random sample."""

    mu: AxisSpec
    k: AxisSpec
    samples: Annotated[int, Field(ge=0)] = 0
    seed: Seed = 0
    responses: bool = True

    @property
    def points(self) -> int:
        """Grid points plus random samples."""
        return self.mu.n * self.k.n + self.samples


# -- designs ------------------------------------------------------------------------
class _DesignBase(_Spec):
    name: Annotated[str, Field(min_length=1)]


class RegionKeys(_Spec):
    """Pole-region keys shared by ``lmi-region``, ``robust-place`` and the LMI designs."""

    alpha: NonNegative | None = None
    min_damping: Annotated[float, Field(ge=0, lt=1)] | None = None
    max_frequency: Positive | None = None
    disk_center: NonNegative = 0.0

    @model_validator(mode="after")
    def _not_empty(self):
        from ..model.region import Region

        Region(self.alpha, self.min_damping, self.max_frequency, self.disk_center).check_not_empty()
        return self


class OpenLoopSpec(_DesignBase):
    method: Literal["open-loop"]


class OutputFeedbackSpec(_DesignBase):
    """``u = -gain * y``; ``gain = "max-damping"`` maximises the least damping."""

    method: Literal["output-feedback"]
    gain: float | Literal["max-damping"]
    output: str = "v1"


class PlaceSpec(_DesignBase):
    method: Literal["place"]
    poles: list[float | str] = Field(min_length=1)


class RobustPlaceSpec(_DesignBase, RegionKeys):
    method: Literal["robust-place"]
    objective: Literal["spectral-abscissa", "damping"] = "spectral-abscissa"
    max_gain: Positive | None = None
    starts: Annotated[int, Field(ge=1, le=64)] = 8
    seed: Seed = 0
    robust: bool = True


class LqrSpec(_DesignBase):
    method: Literal["lqr"]
    Q: Matrix | None = None
    R: Matrix = 1.0
    solver: Literal["riccati", "cvxpy", "casadi"] = "riccati"
    output_weights: dict[str, NonNegative] | None = None


class LmiRegionSpec(_DesignBase, RegionKeys):
    method: Literal["lmi-region"]
    robust: bool = False
    objective: Literal["gain", "none"] = "gain"
    modeler: Literal["direct", "cvxpy"] = "direct"


class _PerformanceSpec(_DesignBase, RegionKeys):
    Q: Matrix | None = None
    R: Matrix = 1.0
    disturbance: Literal["track", "car", "engine"] = "track"
    robust: bool = False


class H2Spec(_PerformanceSpec):
    method: Literal["h2"]


class HinfSpec(_PerformanceSpec):
    method: Literal["hinf"]


class MpcSpec(_DesignBase):
    method: Literal["mpc"]
    backend: Literal["casadi", "daqp", "cvxpy", "clipped-lqr"] = "casadi"
    dt: Positive = 0.1
    horizon: Annotated[int, Field(ge=1, le=limits.MAX_HORIZON)] = 50
    F_max: Positive | list[Positive]
    F_min: NonPositive | list[NonPositive] | None = None
    dF_max: Positive | list[Positive] | None = None
    deflection_max: Positive | None = None
    deflection_penalty: Positive = 1e4
    deflection_soft: bool = True
    Q: Matrix | None = None
    R: Matrix = 1.0
    v_ref: float | None = None
    velocity_weight: NonNegative = 10.0
    deflection_weight: NonNegative = 10.0
    offset_free: bool = True
    observer_time_constant: Positive = 1.0
    robust: bool = False
    scenarios: Literal["grid", "vertices"] = "grid"
    branch_block: Annotated[int, Field(ge=1, le=100)] = 5


DesignSpec = Annotated[
    Union[OpenLoopSpec, OutputFeedbackSpec, PlaceSpec, RobustPlaceSpec, LqrSpec, LmiRegionSpec, H2Spec, HinfSpec,
          MpcSpec],
    Field(discriminator="method"),
]
METHODS = ("open-loop", "output-feedback", "place", "robust-place", "lqr", "lmi-region", "h2", "hinf", "mpc")
_SPEC_OF_METHOD = {
    "open-loop": OpenLoopSpec, "output-feedback": OutputFeedbackSpec, "place": PlaceSpec,
    "robust-place": RobustPlaceSpec, "lqr": LqrSpec, "lmi-region": LmiRegionSpec, "h2": H2Spec, "hinf": HinfSpec,
    "mpc": MpcSpec,
}


class ProblemSpec(_Spec):
    plant: PlantSpec = PlantSpec()
    uncertainty: UncertaintySpec | None = None
    design: list[DesignSpec] = []
    simulation: SimulationSpec = SimulationSpec()
    sweep: SweepSpec | None = None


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
        spec = ProblemSpec.model_validate(data)
    except ValidationError as e:
        raise _first_error(e, data) from None
    try:
        plant = spec.plant.build()
    except ProblemError as e:
        raise ProblemError(e.message, key=e.key or "plant") from None
    box = spec.uncertainty.build() if spec.uncertainty else None
    _check_against_plant(spec, plant)
    _check_run_sizes(spec)
    return Problem(plant, tuple(spec.design), spec.simulation, box, spec.sweep, path)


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


def _check_run_sizes(spec: ProblemSpec) -> None:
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


def closed_loop_work(spec, t_final: float) -> float:
    """The cost of one closed-loop run of an MPC spec, in the units of ``MAX_MPC_WORK``:
    one dense QP per step, its size the horizon times the scenarios of a robust
    (multi-stage) MPC, its cost growing with the square of that size."""
    scenarios = 1 if not getattr(spec, "robust", False) else 5 if getattr(spec, "scenarios", "grid") == "vertices" else 9
    return t_final / spec.dt * (getattr(spec, "horizon", 1) * scenarios) ** 2


def _check_against_plant(spec: ProblemSpec, plant: Plant) -> None:
    n, m = plant.n_states, plant.n_inputs
    names = [d.name for d in spec.design]
    for i, d in enumerate(spec.design):
        if names.index(d.name) != i:
            raise ProblemError(f"duplicate design name {d.name!r} (also design[{names.index(d.name)}])",
                               key=f"design[{i}].name")
    if spec.simulation.x0 is not None and len(spec.simulation.x0) != n:
        raise ProblemError(f"has {len(spec.simulation.x0)} entries, expected {n} (one per state "
                           f"{', '.join(plant.state_names)})", key="simulation.x0")
    if spec.sweep is not None and plant.n_units < 2:
        raise ProblemError("a single-unit train has no coupler, so there is no k to sweep", key="sweep.k")
    for i, d in enumerate(spec.design):
        where = f"design[{i}]"
        for key in ("Q", "R"):
            if d.method == "mpc" and d.v_ref is not None and key == "Q":
                continue
            if hasattr(d, key) and getattr(d, key) is not None:
                weight_matrix(getattr(d, key), n if key == "Q" else m, f"{where}.{key}", positive=key == "R")
        if d.method == "mpc" and d.robust and d.backend == "clipped-lqr":
            raise ProblemError("clipped LQR has no scenarios: robust = true needs a QP backend (daqp, casadi, "
                               "cvxpy)", key=f"{where}.robust")
        if getattr(d, "robust", False) and spec.uncertainty is None and d.method != "robust-place":
            raise ProblemError("robust = true needs an [uncertainty] box", key=f"{where}.robust")
        if d.method == "robust-place" and spec.uncertainty is None:
            raise ProblemError("robust-place needs an [uncertainty] box", key=f"{where}.method")
        if d.method == "place":
            parse_poles(d.poles, n, m, f"{where}.poles")
        if d.method == "output-feedback":
            try:
                plant.output_matrix(d.output)
            except ProblemError as e:
                raise ProblemError(e.message, key=f"{where}.output") from None
        if d.method == "lqr" and d.output_weights:
            for out in d.output_weights:
                try:
                    plant.output_matrix(out)
                except ProblemError as e:
                    raise ProblemError(e.message, key=f"{where}.output_weights.{out}") from None
        if d.method == "mpc":
            _check_force_limits(d, plant, spec.simulation.grade, where)


def _check_force_limits(d, plant: Plant, grade: float, where: str) -> None:
    """Limits per powered unit, and a speed the limits can hold on the nominal plant."""
    m = plant.n_inputs
    F_max = per_unit(d.F_max, m, f"{where}.F_max")
    F_min = -F_max if d.F_min is None else per_unit(d.F_min, m, f"{where}.F_min")
    if d.dF_max is not None:
        per_unit(d.dF_max, m, f"{where}.dF_max")
    if np.any(F_min >= F_max):
        raise ProblemError(f"must be below F_max on every powered unit, got {F_min.tolist()} vs F_max "
                           f"{F_max.tolist()}", key=f"{where}.F_min")
    if d.v_ref is None:
        return
    # Holding v_ref takes the rolling resistance mu g sum(M) v_ref plus the grade's g sum(M) grade.
    need = plant.g * sum(plant.masses) * (plant.mu * d.v_ref + grade)
    if not F_min.sum() <= need <= F_max.sum():
        limit = F_max.sum() if need > 0 else F_min.sum()
        raise ProblemError(f"the force limits ({limit:.4g} N in all) cannot hold v_ref = {d.v_ref} m/s: the "
                           f"resistance there is {need:.4g} N" + (f" with the grade {grade:g}" if grade else ""),
                           key=f"{where}.F_max" if need > 0 else f"{where}.F_min")
    from ..mpc.qp import traction_split

    share = traction_split(weight_matrix(d.R, m, f"{where}.R", positive=True)) * need
    if np.any(share > F_max) or np.any(share < F_min):
        raise ProblemError(f"the steady traction at v_ref = {d.v_ref} m/s, shared by R, is "
                           f"{[round(float(f), 4) for f in share]} N, outside the limits of a powered unit "
                           "(R sets how the units share it)", key=f"{where}.R")


def weight_matrix(value, size: int, key: str, positive: bool) -> np.ndarray:
    """A weight given as a scalar, a diagonal list or a full matrix -> ``(size, size)``.

    ``positive`` asks for positive definite (R); otherwise positive semidefinite (Q).
    """
    if isinstance(value, list) and value and isinstance(value[0], list):
        for i, row in enumerate(value):   # a ragged matrix: name the row, before numpy refuses it
            if not isinstance(row, list) or len(row) != len(value[0]):
                raise ProblemError(f"row {i} has {len(row) if isinstance(row, list) else 1} entries, row 0 has "
                                   f"{len(value[0])}: a matrix needs rows of equal length", key=key)
    try:
        W = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError("expected a number, a list (the diagonal) or a list of equal rows", key=key) from None
    if not np.all(np.isfinite(W)):
        raise ProblemError("every entry must be finite", key=key)
    if W.ndim == 0:
        W = W * np.eye(size)
    elif W.ndim == 1:
        if len(W) != size:
            raise ProblemError(f"diagonal has {len(W)} entries, expected {size}", key=key)
        W = np.diag(W)
    elif W.shape != (size, size):
        raise ProblemError(f"is {W.shape[0]}x{W.shape[1]}, expected {size}x{size}", key=key)
    if not np.allclose(W, W.T, rtol=0, atol=1e-12 * max(1.0, np.abs(W).max())):
        raise ProblemError("must be symmetric", key=key)
    eig_min = np.linalg.eigvalsh(W).min()
    if positive and not eig_min > 0:
        raise ProblemError(f"must be positive definite (smallest eigenvalue {eig_min:.3g})", key=key)
    if not positive and eig_min < -1e-12 * max(1.0, np.abs(W).max()):
        raise ProblemError(f"must be positive semidefinite (smallest eigenvalue {eig_min:.3g})", key=key)
    return W


def per_unit(value, n_inputs: int, key: str) -> np.ndarray:
    """A limit given as one number or one per powered unit -> an array of ``n_inputs``."""
    v = np.atleast_1d(np.asarray(value, dtype=float))
    if v.shape == (1,):
        return np.full(n_inputs, float(v[0]))
    if v.shape != (n_inputs,):
        raise ProblemError(f"has {v.size} entries, expected 1 or {n_inputs} (one per powered unit)", key=key)
    return v


def parse_poles(values, n_states: int, n_inputs: int, key: str = "poles") -> np.ndarray:
    """Poles from numbers and strings like ``"-0.3+0.4j"``, checked for ``place``.

    Raises
    ------
    ProblemError
        Wrong count, a pole that is not finite or larger than
        ``MAX_POLE_MAGNITUDE``, a complex pole without its conjugate, or a
        pole repeated more than ``n_inputs`` (rank B) times.
    """
    poles = []
    for i, v in enumerate(values):
        try:
            p = complex(v.replace(" ", "").replace("i", "j")) if isinstance(v, str) else complex(v)
        except (TypeError, ValueError):
            raise ProblemError(f"entry {i} ({clip(repr(v), 40)}) is not a number or a complex like '-0.3+0.4j'",
                               key=key) from None
        if not (math.isfinite(p.real) and math.isfinite(p.imag)):
            raise ProblemError(f"entry {i} ({clip(repr(v), 40)}) is not finite", key=key)
        if abs(p) > limits.MAX_POLE_MAGNITUDE:
            raise ProblemError(f"entry {i} has |s| = {abs(p):.3g} 1/s, more than the {limits.MAX_POLE_MAGNITUDE:g} "
                               "allowed", key=key)
        poles.append(p)
    poles = np.array(poles, dtype=complex)
    if len(poles) != n_states:
        raise ProblemError(f"has {len(poles)} poles, expected {n_states} (one per state)", key=key)

    def same(a, b):   # equal to roundoff of their own size, not of the largest pole's
        return np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))

    for p in poles[np.abs(poles.imag) > 0]:
        if not np.any(same(poles, np.conj(p))):
            raise ProblemError(f"complex pole {p} has no conjugate {np.conj(p)}", key=key)
    for p in poles:
        count = int(np.sum(same(poles, p)))
        if count > n_inputs:
            raise ProblemError(f"pole {p} repeated {count} times; at most rank(B) = {n_inputs} allowed", key=key)
    return poles


# -- error messages ------------------------------------------------------------------
_SECTION_SPECS = {"plant": PlantSpec, "uncertainty": UncertaintySpec, "simulation": SimulationSpec,
                  "sweep": SweepSpec}


def _first_error(error: ValidationError, data: dict) -> ProblemError:
    """The first pydantic error as one ``key: what is wrong`` line.

    A union (``Q`` a number, a list or a matrix) reports one error per member;
    the one that got deepest into the value says most (``Q[0]`` is not finite).
    """
    errors = error.errors()
    first = _key_path(_without_method(errors[0]["loc"]))
    same_key = [e for e in errors if _key_path(_without_method(e["loc"])).startswith(first)]
    err = max(same_key, key=lambda e: len(_key_path(_without_method(e["loc"]))))
    loc = _without_method(err["loc"])
    key = _key_path(loc)
    kind = err["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1], data)
        msg = "unknown key" + (f"; expected one of: {', '.join(allowed)}" if allowed else "")
    elif kind in ("union_tag_invalid", "union_tag_not_found"):
        key = _key_path(loc + ["method"]) if kind == "union_tag_invalid" else key + ".method"
        got = err.get("input", {}).get("method") if isinstance(err.get("input"), dict) else None
        msg = (f"unknown method {got!r}; " if got is not None else "missing; ") + "expected one of: " + ", ".join(METHODS)
    elif kind == "missing":
        msg = "missing (required)"
    else:
        text = err["msg"].removeprefix("Value error, ")
        msg = f"{text[0].lower()}{text[1:]}, got {_shown(err['input'])}" if "input" in err and not isinstance(
            err["input"], dict) else text
    return ProblemError(msg, key=key)


def _without_method(loc) -> list:
    """A discriminated union puts the method tag into the path (``design.0.lqr.Q``): drop it."""
    loc = list(loc)
    if len(loc) >= 3 and loc[0] == "design" and isinstance(loc[1], int) and loc[2] in _SPEC_OF_METHOD:
        del loc[2]
    return loc


def _shown(value) -> str:
    """A value as an error line echoes it, in TOML's words and at most a few dozen characters."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"{clip(repr(value), 40)} (a string)"
    if isinstance(value, list):
        return f"an array of {len(value)}: {clip(repr(value), 40)}"
    return clip(repr(value), 40)


# pydantic names the member of a union in the error path ("float", "list[float]",
# "constrained-float", "literal['max-damping']"); those are types, not keys.
_TYPE_TAG = re.compile(r"^(float|int|str|bool|none|constrained-\w+|function-\w+|(list|dict|literal|nullable|union|"
                       r"tagged-union)\[.*\])$")


def _key_path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _TYPE_TAG.match(str(part)):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _allowed_keys(loc, data) -> list[str]:
    if not loc:
        return list(ProblemSpec.model_fields)
    if loc[0] in _SECTION_SPECS and len(loc) == 1:
        return list(_SECTION_SPECS[loc[0]].model_fields)
    if loc[0] == "design" and len(loc) == 2:
        try:
            method = data["design"][loc[1]]["method"]
            return list(_SPEC_OF_METHOD[method].model_fields)
        except (KeyError, IndexError, TypeError):
            return []
    return []
