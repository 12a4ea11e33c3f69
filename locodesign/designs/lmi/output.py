"""Full-order H2 and H-infinity output feedback by LMI (``h2`` / ``hinf`` with ``[sensors]``
and no ``observer``).

**Generalized plant.**  In the coordinates the sensors see
(:meth:`~locodesign.model.sensors.Coordinates.for_sensors`: the full state when a
sensor sees the train's position, else ``z = T x = [deflections, velocities]``)::

    x' = A x + B1 w + B2 u,    z = C1 x + D12 u,    y = C2 x + D21 w,

with ``w = [process force on every unit; sensor noise]`` scaled to unit intensity:
``B1 = [E sqrt(q), 0]``, ``D21 = [0, V^1/2]``, ``C1 = [Q^1/2; 0]``,
``D12 = [0; R^1/2]``, ``C2`` the sensors (``D11 = D22 = 0``).  The spec's
``disturbance`` key is not used: the disturbance of an output-feedback design is the
``[sensors]`` process noise on every unit (and the sensor noise).

**LMIs** (Scherer, Gahinet & Chilali, IEEE TAC 42(7), 1997; Gahinet & Apkarian,
Int. J. Robust Nonlinear Control 4, 1994).  Unknowns ``X, Y`` (symmetric), ``A_hat``,
``B_hat``, ``C_hat``, ``D_hat = 0`` (a strictly proper controller); with
``AA = [[A X + B2 C_hat, A], [A_hat, Y A + B_hat C2]]``, ``XX = [[X, I], [I, Y]]``,
``BB = [[B1], [Y B1 + B_hat D21]]``, ``CC = [C1 X + D12 C_hat, C1]``
(:func:`.blocks.output_feedback_terms`):

- H-infinity: ``min gamma`` s.t. ``XX > 0`` and
  ``[[AA + AA', BB, CC'], [BB', -gamma I, 0], [CC, 0, -gamma I]] < 0``;
- H2: ``min trace(Z)`` s.t. ``XX > 0``, ``[[AA + AA', BB], [BB', -I]] <= 0``,
  ``[[XX, CC'], [CC, Z]] >= 0``;
- a pole region (Chilali & Gahinet 1996) on the closed loop: the state feedback's
  region LMIs with ``M = AA`` and ``Q = XX`` (one Lyapunov matrix for the
  performance and the region, as ``h2`` / ``hinf`` with region keys do).

As the state-feedback ``hinf``, the design sits at ``gamma = 1.005 gamma*`` and spends
the slack on the coupling: ``max s`` s.t. ``[[X, s I], [s I, Y]] >= 0``, i.e. every
eigenvalue of ``X Y`` at least ``s^2`` (``I - X Y`` far from singular: it is what the
controller divides by, and what tends to singular as ``gamma -> gamma*``).

**Reconstruction.**  With ``M N' = I - X Y`` (here ``M = I``, ``N = I - Y X``):
``C_k = C_hat M^-T``, ``B_k = N^-1 B_hat``,
``A_k = N^-1 (A_hat - N B_k C2 X - Y B2 C_k M' - Y A X) M^-T``, ``D_k = 0``, i.e.
``xc' = A_k xc + B_k y``, ``u = C_k xc`` (positive feedback, as
:class:`~locodesign.design.LinearController`); the closed loop's Lyapunov matrix
``P = Pi2 Pi1^-1``, ``Pi1 = [[X, I], [M', 0]]``, ``Pi2 = [[I, Y], [0, N']]``, is never formed.

**Numerics.**  The force is scaled by ``1/max|B2|``, every measurement by its noise
``V^-1/2`` (so ``D21 = [0, I]``) and the state by a diagonal matrix that makes X and Y
alike (:attr:`GeneralizedPlant.scaled`); the controller is scaled back.  Strict blocks
are ``<= -OUTPUT_EPS I``.  The LMIs are assembled for Clarabel directly
(:class:`.clarabel.AffineLmi`, batched, from the numpy block builders the certificate
re-evaluates).

**Certificate** (numpy, never the solver's status): the blocks re-evaluated with the
returned unknowns; the closed loop of the generalized plant and the controller
stable (in z coordinates when the sensors are blind to the position: the full loop
on the plant keeps the rigid-body mode at 0, which is checked to be its only other
pole); the H-infinity norm from w to z (:func:`.certificate.hinf_norm`, Hamiltonian
iteration) at most ``gamma (1 + 1e-6)``, or the H2 norm^2 from a Lyapunov solve at
most the bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from ...analysis.riccati import riccati_gain
from ...design import Certificate, Design, LinearController, SolverInfo
from ...errors import ProblemError
from ...model.region import REGION_TOL, Region
from ...model.sensors import Coordinates, RelativePlant
from .blocks import (NON_STRICT, lyapunov_region_blocks, output_feedback_terms, output_h2_blocks, output_hinf_blocks,
                     stacked_block)
from .certificate import h2_squared, hinf_norm
from .solve import HINF_RELAX, LMI_TOL, blocks_hold

OUTPUT_TOL = 1e-8      # Clarabel's gap and feasibility tolerance for the output-feedback LMIs
OUTPUT_EPS = 1e-6      # strictness margin of the "< 0" blocks of the scaled problem (O(1) entries): 100 x OUTPUT_TOL
NORM_RTOL = 1e-6       # the numpy closed-loop norm may exceed the LMI bound by this (relative)
RIGID_TOL = 1e-8       # the plant's loop poles against the z loop's and the rigid-body 0 (relative)


@dataclass(frozen=True)
class GeneralizedPlant:
    """``x' = A x + B1 w + B2 u``, ``z = C1 x + D12 u``, ``y = C2 x + D21 w`` (``D11 = D22 = 0``),
    ``w`` of unit intensity; the state in ``coordinates`` (the full state, or ``z = T x``).

    Attributes
    ----------
    A, B1, B2, C1, D12, C2, D21 : ndarray
        The partitioned plant (see the module docstring).
    coordinates : Coordinates
        What its state is: ``x`` itself or ``z = T x``.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D21: np.ndarray
    coordinates: Coordinates | None = None

    @classmethod
    def from_plant(cls, plant, Qx: np.ndarray, R: np.ndarray) -> "GeneralizedPlant":
        """The plant with its ``sensors``, weights ``Qx`` (in the sensors' coordinates) and ``R``."""
        sensors = plant.sensors
        coords = Coordinates.for_sensors(plant, sensors)
        A, B2, C2, E = coords.model(plant, sensors.C(plant))
        n, m, p, units = A.shape[0], B2.shape[1], C2.shape[0], E.shape[1]
        if Qx.shape != (n, n):
            raise ValueError(f"Qx is {Qx.shape[0]}x{Qx.shape[1]}, expected {n}x{n} (the sensors' coordinates)")
        B1 = np.hstack([E * np.sqrt(sensors.process_noise), np.zeros((n, p))])
        D21 = np.hstack([np.zeros((p, units)), np.sqrt(sensors.V)])
        C1 = np.vstack([_psd_sqrt(Qx), np.zeros((m, n))])
        D12 = np.vstack([np.zeros((n, m)), _psd_sqrt(R)])
        return cls(A, B1, B2, C1, D12, C2, D21, coords)

    def closed_loop(self, Ak, Bk, Ck) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_cl, B_cl, C_cl)`` from w to z with ``xc' = Ak xc + Bk y``, ``u = Ck xc``."""
        A_cl = np.block([[self.A, self.B2 @ Ck], [Bk @ self.C2, Ak]])
        return A_cl, np.vstack([self.B1, Bk @ self.D21]), np.hstack([self.C1, self.D12 @ Ck])

    @cached_property
    def scaled(self) -> tuple["GeneralizedPlant", float, np.ndarray]:
        """``(plant, u_scale, y_scale)``: the force ``u = u_scale u'``, the measurements
        ``y' = y_scale y``, and the state ``x' = S x``.

        ``u_scale = 1/max|B2|`` (as the state-feedback LMIs), ``y_scale = V^-1/2`` (unit
        noise on every measurement).  ``S`` is diagonal, ``S_ii = (Y_ii / X_ii)^1/4`` with
        ``X = Xc^-1`` and ``Y = Yf^-1`` from the H2 control and filter Riccati equations
        (the values the LMI's X and Y take near the H2 optimum): it makes the scaled X and
        Y alike, which took Clarabel from 0.1 % to 1e-6 of the H2 optimum here.  A state
        scaling leaves the controller (from y to u) as it is.
        """
        u_scale = 1.0 / np.abs(self.B2).max()
        p = self.C2.shape[0]
        y_scale = np.diag(1.0 / np.diag(self.D21[:, -p:]))   # D21 = [0, V^1/2], V diagonal
        B2, D12, C2, D21 = self.B2 * u_scale, self.D12 * u_scale, y_scale @ self.C2, y_scale @ self.D21
        A, B1, C1 = self.A, self.B1, self.C1
        try:
            Xc = riccati_gain(A, B2, C1.T @ C1, D12.T @ D12)[1]
            Yf = riccati_gain(A.T, C2.T, B1 @ B1.T, D21 @ D21.T)[1]
            d = (np.diag(np.linalg.inv(Yf)) / np.diag(np.linalg.inv(Xc))) ** 0.25
        except (ValueError, ArithmeticError, RuntimeError):   # no stabilising solution: the LMI will say why
            d = np.ones(len(A))
        if not np.all(np.isfinite(d) & (d > 0)):
            d = np.ones(len(A))
        return replace(self, A=d[:, None] * A / d[None], B1=d[:, None] * B1, B2=d[:, None] * B2, C1=C1 / d[None],
                       D12=D12, C2=C2 / d[None], D21=D21), u_scale, y_scale


def _psd_sqrt(W: np.ndarray) -> np.ndarray:
    """The symmetric square root of a PSD weight; eigenvalues below 1e-12 of the largest are 0
    (``sqrtm`` of a singular Q is off by sqrt(eps) in its null space)."""
    lam, V = np.linalg.eigh(0.5 * (W + W.T))
    lam = np.where(lam > 1e-12 * max(lam.max(), 0.0), lam, 0.0)
    return (V * np.sqrt(lam)) @ V.T


@dataclass(frozen=True)
class OutputLmiResult:
    """One output-feedback LMI solve: the controller in the plant's units and the raw unknowns."""

    status: str
    solver: SolverInfo
    controller: tuple | None = None        # (Ak, Bk, Ck)
    unknowns: dict = field(default_factory=dict)
    cost: float | None = None              # gamma, or trace(Z)
    margin: float | None = None            # s of the relaxed H-infinity solve
    message: str = ""


def _blocks(plant: GeneralizedPlant, objective: str, region: Region, v: dict, gamma=None) -> dict:
    """Every block that certifies the design, ``name -> block``: negative definite, or negative
    semidefinite for the names in :data:`.blocks.NON_STRICT` (the H2 ones)."""
    terms = (v["X"], v["Y"], v["A_hat"], v["B_hat"], v["C_hat"])
    AA, XX, _, _ = output_feedback_terms(plant, *terms)
    blocks = {"coupling": -XX}
    if objective == "hinf":
        blocks.update(output_hinf_blocks(plant, *terms, v["gamma"] if gamma is None else gamma))
    else:
        blocks.update(output_h2_blocks(plant, *terms, v["Z"]))
    if not region.empty_spec:
        blocks.update(lyapunov_region_blocks(AA, XX, region, stacked_block))
    return blocks


def solve_output_lmi(plant: GeneralizedPlant, objective: str, region: Region = Region(),
                     gamma: float | None = None, tol: float = OUTPUT_TOL) -> OutputLmiResult:
    """Solve the H2 (``objective = "h2"``) or H-infinity LMI for a full-order controller.

    Parameters
    ----------
    plant : GeneralizedPlant
        The partitioned plant, in the units of the problem (scaled here).
    objective : {"h2", "hinf"}
        What to minimise: ``trace(Z)`` or ``gamma``.
    region : Region
        Closed-loop pole region imposed with the same Lyapunov matrix (empty: none).
    gamma : float, optional
        H-infinity only: fix gamma and maximise the coupling margin ``s`` instead.
    tol : float
        Clarabel's gap and feasibility tolerance.

    Returns
    -------
    OutputLmiResult
        ``status`` "ok", "infeasible" or "failed"; the controller ``(Ak, Bk, Ck)`` with
        ``xc' = Ak xc + Bk y``, ``u = Ck xc``; the unknowns of the scaled problem.
    """
    from .clarabel import STATUS, AffineLmi

    start = time.perf_counter()
    scaled, u_scale, y_scale = plant.scaled
    n, m, p, nz = plant.A.shape[0], plant.B2.shape[1], plant.C2.shape[0], plant.C1.shape[0]
    shapes = {"X": (n, n), "Y": (n, n), "A_hat": (n, n), "B_hat": (n, p), "C_hat": (m, n)}
    symmetric = ["X", "Y"]
    if objective == "h2":
        shapes["Z"] = (nz, nz)
        symmetric.append("Z")
    elif gamma is None:
        shapes["gamma"] = ()
    else:
        shapes["s"] = ()
    lp = AffineLmi(shapes, symmetric, batched=True)

    names = _blocks(scaled, objective, region, lp.unknowns(np.zeros(lp.n_x)), gamma)
    if gamma is not None:
        # The coupling margin replaces XX > 0: [[X, s I], [s I, Y]] >= 0 means eig(X Y) >= s^2.
        del names["coupling"]
        eye = np.eye(n)
        lp.add_psd(lambda **v: stacked_block([[v["X"], v["s"] * eye], [v["s"] * eye, v["Y"]]]))
        cost = lp.linear(lambda **v: -v["s"])
    elif objective == "h2":
        cost = lp.linear(lambda **v: np.trace(v["Z"], axis1=-2, axis2=-1))
    else:
        cost = lp.linear(lambda **v: v["gamma"])
    lp.add_psd_blocks(lambda **v: {k: -b for k, b in _blocks(scaled, objective, region, v, gamma).items()
                                   if k in names},
                      {k: 0.0 if k in NON_STRICT else OUTPUT_EPS for k in names})
    sol = lp.solve(cost, tol)
    status = STATUS.get(str(sol.status), str(sol.status))
    solver = SolverInfo("CLARABEL (direct)", status, int(sol.iterations), float(sol.solve_time),
                        time.perf_counter() - start - float(sol.solve_time))
    if status.startswith("infeasible"):
        return OutputLmiResult("infeasible", solver, message=f"Clarabel: {status}")
    if status not in ("optimal", "optimal_inaccurate"):
        return OutputLmiResult("failed", solver, message=f"Clarabel: {status}")
    v = lp.unknowns(np.asarray(sol.x))
    if objective == "h2":
        cost_value = float(np.trace(v["Z"]))
    else:
        cost_value = float(v["gamma"]) if gamma is None else float(gamma)
    Ak, Bk, Ck = reconstruct(scaled, v)
    controller = (Ak, Bk @ y_scale, u_scale * Ck)
    return OutputLmiResult("ok", solver, controller, v, cost_value, v.get("s"))


def reconstruct(plant: GeneralizedPlant, v: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ak, Bk, Ck)`` from the unknowns (``M = I``, ``N = I - Y X``, so ``M N' = I - X Y``)."""
    X, Y = v["X"], v["Y"]
    N = np.eye(len(X)) - Y @ X
    Ck = v["C_hat"]
    Bk = np.linalg.solve(N, v["B_hat"])
    Ak = np.linalg.solve(N, v["A_hat"] - v["B_hat"] @ plant.C2 @ X - Y @ plant.B2 @ Ck - Y @ plant.A @ X)
    return Ak, Bk, Ck


def check_output_feedback_spec(plant, spec, where: str = "") -> GeneralizedPlant:
    """Refuse what a full-order output-feedback ``h2`` / ``hinf`` cannot do, naming the key (prefixed
    by ``where``); the generalized plant of the spec when it can.

    Returns
    -------
    GeneralizedPlant
        The plant, the sensors' noise and the spec's Q and R, in the coordinates the sensors see.

    Raises
    ------
    ProblemError
        ``robust = true`` (the output-feedback design is nominal); ``disturbance`` other than
        "track" (the disturbance is the [sensors] process noise on every unit); a ``Q`` that
        weights the train's position when the sensors cannot see it, or leaves a mode on the
        imaginary axis (the position, when a sensor sees it) unweighted; sensors from which
        an unstable or marginal mode is not detectable (``sensors.measured``).
    """
    prefix = f"{where}." if where else ""
    if spec.robust:
        raise ProblemError("output-feedback H2/H-infinity is nominal: drop robust, or give a robust state-feedback "
                           'design an observer (observer = "kalman")', key=f"{prefix}robust")
    if spec.disturbance != "track":
        raise ProblemError(f"{spec.disturbance!r}: with [sensors] and no observer the disturbance is the sensors' "
                           "process noise on every unit (and their sensor noise); leave disturbance out",
                           key=f"{prefix}disturbance")
    try:
        Qx, R = _weights(plant, spec)
    except ProblemError as e:
        raise ProblemError(e.message, key=f"{prefix}{e.key}") from None
    gp = GeneralizedPlant.from_plant(plant, Qx, R)
    s = _unobservable_mode(gp.A, gp.C2, axis_only=False)
    if s is not None:
        raise ProblemError(f"the mode at s = {s:.3g} is not detectable from {list(plant.sensors.measured)}: no "
                           "controller on these sensors can stabilise it (measure a position, x<i>, for the "
                           "rigid-body mode)", key="sensors.measured")
    s = _unobservable_mode(gp.A, Qx, axis_only=True)
    if s is not None:
        raise ProblemError(f"leaves the mode at s = {s:.3g} unweighted (a zero of the plant on the imaginary axis: "
                           "no optimal controller exists); with a position sensor, weight the position, e.g. "
                           "[10, 1, 10, 1]", key=f"{prefix}Q")
    return gp


def _unobservable_mode(A, C, axis_only: bool) -> complex | float | None:
    """An eigenvalue s of A with ``[A - sI; C]`` rank deficient (PBH), on the imaginary axis or in the
    closed right half-plane; None if there is none."""
    scale = max(1.0, float(np.abs(A).max()))
    for s in np.linalg.eigvals(A):
        if (abs(s.real) if axis_only else s.real) > 1e-9 * scale:
            continue
        M = np.vstack([A - s * np.eye(len(A)), C])
        if np.linalg.svd(M, compute_uv=False)[-1] <= 1e-9 * max(scale, float(np.abs(C).max())):
            if abs(s) <= 1e-9 * scale:   # the rigid-body mode, computed as 1e-16
                return 0.0
            return complex(s) if abs(s.imag) > 0 else float(s.real)
    return None


def _weights(plant, spec) -> tuple[np.ndarray, np.ndarray]:
    """``(Qx, R)`` in the coordinates the sensors see (a Q on the position refused when they are blind to it)."""
    from ..weights import lqr_weights

    relative = Coordinates.for_sensors(plant, plant.sensors).relative
    return lqr_weights(RelativePlant(plant) if relative else plant, spec)


def output_feedback(plant, spec, objective: str) -> Design:
    """Full-order H2 (``objective = "h2"``) or H-infinity output feedback on ``plant.sensors``.

    Parameters
    ----------
    plant : Plant
        The plant, with ``sensors``.
    spec : H2Spec or HinfSpec
        ``Q``, ``R`` and the region keys (``robust`` and ``disturbance`` are refused).
    objective : {"h2", "hinf"}
        Which norm from w to z.

    Returns
    -------
    Design
        ``output_feedback`` a full-order :class:`~locodesign.design.LinearController`, ``K``
        None; ``details`` the bound, the numpy norm, what is measured.

    Raises
    ------
    ProblemError
        See :func:`check_output_feedback_spec`.
    """
    gp = check_output_feedback_spec(plant, spec)
    region = Region.from_spec(spec)
    result = solve_output_lmi(gp, objective, region)
    solves = [result]
    infimum = result.cost
    if objective == "hinf" and result.status == "ok":
        relaxed = solve_output_lmi(gp, objective, region, gamma=HINF_RELAX * result.cost)
        solves.append(relaxed)
        if relaxed.status == "ok":
            result = relaxed
    solver = replace(result.solver, iterations=sum(r.solver.iterations for r in solves),
                     solve_time=sum(r.solver.solve_time for r in solves),
                     build_time=sum(r.solver.build_time for r in solves))
    details = {"robust": False, "region": region.describe(), "measured": list(plant.sensors.measured),
               "designed_in": "deflections and velocities" if gp.coordinates.relative else "the full state",
               "disturbance": "process force on every unit and sensor noise, unit intensity"}
    if result.status != "ok":
        return Design(name=spec.name, method=spec.method, plant=plant, status=result.status, solver=solver,
                      message=result.message, details=details)
    Ak, Bk, Ck = result.controller
    controller = LinearController(A=Ak, B=Bk, C=Ck, D=np.zeros((plant.n_inputs, Bk.shape[1])),
                                  sensors=plant.sensors, kind="full-order")
    certificate, norm = _certificate(gp, plant, controller, result, objective, region)
    if objective == "hinf":
        details.update(hinf_bound=result.cost, hinf_norm=norm, hinf_infimum=infimum, coupling_margin=result.margin)
    else:
        details.update(h2_bound=result.cost, h2_cost=norm)
    details["controller_order"] = controller.order
    ok = certificate.passed
    return Design(name=spec.name, method=spec.method, plant=plant, status="ok" if ok else "failed", solver=solver,
                  certificate=certificate, details=details, output_feedback=controller,
                  message="" if ok else f"solver said {result.solver.status!r} but the numpy re-check failed")


def _certificate(gp: GeneralizedPlant, plant, controller: LinearController, result: OutputLmiResult,
                 objective: str, region: Region) -> tuple[Certificate, float]:
    """The numpy re-check (module docstring) and the closed-loop norm (H-infinity, or H2 squared)."""
    from ...analysis.spectrum import relative_pole_error

    scaled = gp.scaled[0]
    blocks = _blocks(scaled, objective, region, result.unknowns, result.cost if objective == "hinf" else None)
    checks = {name: float(np.linalg.eigvalsh(0.5 * (b + b.T)).max()) for name, b in blocks.items()}
    A_cl, B_cl, C_cl = gp.closed_loop(*result.controller)
    poles = np.linalg.eigvals(A_cl)
    checks["spectral_abscissa"] = float(poles.real.max())
    checks["region_margin"] = float(region.margin(poles).max())
    # The loop on the plant: the same poles, and the rigid-body 0 the sensors cannot see.
    expected = np.concatenate([poles, [0.0]]) if gp.coordinates.relative else poles
    checks["plant_loop_pole_error"] = relative_pole_error(expected, np.linalg.eigvals(controller.closed_loop(plant)[0]))
    if objective == "hinf":
        norm = hinf_norm(A_cl, B_cl, C_cl)
        checks["hinf_norm"], checks["hinf_bound"] = norm, result.cost
        norm_ok = norm <= result.cost * (1 + NORM_RTOL)
        norm_note = f"the H-infinity norm from w to z (Hamiltonian iteration) <= gamma (1 + {NORM_RTOL:g})"
    else:
        norm = h2_squared(A_cl, B_cl, C_cl) if checks["spectral_abscissa"] < 0 else float("inf")
        checks["h2_squared"], checks["h2_bound"] = norm, result.cost
        norm_ok = norm <= result.cost * (1 + NORM_RTOL) + 1e-12
        norm_note = f"the H2 norm^2 from w to z (Lyapunov) <= the bound (1 + {NORM_RTOL:g})"
    passed = (blocks_hold({k: checks[k] for k in blocks}) and checks["spectral_abscissa"] < 0
              and checks["region_margin"] <= REGION_TOL and checks["plant_loop_pole_error"] <= RIGID_TOL and norm_ok)
    where = "deflections and velocities" if gp.coordinates.relative else "the full state"
    notes = (f"LMI blocks re-evaluated in numpy with the returned X, Y, A_hat, B_hat, C_hat (largest eigenvalue: "
             f"< 0 for strict blocks, <= {LMI_TOL:g} for the H2 ones); the closed loop of the generalized plant "
             f"(in {where}) and the controller stable and in the region ({region.describe()}, margin <= "
             f"{REGION_TOL:g}); the loop on the plant has those poles"
             + (" and the rigid-body 0" if gp.coordinates.relative else "")
             + f" (relative {RIGID_TOL:g}); {norm_note}")
    return Certificate("lmi-output-feedback", bool(passed), checks, LMI_TOL, notes), norm
