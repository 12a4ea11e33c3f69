"""Structured output feedback (``structured``): a static gain on the measured outputs, tuned robustly.

The controller measures ``y = C_y x`` (the outputs named in ``measured``) and applies

    u = -K_y y        (K_y: one row per input, one column per measured output),

so the loop is ``A - B K_y C_y`` and ``K = K_y C_y`` is the state gain it amounts to
(for display; a coupler-force row ``C_y`` moves with k, so off the nominal plant the
loop is ``A(mu, k) - B K_y C_y(k)``).

**The polynomial.**  With one input, ``det(sI - A + B K_y C_y) = det(sI - A) + K_y C_y
adj(sI - A) B`` is affine in K_y; its coefficients come from the Faddeev-LeVerrier
recursion (:func:`~locodesign.designs.robust_place.closed_loop_poly_map`, times
``C_y'``): :func:`output_poly_map`.  Sensors blind to the train's position
(``C_y r = 0``, r the rigid-body direction) leave the root ``s = 0`` for every gain and
every (mu, k): the constant coefficient is identically 0 and is dropped, which divides
the root out exactly.  What is left, ``p(s)`` of degree d, carries the non-rigid modes.

**The tests, factor by factor.**  Each scenario's p is written as a product of real
factors, ``p(s) = prod_i (s^2 + b_i s + c_i) (s + e)`` (the linear factor when d is
odd), whose coefficients are NLP variables tied to p's by d polynomial equalities
(:func:`factor_coefficients`; started from numpy's roots, :func:`factors_of`).  Then

- every root has ``Re s < -a`` iff every shifted factor has positive coefficients:
  ``b_i - 2a > 0``, ``a^2 - a b_i + c_i > 0``, ``e - a > 0`` (``objective = "decay"``:
  maximise a; the worst spectral abscissa is ``-a``);
- every root has damping ``>= zeta`` iff it lies in the sector ``|arg(-s)| <= theta``,
  ``cos theta = zeta``: for a factor with ``b, c > 0`` that is ``b >= 2 zeta sqrt(c)``
  (complex roots: their damping is ``b / (2 sqrt c)``; real roots: ``b >= 2 sqrt c`` already),
  imposed as ``b^2 - 4 zeta^2 c >= 0``; a linear factor's root is real (``objective =
  "max-damping"``: maximise zeta).  The roots are also kept left of ``-alpha`` (``b - 2
  alpha >= 0``, ``alpha^2 - alpha b + c >= ROOT_FLOOR^2``, ``e - alpha >= ROOT_FLOOR``):
  damping alone is scale-free, so without a floor the worst damping can be pushed towards 1
  by slowing a mode to a standstill (on the paper plant ``K_y = (0, -3)`` on v1 and
  coupler_force1 cancels the coupler spring at every k).  Without ``alpha`` the floor is
  ``AUTO_FLOOR`` times the best worst-case decay rate, from a decay design run first;
  ``alpha = 0`` asks for none.

Equivalently, one polynomial per scenario: the sector is the left half-plane turned by
``+phi`` and by ``-phi``, ``phi = asin(zeta)``, so the damping test is the Hurwitz test
of ``p(l e^{j phi}) p(l e^{-j phi})`` (degree 2d, ``q_k = sum_{i+l=k} a_i a_l cos((i-l) phi)``)
and the decay test that of ``p(s - a)``.  That was the first formulation, with the Routh
array's first column as the constraints; at degree 10 (a 3-unit train) IPOPT failed in
more than half of its solves (the recursion's divisions, and a barrier that rewards its
huge entries), where the factor form converges; see docs/designs.md.  Frequencies are
scaled (``omega``: the faster of the open loop's and the unit-gain loop's largest ``|s|``) so
that the coefficients are of one size.

**The optimisation** (CasADi + IPOPT): maximise the margin variable (zeta, or a) over
K_y and the factors, subject to every scenario's test and ``||K_y||_2 <= max_gain``.
Scenarios: the nominal plant (``robust = false``), or the box's vertices, centre and
interior 3 x 3 grid; then **rounds** of cutting planes: the dense box check
(:func:`~locodesign.designs._box_check.dense_box_check`) finds the worst point of the
box, it becomes a scenario and the problem is solved again from the last gain, until the
dense worst is within ``ROUND_TOL`` of the optimised worst (at most ``MAX_ROUNDS``
rounds).  The NLP is built once with ``MAX_ROUNDS`` spare scenario slots (scenarios are
parameters; an unused slot's factors are fixed and its constraints free).  Starts: the
best gain of a coarse numpy scan when K_y has 1 or 2 entries, and ``starts`` seeded random
gains; a start that leaves a pole right of ``-alpha`` gets a decay solve first.  Each
local solution is solved again with its factors read afresh from its roots (up to
``MAX_RESTARTS`` times): the factors fix which roots share a quadratic, and IPOPT can stop
where two real roots of different factors meet.

**The certificate**: numpy eigenvalues confirm the optimised worst case -- nominal: the
exact closed-loop eigenvalues, to ``NOMINAL_TOL``; robust: the dense box check (vertices,
a 41 x 41 grid and 2000 random points), to ``ROBUST_TOL`` -- the decay floor alpha on the
same points, and ``||K_y|| <= max_gain``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..design import Certificate, Design, LinearController, SolverInfo
from ..errors import ProblemError
from ..model.plant import Plant
from ..analysis.modal import rigid_tolerance
from ..model.sensors import SEES_TOL, Sensors
from ._box_check import dense_box_check
from .robust_place import closed_loop_poly_map, scenario_points

ROUND_TOL = 1e-4         # the rounds stop when the dense worst is this close to the optimised worst
MAX_ROUNDS = 4           # cutting-plane rounds at most (each adds the dense check's worst point)
ROBUST_TOL = 1e-3        # certificate, robust: dense box check against the optimised worst case
NOMINAL_TOL = 1e-6       # certificate, nominal: exact eigenvalues against the optimised worst case
GAIN_TOL = 1e-6          # relative: ||K_y|| may exceed max_gain by this (IPOPT's constraint tolerance)
MAX_DAMPING = 1.0        # the damping margin's bound: beyond 1 the factor test would still pass far-apart real roots
ROOT_FLOOR = 1e-4        # max-damping: roots kept this far (in units of omega) from s = -alpha, which passes any damping test
MAX_RESTARTS = 3         # IPOPT restarts from a local solution with its factors read afresh
RESTART_GAIN = 1e-6      # ... while each gains at least this in the claimed worst case
AUTO_FLOOR = 0.25        # max-damping without alpha: the decay floor is this part of the best worst-case decay rate
SCAN_SIDE = {1: 201, 2: 41}   # coarse numpy scan of K_y: points per axis, for 1 or 2 measured outputs
SCAN_REACH = 30.0        # the scan and the random starts: scaled gains up to this (B K_y C_y 30 times A's size)
# constr_viol_tol: IPOPT's default 1e-4 would let ||K_y|| and the factor identities drift, and an optimum
# at a double root (usual for decay) moves with the square root of that drift.
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500,
                 "ipopt.tol": 1e-10, "ipopt.constr_viol_tol": 1e-12}
OBJECTIVES = {"max-damping": "min_damping", "decay": "spectral_abscissa"}


# -- the polynomial and its factors -----------------------------------------------------------
def output_poly_map(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(c0, G)`` with ``coeffs(det(sI - A + B K_y C)) = c0 + G K_y'`` (one input; highest power first).

    Examples
    --------
    >>> from locodesign import Plant
    >>> p = Plant.paper()
    >>> c0, G = output_poly_map(p.A, p.B, p.C)
    >>> bool(np.allclose(c0 + G @ [30.5], np.poly(p.A - 30.5 * p.B @ p.C)))
    True
    """
    c0, G = closed_loop_poly_map(np.asarray(A), np.asarray(B))
    return c0, G @ np.asarray(C).T


def factor_coefficients(factors, degree: int) -> list:
    """Coefficients after the leading 1 (highest power first) of the monic polynomial of degree
    ``degree`` with factors ``[b_1, c_1, ..., b_m, c_m (, e)]``: ``prod (s^2 + b_i s + c_i) (s + e)``
    (the linear factor when the degree is odd).  Plain arithmetic: numbers or CasADi expressions.

    Examples
    --------
    >>> factor_coefficients([3.0, 2.0, 4.0], 3)            # (s^2 + 3 s + 2)(s + 4)
    [7.0, 14.0, 8.0]
    """
    poly = [1.0]
    pieces = [[1.0, factors[2 * i], factors[2 * i + 1]] for i in range(degree // 2)]
    if degree % 2:
        pieces.append([1.0, factors[degree - 1]])
    for piece in pieces:
        out = [0.0] * (len(poly) + len(piece) - 1)
        for i, a in enumerate(poly):
            for j, b in enumerate(piece):
                out[i + j] = out[i + j] + a * b
        poly = out
    return poly[1:]


def factors_of(coeffs) -> list[float]:
    """``[b_1, c_1, ..., (e)]`` of a monic real polynomial from its roots: each conjugate pair a
    quadratic; the real roots paired closest first (two real roots in different factors cannot
    turn into a complex pair, so the ones about to meet share a factor), the one left over alone
    when the degree is odd.

    Examples
    --------
    >>> [round(v, 12) for v in factors_of(np.poly([-1.0, -2.0, -4.0]))]     # (s^2 + 3 s + 2)(s + 4)
    [3.0, 2.0, 4.0]
    """
    roots = np.roots(coeffs)
    tol = 1e-9 * np.maximum(1.0, np.abs(roots))
    pairs = sorted(roots[roots.imag > tol], key=lambda r: r.real)
    real = list(np.sort(roots[np.abs(roots.imag) <= tol].real))
    out = []
    for r in pairs:
        out += [-2.0 * r.real, abs(r) ** 2]
    while len(real) > 1:
        i = int(np.argmin(np.diff(real)))
        a, b = real.pop(i), real.pop(i)
        out += [-(a + b), a * b]
    if real:
        out.append(-real[0])
    return [float(v) for v in out]


# -- what the loop sees --------------------------------------------------------------------
@dataclass(frozen=True)
class _Loop:
    """The plant as the static loop sees it: ``A(mu, k)``, ``C_y(k) = C0 + k C1``, the rigid roots."""

    plant: Plant
    measured: tuple[str, ...]
    C_nominal: np.ndarray
    C0: np.ndarray
    C1: np.ndarray
    rigid: int                 # structural roots at s = 0 (1 for position-blind sensors)
    tol: float                 # |s| below which a remaining root counts as at rest (damping 0)

    @classmethod
    def of(cls, plant: Plant, measured: tuple[str, ...]) -> "_Loop":
        C_nominal = np.asarray(plant.sensor_matrix(measured))
        if plant.n_units > 1:      # C_y(k) is affine in k (a coupler force is k d + c d'): read it off k = 1, 2
            C_1 = np.asarray(plant.with_parameters(k=1.0).sensor_matrix(measured))
            C1 = np.asarray(plant.with_parameters(k=2.0).sensor_matrix(measured)) - C_1
            C0 = C_1 - C1
        else:
            C0, C1 = C_nominal, np.zeros_like(C_nominal)
        blind = np.abs(C_nominal @ plant.rigid_direction).max() <= SEES_TOL * max(1.0, np.abs(C_nominal).max())
        return cls(plant, measured, C_nominal, C0, C1, int(blind), rigid_tolerance(plant.A))

    def C_at(self, k) -> np.ndarray:
        """``C_y`` at stiffnesses ``k``: shape ``k.shape + (p, n)``."""
        k = np.asarray(k, dtype=float)[..., None, None]
        return self.C0 + k * self.C1

    def matrices(self, scenarios) -> tuple[np.ndarray, np.ndarray]:
        """``(A_j, C_j)`` stacked over scenarios ``(mu, k)``; ``None`` is the nominal plant itself."""
        A, C = [], []
        for point in scenarios:
            if point is None:
                A.append(np.asarray(self.plant.A))
                C.append(self.C_nominal)
            else:
                A.append(np.asarray(self.plant.A_at(*point)))
                C.append(self.C_at(point[1]))
        return np.array(A), np.array(C)

    def closed_loop(self, K_y: np.ndarray, A: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``A - B K_y C`` for stacked ``A`` and ``C``."""
        return A - np.asarray(self.plant.B) @ K_y @ C

    def moving(self, eig: np.ndarray) -> np.ndarray:
        """The eigenvalues (..., n) without the structural roots at 0 (the smallest |s| of each point)."""
        if not self.rigid:
            return eig
        order = np.argsort(np.abs(eig), axis=-1)[..., self.rigid:]
        return np.take_along_axis(eig, order, axis=-1)

    def score(self, objective: str, eig: np.ndarray) -> np.ndarray:
        """Larger is better, per point: the least damping of the non-rigid modes (a mode at rest,
        ``|s|`` below the rigid tolerance, counts 0), or minus their spectral abscissa."""
        eig = self.moving(eig)
        if objective == "decay":
            return -eig.real.max(axis=-1)
        size = np.abs(eig)
        return np.where(size > self.tol, -eig.real / np.maximum(size, 1e-300), 0.0).min(axis=-1)


# -- the NLP -------------------------------------------------------------------------------------
class _Problem:
    """The margin NLP over K_y and every scenario's factors, scenario slots as parameters; built once
    per design and objective, reused by every start and every round."""

    def __init__(self, objective: str, degree: int, n_out: int, slots: int, gain_scale: np.ndarray,
                 max_gain: float, alpha: float):
        import casadi as ca

        self.objective, self.degree, self.n_out, self.slots = objective, degree, n_out, slots
        d, width = degree, (degree + 1) * (n_out + 1)
        x = ca.SX.sym("x", n_out + 1 + slots * d)     # [kappa (K_y = gain_scale kappa), margin, factors...]
        kappa, t = x[:n_out], x[n_out]
        P = ca.SX.sym("p", slots * width)
        g, lower = [], []
        for j in range(slots):
            block = P[j * width:(j + 1) * width]
            c = block[: d + 1] + ca.reshape(block[d + 1:], d + 1, n_out) @ kappa
            F = x[n_out + 1 + j * d: n_out + 1 + (j + 1) * d]
            g += [f - c[i + 1] for i, f in enumerate(factor_coefficients(F, d))]
            lower += [0.0] * d
            shift = t if objective == "decay" else alpha     # every root left of -shift
            for i in range(d // 2):
                b, q = F[2 * i], F[2 * i + 1]
                g += [b - 2 * shift, shift**2 - shift * b + q]
                lower += [0.0, 0.0 if objective == "decay" else ROOT_FLOOR**2]
                if objective == "max-damping":
                    g.append(b**2 - 4 * t**2 * q)             # b >= 2 zeta sqrt(c): damping >= zeta
                    lower.append(0.0)
            if d % 2:
                g.append(F[d - 1] - shift)
                lower.append(0.0 if objective == "decay" else ROOT_FLOOR)
        self.per_slot = len(g) // slots
        self.equalities = np.tile(np.r_[np.ones(d, bool), np.zeros(self.per_slot - d, bool)], slots)
        self.lower = np.array(lower)
        g.append(ca.sumsqr(kappa * ca.DM(gain_scale / max_gain)))
        name = f"structured_{objective.replace('-', '_')}"
        self.solver = ca.nlpsol(name, "ipopt", {"x": x, "f": -t, "g": ca.vertcat(*g), "p": P}, IPOPT_OPTIONS)
        reach = max_gain / gain_scale
        self.lbx = list(-reach) + ([0.0] if objective == "max-damping" else [-np.inf])
        self.ubx = list(reach) + ([MAX_DAMPING] if objective == "max-damping" else [np.inf])

    def solve(self, kappa0, t0: float, maps, active: int):
        """IPOPT from ``(kappa0, t0)`` (factors from the roots at kappa0) with the first ``active`` of
        ``maps`` (scaled ``(c0, G)``) as scenarios; an unused slot is fixed and unconstrained."""
        d = self.degree
        params, x0, lbx, ubx = [], list(kappa0) + [t0], list(self.lbx), list(self.ubx)
        for j in range(self.slots):
            c0, G = maps[min(j, active - 1)]
            params += [c0, G.ravel(order="F")]
            factors = factors_of(c0 + G @ np.asarray(kappa0))
            x0 += factors
            lbx += [-np.inf] * d if j < active else factors
            ubx += [np.inf] * d if j < active else factors
        used = np.arange(self.slots * self.per_slot) < active * self.per_slot
        lbg = np.where(used, self.lower, -np.inf)
        ubg = np.where(used & self.equalities, 0.0, np.inf)
        sol = self.solver(x0=x0, p=np.concatenate(params), lbx=lbx, ubx=ubx,
                          lbg=np.r_[lbg, -np.inf], ubg=np.r_[ubg, 1.0])
        x = np.array(sol["x"]).ravel()
        return x[: self.n_out], float(x[self.n_out]), self.solver.stats()


# -- the design ----------------------------------------------------------------------------------
def resolve_measured(plant: Plant, measured) -> tuple[str, ...]:
    """The outputs the controller measures: ``measured``, else the plant's ``[sensors]``.

    Raises
    ------
    ProblemError
        Neither is given (key ``measured``), or a name is not an output of the plant
        (key ``measured[i]``).
    """
    if measured is None:
        if plant.sensors is None:
            raise ProblemError("structured output feedback needs the outputs it measures: give measured = [...] "
                               "or a [sensors] section", key="measured")
        return tuple(plant.sensors.measured)
    for i, name in enumerate(measured):
        try:
            plant.output_matrix(name)
        except ProblemError as e:
            raise ProblemError(e.message, key=f"measured[{i}]") from None
    if len(set(measured)) != len(measured):
        raise ProblemError(f"measures an output twice: {list(measured)}", key="measured")
    return tuple(measured)


def check_spec(plant: Plant, spec, has_box: bool) -> tuple[str, ...]:
    """Every check of a ``structured`` spec that needs the plant (keys relative to the design).

    Returns
    -------
    tuple of str
        The measured outputs.

    Raises
    ------
    ProblemError
        Naming the key: ``measured``, ``order``, ``objective``, ``alpha``, ``robust``, ``method``.
    """
    measured = resolve_measured(plant, spec.measured)
    if spec.order != 0:
        raise ProblemError(f"order = {spec.order} (a dynamic controller) is not implemented yet; order = 0 is the "
                           "static gain u = -K y", key="order")
    if spec.objective not in OBJECTIVES:
        raise ProblemError(f'objective = "{spec.objective}" is not implemented yet; use "max-damping" or "decay"',
                           key="objective")
    if spec.alpha is not None and spec.objective != "max-damping":
        raise ProblemError("alpha is the decay floor of max-damping; decay maximises the decay rate itself",
                           key="alpha")
    if spec.robust and not has_box:
        raise ProblemError("robust = true needs an [uncertainty] box", key="robust")
    if plant.n_inputs != 1:
        raise ProblemError("structured output feedback needs a single powered unit (the characteristic "
                           "polynomial is then affine in the gain)", key="method")
    return measured


def _sensors(plant: Plant, measured: tuple[str, ...]) -> Sensors:
    """The controller's sensors: the plant's, with their noise where it names them."""
    own = plant.sensors
    if own is not None and own.measured == measured:
        return own
    noise = dict(zip(own.measured, own.sensor_noise)) if own is not None else {}
    return Sensors(measured, tuple(noise.get(name, 1e-4) for name in measured),
                   own.process_noise if own is not None else 1.0)


def _box_scenarios(box) -> list[tuple[float, float]]:
    """Vertices, centre and the interior 3 x 3 grid of the box, each point once."""
    out = []
    for mu, k in scenario_points(box):
        if not any(np.isclose(mu, m, rtol=1e-12, atol=0) and np.isclose(k, kk, rtol=1e-12, atol=0) for m, kk in out):
            out.append((float(mu), float(k)))
    return out


class _Tuner:
    """One design's run state: the loop, its scalings, the scenarios and their polynomial maps, the
    NLPs (built on first use) and the solver's counts."""

    def __init__(self, plant: Plant, spec, loop: _Loop, scenarios: list):
        self.plant, self.spec, self.loop = plant, spec, loop
        self.B = np.asarray(plant.B)
        self.degree = plant.n_states - loop.rigid
        # Gains in units that move A by O(1); frequencies in units of the fastest mode of the open loop
        # or of the loop with a unit gain, whichever is faster (the optimum is near neither, but of their size).
        self.gain_scale = 1.0 / (np.abs(self.B).max() * np.maximum(np.abs(loop.C_nominal).max(axis=1), 1e-300))
        unit = plant.A - self.B @ self.K_y(np.ones(len(self.gain_scale))) @ loop.C_nominal
        self.omega = float(max(np.abs(np.linalg.eigvals(plant.A)).max(), np.abs(np.linalg.eigvals(unit)).max())) or 1.0
        self.row_scale = self.omega ** -np.arange(self.degree + 1.0)
        self.alpha = spec.alpha or 0.0
        self.fastest = None        # the best decay gain, when max-damping takes its floor from it
        self.scenarios = list(scenarios)
        self.maps = [self._poly_map(pt) for pt in self.scenarios]
        self.slots = len(self.scenarios) + (MAX_ROUNDS if spec.robust else 0)
        self.problems: dict[str, _Problem] = {}
        self.iterations, self.statuses, self.solve_time, self.build_time = 0, [], 0.0, 0.0

    def _poly_map(self, point):
        """``(c0, G)`` of a scenario, the rigid root divided out, in scaled frequency and gain units."""
        A_j, C_j = self.loop.matrices([point])
        c0, G = output_poly_map(A_j[0], self.B, C_j[0])
        d = self.degree
        return c0[: d + 1] * self.row_scale, G[: d + 1] * self.row_scale[:, None] * self.gain_scale[None]

    def add(self, point) -> None:
        """One more scenario (a round's cutting plane)."""
        self.scenarios.append(point)
        self.maps.append(self._poly_map(point))

    def K_y(self, kappa) -> np.ndarray:
        return np.atleast_2d(np.asarray(kappa) * self.gain_scale)

    def norm(self, kappa) -> float:
        return float(np.linalg.norm(self.K_y(kappa)))

    def worst(self, kappa, objective: str) -> float:
        """Worst score over the scenarios, from numpy eigenvalues (larger is better)."""
        A_j, C_j = self.loop.matrices(self.scenarios)
        eig = np.linalg.eigvals(self.loop.closed_loop(self.K_y(kappa), A_j, C_j))
        return float(self.loop.score(objective, eig).min())

    def _problem(self, objective: str) -> _Problem:
        if objective not in self.problems:
            start = time.perf_counter()
            self.problems[objective] = _Problem(objective, self.degree, len(self.gain_scale), self.slots,
                                                self.gain_scale, self.spec.max_gain, self.alpha / self.omega)
            self.build_time += time.perf_counter() - start
        return self.problems[objective]

    def local(self, objective: str, kappa):
        """A local optimum from kappa: ``(kappa, claimed)``, the optimised worst score IPOPT claims
        (the damping, or minus the spectral abscissa), or None when IPOPT did not succeed.

        The factors fix which roots share a quadratic, so IPOPT can stop where two real roots of
        different factors meet (they cannot become a complex pair there); each restart reads the
        factors afresh from the roots, until the claim gains less than ``RESTART_GAIN``.
        """
        found = self._solve(objective, kappa)
        for _ in range(MAX_RESTARTS):
            if found is None:
                break
            again = self._solve(objective, found[0])
            if again is None or again[1] <= found[1] + RESTART_GAIN:
                break
            found = again
        return found

    def _solve(self, objective: str, kappa):
        """One IPOPT solve from kappa (see :meth:`local`)."""
        value = self.worst(kappa, objective)
        t0 = min(max(value, 0.0), MAX_DAMPING) if objective == "max-damping" else value / self.omega
        start = time.perf_counter()
        x, t, stats = self._problem(objective).solve(kappa, t0, self.maps, len(self.maps))
        self.solve_time += time.perf_counter() - start
        self.iterations += int(stats.get("iter_count", 0))
        self.statuses.append(stats["return_status"])
        ok = stats["success"] and np.all(np.isfinite(x)) and self.norm(x) <= self.spec.max_gain * (1 + GAIN_TOL)
        return (x, t if objective == "max-damping" else t * self.omega) if ok else None

    def run(self, objective: str, kappa0):
        """A local solve from kappa0.  For max-damping, a start that leaves a pole right of -alpha
        (the damping test needs one that does not) gets a decay solve first, or is skipped when the
        best decay gain is a start already (it is where such decay solves end)."""
        kappa = np.asarray(kappa0, dtype=float)
        if objective == "max-damping" and self.worst(kappa, "decay") <= self.alpha:
            if self.fastest is not None:
                return None
            found = self.local("decay", kappa)
            if found is None or self.worst(found[0], "decay") <= self.alpha:
                return None
            kappa = found[0]
        return self.local(objective, kappa)

    def best(self, objective: str, extra=()):
        """The best local optimum over every start (and the ``extra`` starting kappas), by its worst
        score from eigenvalues: ``(kappa, claimed, worst)``, or None."""
        best = None
        for kappa0 in list(self.starts(objective)) + list(extra):
            found = self.run(objective, kappa0)
            if found is not None:
                value = self.worst(found[0], objective)
                if best is None or value > best[2]:
                    best = (*found, value)
        return best

    def check(self, kappa, box, objective: str):
        """The dense box check of the loop ``A(mu, k) - B K_y C_y(k)``: its ``worst`` is minus the
        worst score (the least damping, negated; or the spectral abscissa)."""
        K_y, loop = self.K_y(kappa), self.loop
        closed = lambda mu, k: loop.closed_loop(K_y, self.plant.A_at(mu, k), loop.C_at(k))
        return dense_box_check(self.plant, None, box, lambda eig: -loop.score(objective, eig), closed_loop=closed)

    def cuts(self, kappa, box, optimised: float):
        """The dense checks of kappa, and the points where they are worse than the scenarios by more
        than ``ROUND_TOL``: the objective's worst, and (max-damping with alpha) the decay floor's."""
        checked = self.check(kappa, box, self.spec.objective)
        points = [(checked.mu, checked.k)] if optimised + checked.worst > ROUND_TOL else []
        floor = self.check(kappa, box, "decay") if self.alpha > 0 and self.spec.objective == "max-damping" else None
        if floor is not None and floor.worst + self.alpha > ROUND_TOL:
            points.append((floor.mu, floor.k))
        return checked, floor, points

    def starts(self, objective: str):
        """Starting kappa: the best of a coarse numpy scan (1 or 2 measured outputs), then ``starts``
        seeded random gains inside ``||K_y|| <= max_gain``."""
        p, spec = len(self.gain_scale), self.spec
        reach = np.minimum(spec.max_gain / self.gain_scale, SCAN_REACH)
        if p in SCAN_SIDE:
            axis = np.linspace(-1.0, 1.0, SCAN_SIDE[p])
            grid = np.stack(np.meshgrid(*[axis * r for r in reach], indexing="ij"), axis=-1).reshape(-1, p)
            grid = grid[np.linalg.norm(grid * self.gain_scale, axis=1) <= spec.max_gain]
            A_j, C_j = self.loop.matrices(self.scenarios)
            K = (grid * self.gain_scale)[:, None, None, :]                    # (gains, 1, 1, p)
            eig = np.linalg.eigvals(A_j[None] - self.B[None, None] @ K @ C_j[None])
            score = self.loop.score(objective, eig).min(axis=1)
            if objective == "max-damping":   # meeting the decay floor ranks first
                decay = self.loop.score("decay", eig).min(axis=1)
                score = np.where(decay > self.alpha, score, decay - self.alpha - 10.0)
            yield grid[int(np.argmax(score))]
        rng = np.random.default_rng(spec.seed)
        for _ in range(spec.starts):
            kappa = rng.uniform(-1.0, 1.0, p) * reach
            yield kappa * min(1.0, spec.max_gain / max(self.norm(kappa), 1e-300))


def structured(plant: Plant, spec, box=None) -> Design:
    """A static gain ``u = -K_y y`` on the measured outputs that maximises the worst damping
    (or decay rate) over the nominal plant or the box (see the module doc).

    Parameters
    ----------
    plant : Plant
        One powered unit.
    spec : StructuredSpec
        ``measured``, ``order`` (0), ``objective``, ``alpha``, ``robust``, ``max_gain``, ``starts``, ``seed``.
    box : Box, optional
        The ``[uncertainty]`` box (needed with ``robust = true``; without it, ``worst_case`` is
        reported over it too).

    Returns
    -------
    Design
        ``output_feedback`` is the static controller (``D = -K_y``); ``K = K_y C_y``;
        details ``gain`` (K_y, one entry per measured output), ``measured``, ``worst_case``,
        ``scenarios``, ``rounds``.

    Raises
    ------
    ProblemError
        Bad input (see :func:`check_spec`).
    """
    measured = check_spec(plant, spec, box is not None)
    start = time.perf_counter()
    tuner = _Tuner(plant, spec, _Loop.of(plant, measured), _box_scenarios(box) if spec.robust else [None])
    tuner.build_time += time.perf_counter() - start
    if spec.objective == "max-damping" and spec.alpha is None:
        # The default decay floor: a fraction of the best worst-case decay rate the gain bound allows.
        fastest = tuner.best("decay")
        if fastest is not None and fastest[2] > 0:
            tuner.alpha, tuner.fastest = AUTO_FLOOR * fastest[2], fastest[0]
    best = tuner.best(spec.objective, [] if tuner.fastest is None else [tuner.fastest])

    def info():
        return SolverInfo(name="CasADi + IPOPT", status=", ".join(sorted(set(tuner.statuses))) or "no start",
                          iterations=tuner.iterations, solve_time=tuner.solve_time, build_time=tuner.build_time)

    if best is None:
        floor = f" with every non-rigid pole left of -{tuner.alpha:.4g}" if tuner.alpha else ""
        return Design(name=spec.name, method=spec.method, plant=plant, status="infeasible", solver=info(),
                      message=f"no gain with ||K_y|| <= {spec.max_gain:g} makes every scenario stable{floor} "
                              f"(IPOPT from {spec.starts + (len(measured) in SCAN_SIDE)} starts: {info().status})",
                      details={"measured": list(measured), "scenarios": _points(tuner.scenarios, plant)})

    kappa, optimised, _ = best
    checked, floor, cuts = tuner.cuts(kappa, box, optimised) if box is not None else (None, None, [])
    rounds = 0
    while spec.robust and cuts and rounds < MAX_ROUNDS:
        rounds += 1
        for point in cuts:
            tuner.add(point)
        again = tuner.local(spec.objective, kappa)      # warm: from the last gain
        if again is None:                               # keep the last gain; its claim is the new scenarios' worst
            optimised = tuner.worst(kappa, spec.objective)
        else:
            kappa, optimised = again
        checked, floor, cuts = tuner.cuts(kappa, box, optimised)
    return _design(plant, spec, tuner, kappa, optimised, checked, floor, rounds, info())


def _design(plant, spec, tuner: _Tuner, kappa, optimised: float, checked, floor, rounds: int, info) -> Design:
    """The Design of the tuned gain, with its certificate."""
    metric = OBJECTIVES[spec.objective]
    loop = tuner.loop
    K_y = tuner.K_y(kappa)
    sign = 1.0 if spec.objective == "max-damping" else -1.0     # from "larger is better" back to the metric
    nominal_eig = np.linalg.eigvals(plant.A - tuner.B @ K_y @ loop.C_nominal)
    nominal = {name: float(sign_ * loop.score(obj, nominal_eig[None])[0])
               for name, obj, sign_ in (("min_damping", "max-damping", 1.0), ("spectral_abscissa", "decay", -1.0))}
    gain_norm = tuner.norm(kappa)
    checks = {f"optimised_worst_{metric}": sign * optimised, "gain_norm": gain_norm,
              "gain_excess": gain_norm - spec.max_gain}
    words = metric.replace("_", " ")
    if spec.robust:
        dense = -checked.worst
        checks.update({f"dense_worst_{metric}": sign * dense, "dense_minus_optimised": sign * (dense - optimised)})
        gap, tol = abs(dense - optimised), ROBUST_TOL
        notes = (f"numpy eigenvalues of A(mu, k) - B K_y C_y(k) at {checked.described}: the worst {words} within "
                 f"{ROBUST_TOL:g} of the optimised one (over {len(tuner.scenarios)} scenarios after {rounds} "
                 f"rounds); ||K_y|| against max_gain (relative {GAIN_TOL:g})")
    else:
        checks[f"nominal_{metric}"] = nominal[metric]
        gap, tol = abs(nominal[metric] - sign * optimised), NOMINAL_TOL
        notes = (f"numpy eigenvalues of A - B K_y C_y (nominal): the {words} within {NOMINAL_TOL:g} of the "
                 f"optimised one; ||K_y|| against max_gain (relative {GAIN_TOL:g})")
    floor_excess = 0.0
    if tuner.alpha > 0 and spec.objective == "max-damping":
        worst_abscissa = floor.worst if spec.robust else nominal["spectral_abscissa"]
        floor_excess = worst_abscissa + tuner.alpha
        checks["alpha_excess"] = floor_excess
        notes += f"; every non-rigid pole left of -alpha = -{tuner.alpha:.4g}"
    passed = gap <= tol and gain_norm <= spec.max_gain * (1 + GAIN_TOL) and floor_excess <= tol
    cert = Certificate(kind="eigenvalues", passed=bool(passed), checks=checks, tolerance=tol, notes=notes)
    details = {"gain": K_y[0].tolist(), "measured": list(loop.measured), "objective": spec.objective,
               "scenarios": _points(tuner.scenarios, plant), "rounds": rounds, "gain_norm": gain_norm,
               "max_gain": spec.max_gain, f"optimised_worst_{metric}": sign * optimised,
               "nominal_spectral_abscissa": nominal["spectral_abscissa"], "starts": spec.starts}
    if spec.objective == "max-damping":
        details.update(damping=nominal["min_damping"], alpha=tuner.alpha,
                       alpha_from="alpha" if spec.alpha is not None else f"{AUTO_FLOOR:g} x the best decay rate")
    if checked is not None:
        details["worst_case"] = dict(checked.as_dict(metric), value=sign * -checked.worst)
    controller = LinearController(A=np.zeros((0, 0)), B=np.zeros((0, len(loop.measured))),
                                  C=np.zeros((plant.n_inputs, 0)), D=-K_y, sensors=_sensors(plant, loop.measured),
                                  kind="static")
    return Design(name=spec.name, method=spec.method, plant=plant, status="ok" if passed else "failed",
                  K=K_y @ loop.C_nominal, solver=info, certificate=cert, details=details,
                  message="" if passed else "the eigenvalue check disagrees with the optimised worst case",
                  output_feedback=controller)


def _points(scenarios, plant) -> list[list[float]]:
    return [[plant.mu, plant.k] if pt is None else [pt[0], pt[1]] for pt in scenarios]
