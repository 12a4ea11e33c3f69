"""Robustness sweeps: every design's closed loop over a grid (and a sample) of (mu, k).

Linear designs are vectorised: the modal metrics come from
:class:`~locodesign.analysis.spectrum.CharPolyGrid` (exact characteristic polynomials
over the grid) and closed-form quartic roots, or roots tracked along the grid
(:func:`~locodesign.analysis.spectrum.tracked_roots`) for trains, in chunks that bound memory;
the response metrics from a batched exact simulation (``expm`` of every
closed loop, powers by doubling).  MPC designs run closed-loop simulations,
one per point, in worker processes.

Work is split into chunks of points; a chunk is computed by
:func:`evaluate_chunk`, a plain function of picklable arguments, so the same
chunks can run in this process, in local processes (``workers``) or on a
Dask cluster (``scheduler``), and give the same numbers.
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import limits
from .errors import ProblemError, clip, numerical_errors
from .analysis.modal import rigid_tolerance
from .model.region import REGION_TOL, Region
from .mpc.closed_loop import LIMIT_TOL   # N, m: one tolerance for every limit held on a trajectory
from .notebook import dataframe, html_table
from .threads import one_blas_thread

MODAL_METRICS = ("spectral_abscissa", "min_damping", "in_region")
RESPONSE_METRICS = ("settling_time_v1", "settling_time_deflection", "peak_deflection", "peak_force")
MEMORY_LIMIT_BYTES = 1 << 30            # refuse sweeps whose results alone would pass 1 GiB
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
MODAL_CHUNK = 125_000                   # points per chunk of the vectorised modal sweep (~60 MB of work arrays)
RESPONSE_BATCH_VALUES = 41_000_000      # samples x points x states of one batch of responses (~330 MB)
SCHEDULER_TIMEOUT_S = 5                 # to connect to --scheduler; then it is refused
TRACKED_STATES = 24                     # larger: eigvals (a 12-unit train's polynomial roots are too ill-conditioned)
TRACK_CHUNK_ROOTS = 8192                # tracked roots per step of one chunk (128 kB of iterates)
TRACK_MIN_POINTS = 10_000               # smaller grids: eigvals (the polynomials' set-up would not pay)
TRACK_MIN_LINE = 8                      # shorter grid lines: eigvals at every point
ZOH_CHUNK = 20_000                      # points per stacked expm of the sampled-data modal sweep (~10 MB)


@dataclass(frozen=True)
class SweepResult:
    """Metric arrays per design, indexed ``[i_mu][i_k]`` on the grid and ``[i]`` on the sample."""

    mu: np.ndarray
    k: np.ndarray
    designs: dict
    samples: np.ndarray | None = None
    sample_metrics: dict = field(default_factory=dict)
    status: dict = field(default_factory=dict)
    failures: dict = field(default_factory=dict)
    points: int = 0
    trains: dict | None = None          # sampled trains: {"masses": (n, N), "mu": (n,), "k": (n,)}
    train_metrics: dict = field(default_factory=dict)

    def train_report(self, name: str, confidence: float = 0.95) -> dict | None:
        """Of the sampled trains, how many ``name`` meets (:func:`train_met`), the fraction with its
        one-sided Clopper-Pearson lower bound at ``confidence``, and the worst train (the largest
        spectral abscissa); None without sampled trains."""
        from .model.uncertainty import clopper_pearson_lower

        metrics = self.train_metrics.get(name)
        if self.trains is None or metrics is None:
            return None
        met = np.asarray(metrics["met"], dtype=float)
        n, hits = len(met), int(np.nansum(met))
        sa = np.asarray(metrics["spectral_abscissa"], dtype=float)
        worst = None
        if np.isfinite(sa).any() or np.isinf(sa).any():
            i = int(np.argmax(np.where(np.isnan(sa), -np.inf, sa)))
            worst = {"index": i, "spectral_abscissa": float(sa[i]), "met": bool(met[i] == 1),
                     "mu": float(self.trains["mu"][i]), "k": float(self.trains["k"][i]),
                     "masses": [float(m) for m in self.trains["masses"][i]]}
        return {"trains": n, "met": hits, "fraction": hits / n if n else float("nan"),
                f"lower_bound_{round(confidence * 100)}": clopper_pearson_lower(hits, n, confidence), "worst": worst}

    def task_missed(self, name: str) -> int:
        """Points (grid and sample) where a speed task was missed although the limits allow it."""
        count = 0
        for metrics in (self.designs.get(name, {}), self.sample_metrics.get(name, {})):
            if "task_met" in metrics:
                met, feasible = np.asarray(metrics["task_met"]), np.asarray(metrics["task_feasible"])
                count += int(np.sum((met == 0) & (feasible == 1)))
        return count

    @property
    def all_ok(self) -> bool:
        """Every design evaluated at every point, and every feasible speed task met."""
        return all(s == "ok" for s in self.status.values()) and not any(self.task_missed(n) for n in self.designs)

    def __repr__(self) -> str:
        designs = ", ".join(f"{name} {self.status.get(name, 'ok')}" for name in self.designs)
        return f"SweepResult({len(self.mu)} x {len(self.k)} grid" + \
            (f" + {len(self.samples)} samples" if self.samples is not None else "") + f"; {designs})"

    def _repr_html_(self) -> str:
        metrics = [m for m in ("spectral_abscissa", "min_damping", "in_region", "peak_deflection", "peak_force")
                   if any(m in d for d in self.designs.values())]
        rows = []
        for name in self.designs:
            w = self.worst(name)
            rows.append([name, self.status.get(name, "ok"), len(self.failures.get(name, [])), self.task_missed(name)]
                        + [w[m]["value"] if m in w else None for m in metrics])
        return html_table(["design", "status", "failed points", "task missed"] + [f"worst {m}" for m in metrics],
                          rows, f"sweep over {len(self.mu)} x {len(self.k)} (mu, k) points")

    def to_dataframe(self):
        """One row per design and grid point: ``design, mu, k`` and every metric (NaN where a point
        failed); needs pandas."""
        records = []
        for name, metrics in self.designs.items():
            arrays = {m: np.asarray(v, dtype=float) for m, v in metrics.items()}
            for i, mu in enumerate(self.mu):
                for j, k in enumerate(self.k):
                    records.append({"design": name, "mu": float(mu), "k": float(k),
                                    **{m: float(v[i, j]) for m, v in arrays.items()}})
        return dataframe(records)

    def worst(self, name: str) -> dict:
        """Per metric, the worst value on the grid and where: largest spectral abscissa,
        settling time and peaks; smallest damping; any point outside the region."""
        out = {}
        for metric, values in self.designs[name].items():
            v = np.asarray(values, dtype=float)
            if not np.isfinite(v).any() and not np.isinf(v).any():
                continue
            worse_high = metric not in ("min_damping", "in_region")
            flat = np.where(np.isnan(v), -np.inf if worse_high else np.inf, v)
            i = int(np.argmax(flat) if worse_high else np.argmin(flat))
            im, ik = np.unravel_index(i, v.shape)
            out[metric] = {"value": float(v[im, ik]), "mu": float(self.mu[im]), "k": float(self.k[ik])}
        return out


# -- modal metrics, vectorised ----------------------------------------------------------------
def _modal_from_roots(roots, tol, region: Region | None):
    moving = np.abs(roots) >= tol
    real = np.where(moving, roots.real, -np.inf)
    sa = real.max(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(moving, -roots.real / np.abs(roots), np.inf).min(axis=-1)
    margin = (region or Region(alpha=0.0)).margin(roots)
    inside = np.where(moving, margin, -np.inf).max(axis=-1) <= REGION_TOL
    none = ~moving.any(axis=-1)
    return (np.where(none, np.nan, sa), np.where(none, np.nan, zeta), inside.astype(float))


METRIC_RTOL = 1e-9      # tracked roots are accepted when no modal metric can move by more within their disks


def metrics_settled(roots, radius, tol, region: Region | None) -> np.ndarray:
    """Per point (..., n roots), whether every root set within ``radius`` of ``roots`` has the
    same modal metrics as ``roots`` to ``METRIC_RTOL`` (relative; the rigid-mode tolerance, and
    its damping equivalent, as the floor): the same rigid/moving split, spectral abscissa and
    minimum damping, and the same in-region flag (the region's margin is a signed distance, so it
    moves by at most the radius)."""
    az = np.abs(roots)
    moving = az >= tol
    ok = np.all(np.abs(az - tol) > radius, axis=-1)
    re = roots.real
    top = lambda v: np.where(moving, v, -np.inf).max(axis=-1)
    sa = top(re)
    ok &= top(re + radius) - top(re - radius) <= METRIC_RTOL * np.maximum(np.abs(sa), tol)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = -re / az
        dzeta = np.where(radius < az, radius / (az - radius), np.inf)
    low = lambda v: np.where(moving, v, np.inf).min(axis=-1)
    z_min = low(zeta)
    floor = tol / np.maximum(az.max(axis=-1), tol)
    ok &= ~(low(zeta + dzeta) - low(zeta - dzeta) > METRIC_RTOL * np.maximum(np.abs(z_min), floor))
    margin = (region or Region(alpha=0.0)).margin(roots)
    ok &= (top(margin + radius) <= REGION_TOL) | (top(margin - radius) > REGION_TOL)
    return ok


def modal_metrics_grid(plant, K, mus, ks, region=None, threads: int = 2):
    """Spectral abscissa, minimum damping and in-region flag on the tensor grid (n_mu, n_k).

    Exact characteristic polynomials over the grid (:class:`CharPolyGrid`); their roots by
    Ferrari's formula for 4 states, tracked along k from exact eigenvalues every few points
    (:func:`tracked_roots`, every root verified) up to ``TRACKED_STATES``; numpy's eigvals
    beyond, where a polynomial's roots are too ill-conditioned to be worth following."""
    from .analysis.spectrum import SEED_EVERY, CharPolyGrid, quartic_roots, tracked_roots

    mus, ks = np.asarray(mus, dtype=float), np.asarray(ks, dtype=float)
    n = plant.n_states
    if n > TRACKED_STATES or (n != 4 and (len(ks) < TRACK_MIN_LINE or len(mus) * len(ks) < TRACK_MIN_POINTS)):
        M, Kk = np.meshgrid(mus, ks, indexing="ij")
        return modal_metrics_points(plant, K, M.ravel(), Kk.ravel(), region, grid_shape=(len(mus), len(ks)))
    tol = rigid_tolerance(plant.A)
    out = [np.empty((len(mus), len(ks))) for _ in MODAL_METRICS]
    poly = CharPolyGrid(plant, K, (mus.min(), mus.max()), (ks.min(), ks.max()))
    BK = plant.B @ K
    # 4 states: chunks of MODAL_CHUNK points; tracking: chunks whose lines' iterates (rows x
    # seeds x n) stay in cache, which makes a Newton pass 2.5 times faster than on one chunk
    seeds = -(-len(ks) // SEED_EVERY)
    rows = max(1, MODAL_CHUNK // max(1, len(ks)) if n == 4 else TRACK_CHUNK_ROOTS // (seeds * n))

    def work(start):
        stop = min(start + rows, len(mus))
        coeffs = poly.on_grid(mus[start:stop], ks)
        if n == 4:
            roots = quartic_roots(coeffs)
        else:
            block = mus[start:stop]
            roots, _ = tracked_roots(coeffs, ks, lambda i, j: np.linalg.eigvals(plant.A_at(block[i], ks[j]) - BK),
                                     lambda z, radius: metrics_settled(z, radius, tol, region))
        for arr, values in zip(out, _modal_from_roots(roots, tol, region)):
            arr[start:stop] = values

    with ThreadPoolExecutor(max(1, threads)) as pool:   # numpy's ufuncs release the GIL
        list(pool.map(work, range(0, len(mus), rows)))
    return dict(zip(MODAL_METRICS, out))


EIG_BLOCK_VALUES = 1 << 20


def modal_metrics_points(plant, K, mus, ks, region=None, dt=None, grid_shape=None):
    """The same metrics at scattered points (numpy eigvals; ZOH poles through log(z)/dt when dt is set)."""
    mus, ks = np.atleast_1d(mus), np.atleast_1d(ks)
    tol = rigid_tolerance(plant.A)
    if dt is None:
        BK = plant.B @ K
        roots = np.empty((len(mus), plant.n_states), dtype=complex)
        # In blocks of about 8 MB of matrices (10^5 points of a 10-unit train are 320 MB at once),
        # on every core: numpy's eigvals releases the GIL, and each matrix's eigenvalues are
        # computed alone, so the numbers do not depend on the blocks or the threads.
        block = max(1, EIG_BLOCK_VALUES // plant.n_states ** 2)
        spans = [(a, min(a + block, len(mus))) for a in range(0, len(mus), block)]

        def fill(span):
            a, b = span
            roots[a:b] = np.linalg.eigvals(plant.A_at(mus[a:b], ks[a:b]) - BK)

        if len(spans) > 1:
            with ThreadPoolExecutor(min(len(spans), os.cpu_count() or 1)) as pool:
                list(pool.map(fill, spans))
        else:
            fill(spans[0])
    else:
        from scipy.linalg import expm

        n, m = plant.n_states, plant.n_inputs
        roots = np.empty((len(mus), n), dtype=complex)
        for start in range(0, len(mus), ZOH_CHUNK):   # ZOH of every point at once, by stacked expm
            stop = min(start + ZOH_CHUNK, len(mus))
            M = np.zeros((stop - start, n + m, n + m))
            M[:, :n, :n] = plant.A_at(mus[start:stop], ks[start:stop])
            M[:, :n, n:] = plant.B
            E = expm(M * dt)
            Acl = E[:, :n, :n] - E[:, :n, n:] @ K
            roots[start:stop] = np.log(np.linalg.eigvals(Acl).astype(complex)) / dt
    values = _modal_from_roots(roots, tol, region)
    if grid_shape is not None:
        values = tuple(v.reshape(grid_shape) for v in values)
    return dict(zip(MODAL_METRICS, values))


# -- output-feedback controllers: the closed loop of plant and controller at every point ---------
def needs_closed_loop(design) -> bool:
    """Whether a design's closed loop is more than ``A(mu, k) - B K`` with a fixed K: a dynamic
    controller, or sensors that depend on k (a coupler force)."""
    of = design.output_feedback
    return of is not None and (of.order > 0 or any(m.startswith("coupler_force") for m in of.sensors.measured))


def closed_loops(design, plant, mus, ks) -> tuple[np.ndarray, np.ndarray]:
    """``(A_cl, R)`` at every point: closed-loop matrices (g, N, N) and force rows (g, m, N)."""
    of = design.output_feedback
    pairs = [of.closed_loop(plant.with_parameters(mu=m, k=k)) for m, k in zip(mus, ks)]
    return np.array([a for a, _ in pairs]), np.array([r for _, r in pairs])


def closed_loop_metrics(design, plant, mus, ks, region, responses, band, t_final) -> dict:
    """Modal (and response) metrics of an output-feedback design at the points (mus[i], ks[i])."""
    from .analysis.metrics import impulse_metrics

    mus, ks = np.atleast_1d(mus), np.atleast_1d(ks)
    A, R = closed_loops(design, plant, mus, ks)
    roots = np.linalg.eigvals(A)
    tol = rigid_tolerance(plant.A)
    out = dict(zip(MODAL_METRICS, _modal_from_roots(roots, tol, region)))
    if responses:
        moving = np.abs(roots) >= tol
        sa = np.where(moving, roots.real, -np.inf).max(axis=1)
        w = np.where(moving, np.abs(roots), 0.0).max(axis=1)
        N, n = A.shape[1], plant.n_states
        pad = lambda C: np.hstack([C, np.zeros((C.shape[0], N - n))])
        x0 = design.closed_loop_state(plant.B[:, 0])
        values = impulse_metrics(A, x0, pad(plant.C)[0], pad(plant.deflection_matrix), R, t_final, band, tol, sa, w)
        out.update({m: values[m] for m in RESPONSE_METRICS})
    return out


# -- response metrics, batched ------------------------------------------------------------------
def response_metrics_points(plant, K, mus, ks, band=0.02, t_final=60.0):
    """Settling times, peak deflection and peak force of the impulse response at each point.

    Points of similar time scales share one sample grid (groups of at most 256); the metrics
    themselves are :func:`locodesign.analysis.metrics.impulse_metrics`, exactly what the
    evaluator computes for one design.
    """
    from .analysis.metrics import impulse_metrics, metric_grid

    mus, ks = np.atleast_1d(mus), np.atleast_1d(ks)
    A = plant.A_at(mus, ks) - (plant.B @ K)[None]
    roots = np.linalg.eigvals(A)
    tol = rigid_tolerance(plant.A)
    moving = np.abs(roots) >= tol
    sa = np.where(moving, roots.real, -np.inf).max(axis=1)
    w = np.where(moving, np.abs(roots), 0.0).max(axis=1)
    out = {m: np.full(len(mus), np.nan) for m in RESPONSE_METRICS}
    b0 = np.asarray(plant.B[:, 0])
    K_rows = None if not np.any(K) else np.atleast_2d(K)
    stable = sa < 0
    order = np.argsort(np.where(stable, sa, 0.0))
    # Groups of similar time scales share a grid; each group's samples x points x states within budget.
    samples = np.array([metric_grid(sa[i], w[i], t_final, plant.n_states)[2] if stable[i] else 1 for i in order])
    start = 0
    while start < len(order):
        stop = start + 1
        while (stop < len(order) and stop - start < 256
               and samples[start:stop + 1].max() * (stop + 1 - start) * plant.n_states <= RESPONSE_BATCH_VALUES):
            stop += 1
        group = order[start:stop]
        values = impulse_metrics(A[group], b0, plant.C[0], plant.deflection_matrix, K_rows, t_final, band, tol,
                                 sa[group], w[group])
        for m in RESPONSE_METRICS:
            out[m][group] = values[m]
        start = stop
    return out


# -- chunks: the unit of work that runs anywhere -------------------------------------------------
_DESIGNS: dict = {}          # (problem token, name) -> design, in this process (a worker keeps its own)


def problem_token(problem) -> str:
    """A digest of the problem's content: the key under which a process keeps its designs."""
    import hashlib

    designs = [(type(d).__module__, type(d).__qualname__, d.model_dump_json()) for d in problem.designs]
    text = repr((problem.plant, designs, problem.simulation.model_dump_json(), problem.box,
                 None if problem.sweep is None else problem.sweep.model_dump_json()))
    return hashlib.sha256(text.encode()).hexdigest()


@one_blas_thread
def _design_in_process(problem, name: str, token: str):
    """The design ``name`` of ``problem``, built once per process (workers receive the problem itself,
    never a path to read again)."""
    from .runner import safe_design

    key = (token, name)
    if key not in _DESIGNS:
        if len(_DESIGNS) >= 16:
            _DESIGNS.pop(next(iter(_DESIGNS)))
        spec = problem.design_spec(name)
        _DESIGNS[key] = (spec, safe_design(spec, problem))
    return _DESIGNS[key]


@one_blas_thread
def evaluate_chunk(problem, name: str, token: str, mus, ks, responses: bool = True, masses=None) -> dict:
    """Metrics of design ``name`` of ``problem`` at the points (mus[i], ks[i]); with ``masses``
    (one row per point) on those sampled trains (:func:`_trains_chunk`).

    Returns ``{"metrics": {metric: array}, "failures": [(i, reason), ...]}``: a point
    whose evaluation fails is NaN in every metric and listed with its reason.
    """
    spec, design = _design_in_process(problem, name, token)
    mus, ks = np.asarray(mus, dtype=float), np.asarray(ks, dtype=float)
    region = _region_of(spec)
    if design.status != "ok":
        names = MODAL_METRICS + (("met",) if masses is not None else RESPONSE_METRICS)
        return {"metrics": {m: np.full(len(mus), np.nan) for m in names},
                "failures": [(i, f"design {design.status}: {design.message}") for i in range(len(mus))]}
    if masses is not None:
        return _trains_chunk(problem, design, mus, ks, np.asarray(masses, dtype=float), region)
    if design.controller is not None:
        return _mpc_chunk(problem, design, mus, ks, region)
    if needs_closed_loop(design):
        sim = problem.simulation
        return {"metrics": closed_loop_metrics(design, problem.plant, mus, ks, region, responses, sim.settling_band,
                                               sim.t_final), "failures": []}
    K = np.zeros((problem.plant.n_inputs, problem.plant.n_states)) if design.K is None else design.K
    out = modal_metrics_points(problem.plant, K, mus, ks, region)
    if responses:
        out.update(response_metrics_points(problem.plant, K, mus, ks, problem.simulation.settling_band,
                                           problem.simulation.t_final))
    return {"metrics": out, "failures": []}


MPC_METRICS = RESPONSE_METRICS + ("max_force_violation", "recovered_steps", "fallback_steps")
SPEED_METRICS = ("task_met", "task_feasible", "final_speed_error", "time_to_band")


def _mpc_chunk(problem, design, mus, ks, region):
    out = modal_metrics_points(problem.plant, design.K, mus, ks, region, dt=design.dt)
    extra, failures = _mpc_runs(problem, design, [problem.plant.with_parameters(mu=m, k=k) for m, k in zip(mus, ks)])
    out.update(extra)
    return {"metrics": out, "failures": failures}


def _mpc_runs(problem, design, plants) -> tuple[dict, list]:
    """The closed-loop metrics of an MPC design on each plant (its evaluation's runs)."""
    from .evaluate import evaluate

    names = MPC_METRICS + (SPEED_METRICS if design.controller.v_ref is not None else ()) + ("deflection_excess",
                                                                                          "coupler_excess")
    extra = {m: np.full(len(plants), np.nan) for m in names}
    failures = []
    sim = problem.simulation
    for i, plant in enumerate(plants):
        try:
            ev = evaluate(design, plant, x0=problem.x0, t_final=sim.t_final, band=sim.settling_band, detail=False,
                          grade=sim.grade)
        except numerical_errors() as e:   # a failed run is that point's result, not the sweep's end
            failures.append((i, f"{type(e).__name__}: {e}"))
            continue
        for metric in extra:
            extra[metric][i] = ev.metrics.get(metric, np.nan)
        if ev.task:
            extra["task_feasible"][i] = float(ev.task[0].feasible)
    return extra, failures




def train_met(metrics: dict) -> np.ndarray:
    """Per sampled train, 1 where the design meets what it promises: its poles in its region (or
    stable without one), and for MPC also every force limit held, the deflection and coupler force
    limits held and the speed task met where the limits allow it; 0 where not, NaN where the evaluation failed."""
    met = np.asarray(metrics["in_region"], dtype=float) == 1.0
    for key, ok in (("max_force_violation", lambda v: v <= LIMIT_TOL), ("deflection_excess", lambda v: v <= LIMIT_TOL),
                    ("coupler_excess", lambda v: v <= LIMIT_TOL), ("task_met", None)):
        if key not in metrics:
            continue
        v = np.asarray(metrics[key], dtype=float)
        if key == "task_met":
            feasible = np.asarray(metrics.get("task_feasible", np.ones_like(v)), dtype=float)
            met &= (v == 1.0) | (feasible == 0.0) | np.isnan(v)
        else:
            met &= ok(np.nan_to_num(v, nan=0.0))
    out = met.astype(float)
    out[np.isnan(np.asarray(metrics["spectral_abscissa"], dtype=float))] = np.nan
    return out


def _trains_chunk(problem, design, mus, ks, masses, region) -> dict:
    """Modal metrics of the closed loop on each sampled train (masses[i], mus[i], ks[i]), and for
    MPC its closed-loop runs; ``met`` per train (:func:`train_met`)."""
    plants = [problem.plant.with_parameters(mu=m, k=k, masses=row) for m, k, row in zip(mus, ks, masses)]
    roots = np.linalg.eigvals(np.array([_closed_loop_matrix(design, p) for p in plants]))
    if design.dt is not None:   # a sampled-data design: its discrete poles, through s = log(z)/dt
        roots = np.log(roots.astype(complex)) / design.dt
    out = dict(zip(MODAL_METRICS, _modal_from_roots(roots, rigid_tolerance(problem.plant.A), region)))
    failures = []
    if design.controller is not None:
        extra, failures = _mpc_runs(problem, design, plants)
        out.update(extra)
    out["met"] = train_met(out)
    for i, _ in failures:
        out["met"][i] = np.nan
    return {"metrics": out, "failures": failures}


def _closed_loop_matrix(design, plant) -> np.ndarray:
    """The closed loop's state matrix of ``design`` on ``plant``: ``A - B K``, plant and controller
    for output feedback, the ZOH ``Ad - Bd K`` of a sampled-data (MPC) design's unconstrained gain."""
    if design.output_feedback is not None:
        return design.output_feedback.closed_loop(plant)[0]
    K = np.zeros((plant.n_inputs, plant.n_states)) if design.K is None else design.K
    if design.dt is None:
        return plant.A - plant.B @ K
    from scipy.linalg import expm

    n, m = plant.n_states, plant.n_inputs
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = plant.A, plant.B
    E = expm(M * design.dt)
    return E[:n, :n] - E[:n, n:] @ K


def _region_of(spec) -> Region | None:
    keys = ("alpha", "min_damping", "max_frequency")
    if any(getattr(spec, k, None) is not None for k in keys):
        return Region.from_spec(spec)
    return None


# -- the sweep ---------------------------------------------------------------------------------------
def check_size(problem, specs) -> int:
    """Refuse, before any work, a sweep that would take too long (the caps of
    :mod:`locodesign.limits`) or whose results would not fit in memory.

    Returns
    -------
    int
        The number of points (grid and samples).
    """
    sw = problem.sweep
    points = sw.points
    n_designs = len(specs)
    closed_loop = sum(1 for s in specs if s.method == "mpc")
    linear = n_designs - closed_loop
    size = f"{sw.mu.n} x {sw.k.n} grid + {sw.samples} samples = {points} points"
    if sw.responses and points * linear > limits.MAX_RESPONSE_SWEEP_POINTS:
        raise ProblemError(f"{size} for {linear} designs with responses = true: {points * linear} design-points, "
                           f"more than the {limits.MAX_RESPONSE_SWEEP_POINTS} allowed; use a coarser grid, "
                           "fewer designs or responses = false", key="sweep", file=problem.path)
    if points * closed_loop > limits.MAX_CLOSED_LOOP_SWEEP_POINTS:
        raise ProblemError(f"{size} for {closed_loop} MPC designs: {points * closed_loop} closed-loop design-points, "
                           f"more than the {limits.MAX_CLOSED_LOOP_SWEEP_POINTS} allowed; use a coarser grid or "
                           "--design", key="sweep", file=problem.path)
    from .problem import closed_loop_work

    work = points * sum(closed_loop_work(s, problem.simulation.t_final) for s in specs if s.method == "mpc")
    if work > limits.MAX_CLOSED_LOOP_SWEEP_WORK:
        raise ProblemError(f"{size}: the MPC designs' closed-loop runs cost {work:.3g} units (points x steps x "
                           f"(horizon x scenarios)^2), more than the {limits.MAX_CLOSED_LOOP_SWEEP_WORK:.3g} allowed; "
                           "use a coarser grid, a shorter t_final or --design", key="sweep", file=problem.path)
    metrics = len(MODAL_METRICS) + (len(RESPONSE_METRICS) + 1 if sw.responses else 0)
    need = points * n_designs * metrics * 8 * 3            # arrays, their JSON lists, figures
    available = _available_memory()
    limit = min(MEMORY_LIMIT_BYTES * 8, available // 2) if available else MEMORY_LIMIT_BYTES * 8
    if need > limit:
        raise ProblemError(f"{sw.mu.n} x {sw.k.n} grid (+{sw.samples} samples) for {n_designs} designs needs about "
                           f"{need / 2**30:.1f} GiB for its results, more than the {limit / 2**30:.1f} GiB allowed; "
                           "use a coarser grid or fewer designs", key="sweep", file=problem.path)
    return points


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def run_sweep(problem, names=None, workers: int | None = None, scheduler: str | None = None,
              progress=None, chunk_points: int = 32) -> SweepResult:
    """Sweep every design (or ``names``) over ``problem.sweep``; see the module doc."""
    if problem.sweep is None:
        raise ProblemError("the problem has no [sweep] section", key="sweep", file=problem.path)
    specs = [problem.design_spec(n) for n in names] if names else list(problem.designs)
    check_size(problem, specs)
    if scheduler is not None:
        check_scheduler(scheduler)
    sw = problem.sweep
    mus, ks = sw.mu.values(), sw.k.values()
    samples = None
    if sw.samples:
        from .model.uncertainty import Box, Interval

        samples = Box(Interval(sw.mu.min, sw.mu.max), Interval(sw.k.min, sw.k.max)).sample(sw.samples, sw.seed)
    trains = _sampled_trains(problem) if sw.trains else None
    token = problem_token(problem)
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    points = np.column_stack([M.ravel(), Kk.ravel()])
    if samples is not None:
        points = np.vstack([points, samples])
    designs, sample_metrics, status = {}, {}, {}
    jobs = []
    runner = _Runner(workers, scheduler)   # a scheduler that cannot be reached is refused before any design runs
    for spec in specs:
        _, design = _design_in_process(problem, spec.name, token)
        status[spec.name] = design.status
        # Linear designs are vectorised here whatever runs the chunks: one code path, so the
        # numbers do not depend on where the sweep ran.
        if design.status == "ok" and design.controller is None:
            jobs.append((spec.name, "vectorised", None))
        else:
            step = max(1, chunk_points)
            for start in range(0, len(points), step):
                jobs.append((spec.name, "chunk", (start, min(start + step, len(points)))))
        if trains is not None:
            step = len(trains["mu"]) if design.controller is None else max(1, chunk_points)
            for start in range(0, len(trains["mu"]), step):
                jobs.append((spec.name, "trains", (start, min(start + step, len(trains["mu"])))))
    results = {s.name: {} for s in specs}
    try:
        futures = []
        for name, kind, span in jobs:
            if kind == "vectorised":
                futures.append((name, kind, None, runner.local(_vectorised, problem, name, token, mus, ks, samples,
                                                                       sw.responses)))
            elif kind == "trains":
                a, b = span
                futures.append((name, kind, span, runner.submit(evaluate_chunk, problem, name, token,
                                                                trains["mu"][a:b], trains["k"][a:b], False,
                                                                trains["masses"][a:b])))
            else:
                a, b = span
                futures.append((name, kind, span, runner.submit(evaluate_chunk, problem, name, token, points[a:b, 0],
                                                                points[a:b, 1], sw.responses)))
        for done, (name, kind, span, fut) in enumerate(futures, 1):
            value = runner.result(fut)
            if kind == "vectorised":
                results[name]["grid"] = value
            elif kind == "trains":
                results[name].setdefault("train_chunks", []).append((span, value["metrics"]))
                results[name].setdefault("failures", []).extend(
                    {"mu": float(trains["mu"][span[0] + i]), "k": float(trains["k"][span[0] + i]),
                     "reason": f"sampled train {span[0] + i}: {reason}"} for i, reason in value["failures"])
            else:
                results[name].setdefault("chunks", []).append((span, value["metrics"]))
                results[name].setdefault("failures", []).extend(
                    {"mu": float(points[span[0] + i, 0]), "k": float(points[span[0] + i, 1]), "reason": reason}
                    for i, reason in value["failures"])
            if progress:
                progress(done, len(futures))
    except BaseException:
        runner.close(cancel=True)
        raise
    runner.close()
    n_grid = len(mus) * len(ks)
    failures, train_metrics = {}, {}
    for spec in specs:
        r = results[spec.name]
        failures[spec.name] = r.get("failures", [])
        if status[spec.name] == "ok" and failures[spec.name]:
            everywhere = len(points) + (0 if trains is None else len(trains["mu"]))
            status[spec.name] = "failed" if len(failures[spec.name]) == everywhere else "partial"
        if "train_chunks" in r:
            train_metrics[spec.name] = _merge_chunks(r["train_chunks"], len(trains["mu"]))
        if "grid" in r:
            grid, samp = r["grid"]
        else:
            merged = _merge_chunks(r["chunks"], len(points))
            grid = {m: v[:n_grid].reshape(len(mus), len(ks)) for m, v in merged.items()}
            samp = {m: v[n_grid:] for m, v in merged.items()} if samples is not None else {}
        designs[spec.name] = grid
        if samples is not None:
            sample_metrics[spec.name] = samp
    return SweepResult(mus, ks, designs, samples, sample_metrics, status, failures,
                       len(points) + (0 if trains is None else len(trains["mu"])), trains, train_metrics)


def _sampled_trains(problem) -> dict:
    """The sweep's sampled trains: masses from ``[uncertainty] mass``, (mu, k) uniform over the grid's
    box, all from ``[sweep] seed`` (streams apart from the grid's random samples)."""
    from .model.uncertainty import sample_masses

    sw = problem.sweep
    rng = np.random.default_rng([sw.seed, 1])
    mu = rng.uniform(sw.mu.min, sw.mu.max, sw.trains)
    k = rng.uniform(sw.k.min, sw.k.max, sw.trains)
    return {"masses": sample_masses(problem.plant.masses, problem.box.loads, sw.trains, seed=[sw.seed, 2]),
            "mu": mu, "k": k}


@one_blas_thread
def _vectorised(problem, name, token, mus, ks, samples, responses):
    spec, design = _design_in_process(problem, name, token)
    K = np.zeros((problem.plant.n_inputs, problem.plant.n_states)) if design.K is None else design.K
    region = _region_of(spec)
    if needs_closed_loop(design):
        M, Kk = np.meshgrid(mus, ks, indexing="ij")
        sim = problem.simulation
        values = closed_loop_metrics(design, problem.plant, M.ravel(), Kk.ravel(), region, responses,
                                     sim.settling_band, sim.t_final)
        grid = {m: v.reshape(len(mus), len(ks)) for m, v in values.items()}
        samp = {}
        if samples is not None:
            samp = evaluate_chunk(problem, name, token, samples[:, 0], samples[:, 1], responses)["metrics"]
        return grid, samp
    grid = modal_metrics_grid(problem.plant, K, mus, ks, region)
    if responses:
        M, Kk = np.meshgrid(mus, ks, indexing="ij")
        resp = response_metrics_points(problem.plant, K, M.ravel(), Kk.ravel(), problem.simulation.settling_band,
                                       problem.simulation.t_final)
        grid.update({m: v.reshape(len(mus), len(ks)) for m, v in resp.items()})
    samp = {}
    if samples is not None:
        samp = evaluate_chunk(problem, name, token, samples[:, 0], samples[:, 1], responses)["metrics"]
    return grid, samp


def _merge_chunks(chunks, n):
    names = chunks[0][1].keys()
    out = {m: np.full(n, np.nan) for m in names}
    for (a, b), value in chunks:
        for m in names:
            out[m][a:b] = value[m]
    return out


class _Runner:
    """Where chunks run: this process, local worker processes, or a Dask cluster."""

    def __init__(self, workers, scheduler):
        self.client = self.pool = None
        if scheduler:
            try:
                from dask.distributed import Client
            except ImportError as e:  # pragma: no cover - dask is a dependency
                raise ProblemError(f"dask.distributed is not installed: {e}", key="--scheduler") from None
            try:
                self.client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
            except Exception as e:  # noqa: BLE001 - whatever answers there (a web server's bytes read as a
                # 3 EiB frame length: MemoryError), it is not a Dask scheduler we can use
                raise ProblemError(f"no Dask scheduler answers at {scheduler} within {SCHEDULER_TIMEOUT_S} s "
                                   f"({type(e).__name__}: {clip(e, 80)})", key="--scheduler") from None
        else:
            workers = (os.cpu_count() or 1) if workers is None else workers
            if workers < 1:
                raise ProblemError(f"must be >= 1, got {workers}", key="--workers")
        self.workers = workers

    def local(self, fn, *args):
        # Computed when its result is asked for, so that progress counts it as it is done.
        return ("call", (fn, args))

    def submit(self, fn, *args):
        if self.client is not None:
            return ("dask", self.client.submit(fn, *args, pure=False))
        if self.workers and self.workers > 1:
            if self.pool is None:   # started only when a chunk needs it (MPC designs)
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                # One BLAS thread per worker: N workers with N threads each fight over N cores
                # (measured: 2 workers gave 1.1x the speed of one; with one thread each, 1.9x).
                # Workers read these when they start; the variables are restored in close().
                self._saved_env = {v: os.environ.get(v) for v in BLAS_THREAD_VARIABLES}
                os.environ.update({v: "1" for v in BLAS_THREAD_VARIABLES})
                self.pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_worker_init)
            return ("pool", self.pool.submit(fn, *args))
        return ("call", (fn, args))

    def result(self, handle):
        kind, value = handle
        if kind == "call":
            fn, args = value
            return fn(*args)
        return value.result()

    def close(self, cancel: bool = False):
        """Stop the workers; ``cancel`` (Ctrl-C, an error) drops queued chunks and
        ends running ones rather than waiting for them."""
        if self.pool is not None:
            if cancel:
                processes = list((getattr(self.pool, "_processes", None) or {}).values())
                self.pool.shutdown(wait=False, cancel_futures=True)
                for process in processes:
                    process.terminate()   # they ignore SIGINT, so the parent ends them
            self.pool.shutdown()
            for name, value in self._saved_env.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
        if self.client is not None:
            self.client.close()


def _worker_init():
    """Worker initialiser: Ctrl-C is the parent's to handle (one message, no traceback per
    worker), and numerical warnings stay quiet as in the parent (a point's nan is its result)."""
    import signal
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warnings.simplefilter("ignore")
    np.seterr(all="ignore")


_SCHEDULER_ADDRESS = re.compile(r"^tcp://(?P<host>[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252})|\[[0-9A-Fa-f:.]+\]):"
                                r"(?P<port>[0-9]{1,5})$")


def check_scheduler(address: str) -> None:
    """Refuse a scheduler address that is not ``tcp://host:port`` (checked before any work)."""
    m = _SCHEDULER_ADDRESS.match(address or "")
    if m is None or not 1 <= int(m.group("port")) <= 65535:
        raise ProblemError(f"expected tcp://host:port (port 1 to 65535), got {clip(repr(address), 60)}",
                           key="--scheduler")


def robustness_summary(problem, evaluations) -> list[dict]:
    """Worst case of the modal metrics over the [sweep] grid for every design with a gain,
    ranked by the worst spectral abscissa (the slowest decay anywhere on the grid)."""
    if problem.sweep is None:
        return []
    mus, ks = problem.sweep.mu.values(), problem.sweep.k.values()
    rows = []
    for ev in evaluations:
        d = ev.design
        if d is None or d.status != "ok" or (d.K is None and d.method != "open-loop" and d.output_feedback is None):
            continue
        K = np.zeros((problem.plant.n_inputs, problem.plant.n_states)) if d.K is None else d.K
        region = _region_of(problem.design_spec(d.name))
        if needs_closed_loop(d):
            M, Kk = np.meshgrid(mus, ks, indexing="ij")
            values = closed_loop_metrics(d, problem.plant, M.ravel(), Kk.ravel(), region, False, 0.02, 1.0)
            grid = {m: v.reshape(len(mus), len(ks)) for m, v in values.items()}
        elif d.dt is None:
            grid = modal_metrics_grid(problem.plant, K, mus, ks, region)
        else:
            M, Kk = np.meshgrid(mus, ks, indexing="ij")
            grid = modal_metrics_points(problem.plant, K, M.ravel(), Kk.ravel(), region, dt=d.dt,
                                        grid_shape=(len(mus), len(ks)))
        result = SweepResult(mus, ks, {d.name: grid})
        w = result.worst(d.name)
        # A metric with no finite value anywhere (an absurd grid overflows) has no worst case: None.
        sa, zeta, inside = (w.get(m) for m in ("spectral_abscissa", "min_damping", "in_region"))
        rows.append({"name": d.name, "worst_spectral_abscissa": sa["value"] if sa else None,
                     "at": [sa["mu"], sa["k"]] if sa else None,
                     "worst_min_damping": zeta["value"] if zeta else None,
                     "all_in_region": bool(inside is not None and inside["value"] == 1.0),
                     "region": region.describe() if region else "open left half-plane"})
    rows.sort(key=lambda r: (np.inf if r["worst_spectral_abscissa"] is None or not np.isfinite(r["worst_spectral_abscissa"])
                             else r["worst_spectral_abscissa"]))
    for rank, r in enumerate(rows, 1):
        r["rank"] = rank
    return rows
