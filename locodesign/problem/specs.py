"""The problem file's schema: every section and every design method as a pydantic model.

TOML has types and they are kept (pydantic's strict mode): a boolean is never
a number, a string never a number or a boolean; an integer is accepted where
a float is expected (``M1 = 50``).  Every float must be finite.  Every key is
documented where it is declared (the attribute docstrings become the fields'
descriptions).

**The one registry of design methods.**  A method is a subclass of
:class:`DesignSpec` decorated with :func:`register`: its ``method`` literal
names it, ``design_function`` names the function ``(plant, spec, box) ->
Design`` that runs it (imported only when it runs), and :meth:`DesignSpec.check`
holds the checks that need the plant.  The loader, the dispatcher
(:func:`locodesign.designs.run_design`) and the error messages all read
:data:`REGISTRY`; adding a method is one spec class here (or anywhere, e.g. in a
test) and one design module.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Annotated, Any, Callable, ClassVar, Literal, Union, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from .. import limits
from ..designs.weights import parse_poles, per_coupler, per_unit, weight_matrix
from ..errors import ProblemError
from ..model.plant import Plant
from ..model.uncertainty import Box, Interval, LoadRange

Positive = Annotated[float, Field(gt=0)]
# A unit's mass, kg: a gram to a million tonnes. Below that the model's numbers under- and
# overflow (1e-300 kg gave spectral abscissae of exactly 0 that a sweep took for "met").
Mass = Annotated[float, Field(ge=1e-3, le=1e9)]
Slack = Annotated[float, Field(ge=0, le=1.0)]
NonNegative = Annotated[float, Field(ge=0)]
NonPositive = Annotated[float, Field(le=0)]
Seed = Annotated[int, Field(ge=0)]          # numpy's generators take no negative seed
Matrix = Union[float, list[float], list[list[float]]]


class Spec(BaseModel):
    """Base of every section: unknown keys refused, frozen, TOML's types kept, floats finite."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False,
                              use_attribute_docstrings=True)


# -- sections ---------------------------------------------------------------------
class UnitBlockSpec(Spec):
    """One block of a train in ``[plant] units``: ``count`` units of the same kind."""

    count: Annotated[int, Field(ge=1, le=limits.MAX_UNITS)]
    """How many units the block has."""
    mass: Mass | Annotated[list[Mass], Field(min_length=1)]
    """Mass of each unit, kg: one number, or a pattern repeated along the block (``[25e3, 100e3]``: empty,
    loaded, empty, ...)."""
    powered: bool = False
    """Whether every unit of the block has a traction force (a locomotive block)."""

    def masses(self) -> list[float]:
        """The block's masses, unit by unit."""
        pattern = self.mass if isinstance(self.mass, list) else [self.mass]
        return [pattern[i % len(pattern)] for i in range(self.count)]


class PlantSpec(Spec):
    """``[plant]``: paper Table 1 by default; ``masses`` / ``k`` lists, or ``units`` blocks, make a train."""

    M1: Mass | None = None
    """Engine mass, kg (paper: 50)."""
    M2: Mass | None = None
    """Car mass, kg (paper: 25)."""
    masses: list[Mass] | None = Field(None, min_length=1, max_length=limits.MAX_UNITS)
    """Mass of every unit, engine first, kg (instead of M1 and M2)."""
    units: list[UnitBlockSpec] | None = Field(None, min_length=1)
    """A long train as blocks, head first: ``[{ count = 1, mass = 120e3, powered = true }, { count = 48,
    mass = [25e3, 100e3] }, ...]`` (instead of masses; the powered units come from the blocks)."""
    k: Positive | list[Positive] = 5.0
    """Coupler stiffness, N/m: one for every coupler or one per coupler."""
    mu: NonNegative = 0.002
    """Rolling friction coefficient, s/m: the friction force is mu M g v."""
    g: Positive = 9.8
    """Gravity, m/s^2."""
    coupler_damping: NonNegative | list[NonNegative] = 0.0
    """Viscous damping of each coupler, N s/m: one value or one per coupler."""
    powered: list[Annotated[int, Field(ge=0)]] = [0]
    """Indices (from 0) of the units with a traction force, one input each."""

    @model_validator(mode="after")
    def _one_way_to_give_masses(self):
        given = [key for key in ("M1", "masses", "units") if key in self.model_fields_set
                 or (key == "M1" and "M2" in self.model_fields_set)]
        if len(given) > 1:
            raise ValueError("give the masses one way: M1 and M2, masses, or units")
        if self.units is not None:
            if "powered" in self.model_fields_set:
                raise ValueError("with units, say which blocks are powered (powered = true in a block), "
                                 "not plant.powered")
            if not any(block.powered for block in self.units):
                raise ValueError("no block of units is powered: give the locomotives' block powered = true")
            if sum(block.count for block in self.units) > limits.MAX_UNITS:
                raise ValueError(f"the blocks have {sum(b.count for b in self.units)} units, more than the "
                                 f"{limits.MAX_UNITS} allowed")
        return self

    def unit_masses(self) -> list[float]:
        """Every unit's mass, head first, however the file gives them."""
        if self.units is not None:
            return [m for block in self.units for m in block.masses()]
        return self.masses or [50.0 if self.M1 is None else self.M1, 25.0 if self.M2 is None else self.M2]

    def powered_units(self) -> list[int]:
        """The indices of the powered units, however the file gives them."""
        if self.units is None:
            return list(self.powered)
        out, start = [], 0
        for block in self.units:
            if block.powered:
                out += list(range(start, start + block.count))
            start += block.count
        return out

    def build(self) -> Plant:
        """The :class:`~locodesign.model.plant.Plant` this section describes."""
        masses = self.unit_masses()
        n_couplings = len(masses) - 1
        for key, value in (("k", self.k), ("coupler_damping", self.coupler_damping)):
            if isinstance(value, list) and len(value) != n_couplings:
                raise ProblemError(f"has {len(value)} entries, expected {n_couplings} (one per coupling)",
                                   key=f"plant.{key}")
        return Plant(tuple(masses), tuple(np.broadcast_to(self.k, (n_couplings,))), self.mu, self.g,
                     tuple(np.broadcast_to(self.coupler_damping, (n_couplings,))), tuple(self.powered_units()))


class LoadSpec(Spec):
    """One uncertain load in ``[uncertainty] mass``: the mass of some units within a range."""

    units: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    """``[first, last]``: the units (indices from 0, both included) whose mass is uncertain."""
    range: Annotated[list[Mass], Field(min_length=2, max_length=2)]
    """``[low, high]`` of each such unit's mass, kg (empty to fully loaded)."""
    each: bool = True
    """Each unit its own mass in the range (wagons loaded independently); false: one mass for the block."""

    @model_validator(mode="after")
    def _ordered(self):
        if self.units[0] > self.units[1]:
            raise ValueError(f"units: first {self.units[0]} after last {self.units[1]}")
        if self.range[0] > self.range[1]:
            raise ValueError(f"range: lower bound {self.range[0]} exceeds upper bound {self.range[1]}")
        return self


class UncertaintySpec(Spec):
    """``[uncertainty]``: the box of mu and k for robust designs and sweeps."""

    mu: Annotated[list[NonNegative], Field(min_length=2, max_length=2)]
    """``[low, high]`` of the friction coefficient."""
    k: Annotated[list[Positive], Field(min_length=2, max_length=2)]
    """``[low, high]`` of the coupler stiffness, N/m (every coupler takes the same value)."""

    mass: list[LoadSpec] = []
    """Uncertain loads: ``[{ units = [1, 48], range = [25e3, 100e3] }, ...]``. The masses are sampled, never
    covered by vertices (A is not affine in them): robust designs use sampled trains as scenarios and the
    sweep's ``trains`` report says with what confidence a design holds over them (docs/designs.md)."""

    @field_validator("mu", "k")
    @classmethod
    def _ordered(cls, v):
        if v[0] > v[1]:
            raise ValueError(f"lower bound {v[0]} exceeds upper bound {v[1]}")
        return v

    def build(self) -> Box:
        """The :class:`~locodesign.model.uncertainty.Box` of this section."""
        loads = tuple(LoadRange(load.units[0], load.units[1], load.range[0], load.range[1], load.each)
                      for load in self.mass)
        return Box(Interval(*self.mu), Interval(*self.k), loads)


class SimulationSpec(Spec):
    """``[simulation]``: horizon and initial state of responses and closed-loop runs."""

    t_final: Positive = 60.0
    """Length of the plotted responses and of every closed-loop run, s."""
    x0: list[float] | None = None
    """Initial state of the regulation response (default: the impulse state, v1 = 1/M1)."""
    dt: Positive | None = None
    """Sample time of the plotted responses of linear designs, s (default: from the fastest pole)."""
    settling_band: Annotated[float, Field(gt=0, lt=1)] = 0.02
    """Settling band, a fraction of the peak deviation (also the speed task's band around v_ref)."""
    grade: Annotated[float, Field(ge=-0.1, le=0.1)] = 0.0
    """A constant uphill grade (rise over run) in every MPC closed-loop run, unknown to every model."""


class SensorsSpec(Spec):
    """``[sensors]``: what the controllers measure (absent: the full state), and the noise."""

    measured: list[Annotated[str, Field(min_length=1)]] = Field(min_length=1)
    """Output names: v<i>, x<i>, deflection<j>, coupler_force<j> (tension positive, N)."""
    sensor_noise: list[Positive] | None = None
    """White-noise intensity of each measured output, unit^2 s; one per output (default 1e-4 each)."""
    process_noise: Positive = 1.0
    """White-noise intensity of a force on every unit, N^2 s."""

    def build(self):
        """The :class:`~locodesign.model.sensors.Sensors` of this section."""
        from ..model.sensors import Sensors

        return Sensors(tuple(self.measured), None if self.sensor_noise is None else tuple(self.sensor_noise),
                       self.process_noise)


class AxisSpec(Spec):
    """One axis of the ``[sweep]`` grid: ``{ min, max, n }``."""

    min: NonNegative
    """Smallest value."""
    max: NonNegative
    """Largest value."""
    n: Annotated[int, Field(ge=1, le=100_000)]
    """Number of grid values, endpoints included."""

    @model_validator(mode="after")
    def _ordered(self):
        if self.min > self.max:
            raise ValueError(f"min {self.min} exceeds max {self.max}")
        return self

    def values(self) -> np.ndarray:
        """The grid values along this axis."""
        return np.linspace(self.min, self.max, self.n)


class SweepSpec(Spec):
    """``[sweep]``: a grid of (mu, k) and optionally a seeded random sample."""

    mu: AxisSpec
    """The friction axis."""
    k: AxisSpec
    """The stiffness axis, N/m."""
    samples: Annotated[int, Field(ge=0)] = 0
    """Random points of the grid's box, besides the grid."""
    seed: Seed = 0
    """Seed of the random points."""
    responses: bool = True
    """Also compute the response metrics (settling times, peaks), not only the modal ones."""
    trains: Annotated[int, Field(ge=0)] = 0
    """Sampled trains for the sampled robustness report: masses drawn from ``[uncertainty] mass``, (mu, k)
    from the grid's box (seeded by ``seed``); each design's fraction that meets its region or limits, with a
    95 % Clopper-Pearson lower bound, and the worst train."""

    @property
    def points(self) -> int:
        """Grid points plus random samples (plus sampled trains)."""
        return self.mu.n * self.k.n + self.samples + self.trains


# -- the track and the real train (issue 14) ---------------------------------------------------
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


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
    lookahead: Annotated[float, Field(ge=0.1, le=1e3)] = 2.0
    """The planned run and an MPC's target take the target speed this many seconds ahead (the time
    constant the planned speed follows it with), s; at least 0.1 s (a shorter one makes the plan a
    step the integrator chatters on)."""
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

    slack: Slack | list[Slack] = 0.0
    """Total free travel of each coupler, m (|deflection| <= slack / 2 carries no spring force): one
    number or one per coupler; 0 (none) or at least a micrometre (a band thinner than that makes a
    restart of the integration at every rounding of the deflection)."""

    @field_validator("slack")
    @classmethod
    def _a_real_band(cls, value):
        for v in value if isinstance(value, list) else [value]:
            if 0 < v < 1e-6:
                raise ValueError(f"a slack of {v:g} m: 0 for none, or at least 1e-6 m")
        return value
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


ROUTE_SECTIONS = {"route": RouteSpec, "resistance": ResistanceSpec, "couplers": CouplersSpec}
"""The track and the real train (issue 14), each optional; built by :func:`.route.build_train`."""


# -- design methods ---------------------------------------------------------------------
class DesignSpec(Spec):
    """Base of every design method: a name, a method, the function that runs it, its load-time checks."""

    name: Annotated[str, Field(min_length=1)]
    """The design's name, unique in the problem: printable text (no newline, tab or other control character)."""

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        import unicodedata

        bad = [c for c in v if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp")]
        if bad:
            raise ValueError(f"a name is one line of printable text; it has {repr(bad[0])}")
        if not v.strip():
            raise ValueError("a name needs a printable character")
        return v

    design_function: ClassVar[str | Callable | None] = None
    """``"module:function"`` (relative to ``locodesign.designs``) or a callable ``(plant, spec, box) -> Design``."""

    def check(self, plant: Plant, problem: "Any", where: str) -> None:
        """Checks that need the plant and the problem's other sections; raise ProblemError naming ``where``."""
        if getattr(self, "robust", False) and problem.uncertainty is None:
            raise ProblemError("robust = true needs an [uncertainty] box", key=f"{where}.robust")


REGISTRY: dict[str, type[DesignSpec]] = {}
"""Every design method: its name -> its spec class (kept by :func:`register`)."""


def method_of(spec_class: type[DesignSpec]) -> str:
    """The method name of a spec class (its ``method`` literal)."""
    return get_args(spec_class.model_fields["method"].annotation)[0]


def register(spec_class: type[DesignSpec]) -> type[DesignSpec]:
    """Add a design method (a class decorator); its ``method`` literal is its name."""
    REGISTRY[method_of(spec_class)] = spec_class
    problem_model.cache_clear()
    return spec_class


def unregister(method: str) -> None:
    """Remove a method (for tests that add a toy one)."""
    REGISTRY.pop(method, None)
    problem_model.cache_clear()


def methods() -> tuple[str, ...]:
    """The names of every registered method, in registration order."""
    return tuple(REGISTRY)


SECTIONS = {"plant": PlantSpec, "uncertainty": UncertaintySpec, "simulation": SimulationSpec, "sweep": SweepSpec,
            "sensors": SensorsSpec, **ROUTE_SECTIONS}
"""The sections of a problem file besides ``[[design]]``."""


@lru_cache(maxsize=1)
def problem_model() -> type[Spec]:
    """The model of a whole problem file, its designs a union of every registered method
    (rebuilt when :func:`register` adds one)."""
    union = Union[tuple(REGISTRY.values())] if len(REGISTRY) > 1 else next(iter(REGISTRY.values()))
    design = Annotated[union, Field(discriminator="method")]
    return create_model("ProblemSpec", __base__=Spec,
                        plant=(PlantSpec, PlantSpec()), uncertainty=(UncertaintySpec | None, None),
                        sensors=(SensorsSpec | None, None),
                        design=(list[design], []), simulation=(SimulationSpec, SimulationSpec()),
                        sweep=(SweepSpec | None, None),
                        **{name: (cls | None, None) for name, cls in ROUTE_SECTIONS.items()})


class ObserverPolesSpec(Spec):
    """``observer = { poles = [...] }``: an observer with these poles (one per estimated state)."""

    poles: list[float | str] = Field(min_length=1)
    """The observer's poles; complex ones as strings like ``"-2+1j"``, with their conjugates."""


class ObserverKeys(Spec):
    """The key of every state-feedback design that [sensors] may ask to estimate its state."""

    observer: Literal["kalman"] | ObserverPolesSpec | None = None
    """With [sensors]: ``"kalman"`` (the steady-state Kalman filter of the noise intensities) or
    ``{ poles = [...] }``; the state feedback then acts on the estimate."""

    def check_observer(self, plant: Plant, problem, where: str) -> None:
        """With [sensors] a state-feedback design must say how it gets its state."""
        if problem.sensors is None:
            if self.observer is not None:
                raise ProblemError("an observer needs [sensors] (what it measures)", key=f"{where}.observer")
            return
        if self.observer is None:
            raise ProblemError(f"{self.method} feeds back the full state, which [sensors] measured = "
                               f"{list(problem.sensors.measured)} does not give: say how it is estimated "
                               '(observer = "kalman" or observer = { poles = [...] })', key=f"{where}.observer")
        if isinstance(self.observer, ObserverPolesSpec):
            from ..model.sensors import Coordinates

            sensors = problem.sensors.build()
            n = Coordinates.for_sensors(plant, sensors).T.shape[0]
            parse_poles(self.observer.poles, n, len(sensors.measured), f"{where}.observer.poles")


class RegionKeys(Spec):
    """Pole-region keys shared by ``lmi-region``, ``robust-place`` and the LMI designs."""

    alpha: NonNegative | None = None
    """Decay rate: every pole has Re s <= -alpha, 1/s."""
    min_damping: Annotated[float, Field(ge=0, lt=1)] | None = None
    """Every pole's damping -cos(angle s) at least this (a conic sector)."""
    max_frequency: Positive | None = None
    """Every pole in the disk |s + disk_center| <= max_frequency, rad/s."""
    disk_center: NonNegative = 0.0
    """Centre of that disk on the negative real axis, 1/s."""

    @model_validator(mode="after")
    def _not_empty(self):
        from ..model.region import Region

        Region(self.alpha, self.min_damping, self.max_frequency, self.disk_center).check_not_empty()
        return self


@register
class OpenLoopSpec(DesignSpec):
    """``open-loop``: no control (the baseline of every comparison)."""

    method: Literal["open-loop"]
    """The method."""
    design_function: ClassVar = "pole:open_loop"


def _check_output(plant: Plant, output: str, key: str) -> None:
    try:
        plant.output_matrix(output)
    except ProblemError as e:
        raise ProblemError(e.message, key=key) from None


@register
class OutputFeedbackSpec(DesignSpec):
    """``output-feedback``: ``u = -gain * y``, the paper's design."""

    method: Literal["output-feedback"]
    """The method."""
    gain: float | Literal["max-damping"]
    """The output gain (paper: 30.5), or ``"max-damping"``: the gain of the largest least damping."""
    output: str = "v1"
    """The measured output y: v<i>, x<i>, deflection<j> or coupler_deflection."""
    design_function: ClassVar = "pole:output_feedback"

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        _check_output(plant, self.output, f"{where}.output")


@register
class PlaceSpec(DesignSpec, ObserverKeys):
    """``place``: state feedback with the requested closed-loop poles."""

    method: Literal["place"]
    """The method."""
    poles: list[float | str] = Field(min_length=1)
    """One pole per state; complex ones as strings like ``"-0.3+0.4j"``, with their conjugates."""
    design_function: ClassVar = "pole:place"

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        parse_poles(self.poles, plant.n_states, plant.n_inputs, f"{where}.poles")
        self.check_observer(plant, problem, where)


@register
class RobustPlaceSpec(DesignSpec, RegionKeys, ObserverKeys):
    """``robust-place``: nominal poles chosen to maximise the worst decay rate over the box."""

    method: Literal["robust-place"]
    """The method."""
    max_gain: Positive
    """Bound on ||K||_2, the force per unit of state: it keeps the traction finite."""
    starts: Annotated[int, Field(ge=1, le=64)] = 8
    """IPOPT starts (seeded pole sets inside the region); the best is kept."""
    seed: Seed = 0
    """Seed of the starting pole sets."""
    design_function: ClassVar = "robust_place:robust_place"

    def check(self, plant, problem, where):
        from ..designs.robust_place import MAX_STATES

        super().check(plant, problem, where)
        if problem.uncertainty is None:
            raise ProblemError("robust-place needs an [uncertainty] box", key=f"{where}.method")
        if plant.n_inputs != 1:
            raise ProblemError("robust-place needs a single powered unit (Ackermann)", key=f"{where}.method")
        if plant.n_states > MAX_STATES:
            raise ProblemError(f"robust-place is for plants with at most {MAX_STATES} states; this one has "
                               f"{plant.n_states}", key=f"{where}.method")
        self.check_observer(plant, problem, where)


@register
class StructuredSpec(DesignSpec):
    """``structured``: a controller of fixed structure on the measured outputs (order 0: ``u = -K y``),
    tuned for the worst damping or decay rate over the nominal plant or the box."""

    method: Literal["structured"]
    """The method."""
    measured: list[Annotated[str, Field(min_length=1)]] | None = Field(None, min_length=1)
    """The outputs the controller measures: v<i>, x<i>, deflection<j>, coupler_force<j> (default: [sensors] measured)."""
    order: Annotated[int, Field(ge=0, le=8)] = 0
    """Number of controller states: 0 is the static gain u = -K y (the only order implemented yet)."""
    objective: Literal["max-damping", "decay", "h2"] = "max-damping"
    """Maximise the worst least damping of the non-rigid modes, or minimise the worst spectral abscissa
    ("h2", the worst H2 norm from the process noise, is not implemented yet)."""
    alpha: NonNegative | None = None
    """max-damping only: also every non-rigid pole has Re s <= -alpha, 1/s (damping alone is scale-free
    and would accept a mode slowed to a standstill, e.g. a coupler spring cancelled by coupler-force
    feedback); default: a quarter of the best worst-case decay rate (a decay design runs first); 0: none."""
    robust: bool = False
    """Hold over the whole [uncertainty] box (its vertices, centre, interior grid and the worst points
    a dense check of the box finds), not only the nominal plant."""
    max_gain: Positive
    """Bound on ||K||_2, the gain on the measured outputs (in their units: N per m/s, N per N, ...)."""
    starts: Annotated[int, Field(ge=1, le=64)] = 4
    """IPOPT starts from seeded random gains (besides the best gain of a coarse scan, with 1 or 2 outputs)."""
    seed: Seed = 0
    """Seed of the random starting gains."""
    design_function: ClassVar = "structured:structured"

    def check(self, plant, problem, where):
        from ..designs.structured import check_spec

        super().check(plant, problem, where)
        try:
            check_spec(plant, self, problem.uncertainty is not None)
        except ProblemError as e:
            raise ProblemError(e.message, key=f"{where}.{e.key}") from None


def _check_weights(spec, plant: Plant, where: str, with_Q: bool = True) -> None:
    if with_Q and spec.Q is not None:
        weight_matrix(spec.Q, plant.n_states, f"{where}.Q", positive=False)
    weight_matrix(spec.R, plant.n_inputs, f"{where}.R", positive=True)


@register
class LqrSpec(DesignSpec, ObserverKeys):
    """``lqr``: minimise the integral of x'Qx + u'Ru, by the solver named."""

    method: Literal["lqr"]
    """The method."""
    Q: Matrix | None = None
    """State weight: a number, the diagonal, or the full matrix (default I)."""
    R: Matrix = 1.0
    """Input weight, positive definite."""
    solver: Literal["riccati", "cvxpy", "casadi"] = "riccati"
    """SLICOT's Riccati solver, the H2 LMI in CVXPY + Clarabel, or Newton in CasADi."""
    output_weights: dict[str, NonNegative] | None = None
    """Extra weight ``w C_y' C_y`` on named outputs, e.g. ``{ coupler_deflection = 100 }``."""
    design_function: ClassVar = "lqr:lqr"

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        _check_weights(self, plant, where)
        for output in self.output_weights or {}:
            _check_output(plant, output, f"{where}.output_weights.{output}")
        self.check_observer(plant, problem, where)


@register
class LmiRegionSpec(DesignSpec, RegionKeys, ObserverKeys):
    """``lmi-region``: every closed-loop pole in the region, nominal or over the whole box."""

    method: Literal["lmi-region"]
    """The method."""
    robust: bool = False
    """Hold the region over the whole [uncertainty] box (one Lyapunov matrix at the four vertices)."""
    objective: Literal["gain", "none"] = "gain"
    """Minimise a bound on ||K||, or take any feasible point."""
    modeler: Literal["direct", "cvxpy"] = "direct"
    """Assemble the LMIs for Clarabel directly, or through CVXPY (the reference)."""
    design_function: ClassVar = "lmi:lmi_region"

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        self.check_observer(plant, problem, where)


class _PerformanceSpec(DesignSpec, RegionKeys, ObserverKeys):
    Q: Matrix | None = None
    """State weight of the performance output (default I)."""
    R: Matrix = 1.0
    """Input weight of the performance output."""
    disturbance: Literal["track", "car", "engine"] = "track"
    """Where the disturbance forces act: every unit, the cars only, or the engine (state feedback; with
    [sensors] and no observer the disturbance is the sensors' process and sensor noise)."""
    robust: bool = False
    """Hold over the whole [uncertainty] box (a guaranteed-cost design; state feedback only)."""

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        _check_weights(self, plant, where)
        if problem.sensors is not None and self.observer is None:
            # With [sensors] and no observer: full-order output feedback by LMI.
            from ..designs.lmi.output import check_output_feedback_spec

            check_output_feedback_spec(plant, self, where)
            return
        self.check_observer(plant, problem, where)


@register
class H2Spec(_PerformanceSpec):
    """``h2``: least H2 norm from the disturbance forces to the weighted state and input."""

    method: Literal["h2"]
    """The method."""
    design_function: ClassVar = "lmi:h2"


@register
class HinfSpec(_PerformanceSpec):
    """``hinf``: least H-infinity norm from the disturbance forces to the weighted state and input."""

    method: Literal["hinf"]
    """The method."""
    design_function: ClassVar = "lmi:hinf"


@register
class MpcSpec(DesignSpec):
    """``mpc``: model predictive control with force limits (regulation or the speed task)."""

    method: Literal["mpc"]
    """The method."""
    backend: Literal["casadi", "daqp", "cvxpy", "clipped-lqr"] = "casadi"
    """QP solver: CasADi conic + DAQP, DAQP's warm workspace, CVXPY + DAQP; or the clipped-LQR baseline."""
    dt: Positive = 0.1
    """Sample time, s."""
    horizon: Annotated[int, Field(ge=1, le=limits.MAX_HORIZON)] = 50
    """Prediction horizon, samples."""
    F_max: Positive | list[Positive]
    """Traction limit, N: one number or one per powered unit."""
    F_min: NonPositive | list[NonPositive] | None = None
    """Braking limit, N (<= 0): one number or one per powered unit; default -F_max."""
    dF_max: Positive | list[Positive] | None = None
    """Rate limit |F_k - F_k-1|, N per sample: one number or one per powered unit."""
    deflection_max: Positive | None = None
    """Limit on every coupler's deflection, m (soft unless deflection_soft = false)."""
    deflection_penalty: Positive = 1e4
    """Exact L1 penalty of the soft deflection limit, per metre of excess (in units of the cost)."""
    deflection_soft: bool = True
    """Soft (penalised) or hard deflection limit."""
    coupler_force_max: Positive | list[Positive] | None = None
    """In-train force limit in tension, N (> 0): one number or one per coupler; a soft limit with an exact
    L1 penalty on the coupler force ``k_j (x_j - x_j+1) + c_j (v_j - v_j+1)``."""
    coupler_force_min: float | list[float] | None = None
    """In-train force limit in compression, N (below coupler_force_max): one number or one per coupler;
    default -coupler_force_max."""
    coupler_penalty: Positive | None = None
    """L1 penalty of the coupler force limits, in units of the cost per newton of the worst predicted excess
    (over every coupler, step and scenario); default: 1e4 times the largest diagonal entry of the QP's
    Hessian, per largest coupler force limit.  Where the hard limits can be met the answer is theirs
    whatever the penalty (docs/designs.md)."""
    Q: Matrix | None = None
    """Regulation: state weight (default I); not with v_ref."""
    R: Matrix = 1.0
    """Force weight; with several powered units it also shares the steady traction."""
    v_ref: float | None = None
    """The speed task: accelerate from rest to v_ref, m/s (offset-free)."""
    velocity_weight: NonNegative = 10.0
    """Speed task: weight of every unit's velocity error."""
    deflection_weight: NonNegative = 10.0
    """Speed task: weight of every coupler's deflection error from its cruise value."""
    offset_free: bool = True
    """Speed task: estimate and cancel the unknown constant force on every unit (grade, wrong mu)."""
    observer_time_constant: Positive = 1.0
    """Time constant of that disturbance estimate, s."""
    robust: bool = False
    """Multi-stage MPC over scenarios of the [uncertainty] box."""
    scenarios: Literal["grid", "vertices"] = "grid"
    """Scenarios: the 3 x 3 grid of {low, nominal, high} mu and k, or the nominal and the 4 vertices."""
    branch_block: Annotated[int, Field(ge=1, le=100)] = 5
    """Multi-stage: each scenario's later moves are held for this many steps (move blocking)."""
    move_block: Annotated[int, Field(ge=1, le=100)] = 1
    """Nominal MPC: the moves after the first are held for this many steps (move blocking: a smaller QP,
    the answer to a long train's coupler limits under a cold QP solver; 1: every move free, and the
    unconstrained MPC is exactly the discrete LQR)."""
    model: Literal["linear", "nonlinear"] = "linear"
    """The prediction model: the linear plant (a QP per step), or the nonlinear train over the route
    (Davis, slack, grade and speed limits ahead; IPOPT per step, speed task only)."""
    design_function: ClassVar = "mpc:mpc"

    def check(self, plant, problem, where):
        super().check(plant, problem, where)
        if self.v_ref is not None and self.Q is not None:
            raise ProblemError("with v_ref the cost is set by velocity_weight and deflection_weight, not Q",
                               key=f"{where}.Q")
        _check_weights(self, plant, where)
        if problem.sensors is not None and self.v_ref is None:
            from ..model.sensors import Sensors

            sensors = Sensors(tuple(problem.sensors.measured))
            if not sensors.sees_position(plant):
                raise ProblemError(f"MPC regulation to rest feeds back every position, which [sensors] measured = "
                                   f"{list(problem.sensors.measured)} cannot see: measure a position (x1) or give "
                                   "the speed task (v_ref)", key=f"{where}.v_ref")
        if self.robust and self.move_block > 1:
            raise ProblemError("move_block is the nominal MPC's; the multi-stage MPC holds its branches' moves "
                               "for branch_block steps", key=f"{where}.move_block")
        if self.coupler_penalty is not None and self.coupler_force_max is None:
            raise ProblemError("penalises the coupler force limits: give coupler_force_max", key=f"{where}.coupler_penalty")
        if self.model == "nonlinear":   # refused here, before any work (the NMPC would ignore them)
            if self.v_ref is None:
                raise ProblemError('model = "nonlinear" drives the speed task: give v_ref', key=f"{where}.v_ref")
            if self.robust:
                raise ProblemError('model = "nonlinear" has no scenarios: robust = true needs the linear model',
                                   key=f"{where}.robust")
            if problem.sensors is not None:
                raise ProblemError('model = "nonlinear" needs the full state: it has no estimator for [sensors]',
                                   key=f"{where}.model")
            for key in ("backend", "move_block"):
                if key in self.model_fields_set:
                    raise ProblemError(f'model = "nonlinear" solves its NLP with IPOPT: {key} is the linear '
                                       "MPC's and would be ignored", key=f"{where}.{key}")
        if self.robust and self.backend == "clipped-lqr":
            raise ProblemError("clipped LQR has no scenarios: robust = true needs a QP backend (daqp, casadi, "
                               "cvxpy)", key=f"{where}.robust")
        self._check_force_limits(plant, problem.simulation.grade, where)
        self._check_coupler_limits(plant, problem.simulation.grade, where)

    def coupler_limits(self, plant: Plant, where: str = "") -> tuple[np.ndarray, np.ndarray] | None:
        """``(coupler_force_min, coupler_force_max)``, one entry per coupler (N), or None without limits."""
        prefix = f"{where}." if where else ""
        if self.coupler_force_max is None:
            if self.coupler_force_min is not None:
                raise ProblemError("needs coupler_force_max (the tension limit) beside it",
                                   key=f"{prefix}coupler_force_min")
            return None
        n = plant.n_units - 1
        if n < 1:
            raise ProblemError("the plant has one unit and no coupler to limit", key=f"{prefix}coupler_force_max")
        f_max = per_coupler(self.coupler_force_max, n, f"{prefix}coupler_force_max")
        f_min = -f_max if self.coupler_force_min is None else per_coupler(self.coupler_force_min, n,
                                                                           f"{prefix}coupler_force_min")
        if np.any(f_min >= f_max):
            raise ProblemError(f"must be below coupler_force_max on every coupler, got {f_min.tolist()} vs "
                               f"{f_max.tolist()}", key=f"{prefix}coupler_force_min")
        return f_min, f_max

    def _check_coupler_limits(self, plant: Plant, grade: float, where: str) -> None:
        """Limits per coupler, and (speed task) a cruise the couplers can carry on the nominal plant."""
        limits_ = self.coupler_limits(plant, where)
        if limits_ is None or self.v_ref is None:
            return
        from ..mpc.qp import speed_task

        task = speed_task(plant, self.v_ref, weight_matrix(self.R, plant.n_inputs, f"{where}.R", positive=True))
        d = -np.asarray(plant.masses) * plant.g * grade          # the grade, as the observer will see it
        cruise = np.asarray(plant.stiffness) * task.z_ss(d)[: plant.n_units - 1]
        f_min, f_max = limits_
        bad = np.flatnonzero((cruise > f_max) | (cruise < f_min))
        if bad.size:
            j = int(bad[0])
            raise ProblemError(f"coupler {j + 1} carries {cruise[j]:.4g} N at v_ref = {self.v_ref} m/s"
                               + (f" on the grade {grade:g}" if grade else "") + f", outside its limits "
                               f"[{f_min[j]:.4g}, {f_max[j]:.4g}] N",
                               key=f"{where}.coupler_force_max" if cruise[j] > f_max[j] else f"{where}.coupler_force_min")

    def _check_force_limits(self, plant: Plant, grade: float, where: str) -> None:
        """Limits per powered unit, and a speed the limits can hold on the nominal plant."""
        m = plant.n_inputs
        F_max = per_unit(self.F_max, m, f"{where}.F_max")
        F_min = -F_max if self.F_min is None else per_unit(self.F_min, m, f"{where}.F_min")
        if self.dF_max is not None:
            per_unit(self.dF_max, m, f"{where}.dF_max")
        if np.any(F_min >= F_max):
            raise ProblemError(f"must be below F_max on every powered unit, got {F_min.tolist()} vs F_max "
                               f"{F_max.tolist()}", key=f"{where}.F_min")
        if self.v_ref is None:
            return
        # Holding v_ref takes the rolling resistance mu g sum(M) v_ref plus the grade's g sum(M) grade.
        need = plant.g * sum(plant.masses) * (plant.mu * self.v_ref + grade)
        if not F_min.sum() <= need <= F_max.sum():
            limit = F_max.sum() if need > 0 else F_min.sum()
            raise ProblemError(f"the force limits ({limit:.4g} N in all) cannot hold v_ref = {self.v_ref} m/s: "
                               f"the resistance there is {need:.4g} N" + (f" with the grade {grade:g}" if grade else ""),
                               key=f"{where}.F_max" if need > 0 else f"{where}.F_min")
        from ..mpc.qp import traction_split

        share = traction_split(weight_matrix(self.R, m, f"{where}.R", positive=True)) * need
        if np.any(share > F_max) or np.any(share < F_min):
            raise ProblemError(f"the steady traction at v_ref = {self.v_ref} m/s, shared by R, is "
                               f"{[round(float(f), 4) for f in share]} N, outside the limits of a powered unit "
                               "(R sets how the units share it)", key=f"{where}.R")
