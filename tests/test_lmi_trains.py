"""LMI designs on trains of 5, 10 and 20 units (issue 13): the robust region design over the
(mu, k) box, H2 and H-infinity, checked independently of the solver in numpy and scipy."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import locodesign as ld
from locodesign.designs.lmi import (LmiProblem, closed_loop_hinf_norm, disturbance_matrix, h2, hinf, lmi_region,
                                    solve_lmi)
from locodesign.model.region import Region
from locodesign.problem import H2Spec, HinfSpec, LmiRegionSpec

# Couplers +-10 % around 5 N/m and the paper's friction range.  A common Lyapunov matrix over
# k2 / k1 = 4 (the paper's box) needs a damping ratio of about (k2 - k1) / (4 k1) = 0.75 on every
# chain mode (one oscillator: V = k0 x^2 + 2 e x v + v^2), which one engine cannot give 20 cars.
BOX = ld.Box.from_bounds((0.001, 0.01), (4.5, 5.5))
ALPHA, MIN_DAMPING = 0.003, 0.05
TOL = 1e-9   # 1/s, roundoff of the computed poles


def train(n_units, powered="head"):
    """A heterogeneous train: a 100 kg engine, cars of 25, 60 and 40 kg in turn, couplers of
    5 N/m with 1 N s/m of draft-gear damping; powered at the head, or at both ends."""
    masses = [100.0] + [(25.0, 60.0, 40.0)[i % 3] for i in range(n_units - 1)]
    return ld.Plant(tuple(masses), (5.0,), 0.002, 9.8, (1.0,), (0,) if powered == "head" else (0, n_units - 1))


def region_spec(**keys):
    return LmiRegionSpec(name="r", method="lmi-region", robust=True, alpha=ALPHA, min_damping=MIN_DAMPING, **keys)


def assert_poles_in_region(plant, K, points, alpha, min_damping):
    """Independently of Region.margin: Re s <= -alpha and |Im s| cos(theta) <= -Re s sin(theta)."""
    A = plant.A_at(points[:, 0], points[:, 1]) - (plant.B @ K)[None]
    s = np.linalg.eigvals(A)
    theta = np.arccos(min_damping)
    assert s.real.max() <= -alpha + TOL
    assert (np.abs(s.imag) * np.cos(theta) + s.real * np.sin(theta)).max() <= TOL


def check_robust_region(n_units, powered, solver_status=("optimal",)):
    plant = train(n_units, powered)
    d = lmi_region(plant, region_spec(), BOX)
    assert d.status == "ok", d.message
    assert d.solver.status in solver_status
    assert d.certificate.passed
    points = np.vstack([BOX.vertices(), BOX.sample(200, seed=5)])
    assert_poles_in_region(plant, d.K, points, ALPHA, MIN_DAMPING)
    return d


@pytest.mark.parametrize("n_units, powered", [(5, "head"), (5, "both"), (10, "both")])
def test_robust_region_on_trains(n_units, powered):
    d = check_robust_region(n_units, powered)
    assert d.solver.name.startswith("IPM")     # 10 states and more: the Schur-complement IPM


@pytest.mark.slow
def test_robust_region_on_ten_units_one_engine():
    check_robust_region(10, "head")


@pytest.mark.parametrize("n_units", [5, 10, pytest.param(20, marks=pytest.mark.slow)])
def test_robust_region_of_the_bench_trains_is_optimal(n_units):
    # The trains of bench/lmi_trains.py (engines at both ends).  "optimal" is the IPM's "Solved":
    # relative gap, primal and dual residual all within tol.  At 20 units (40 states) the dual
    # residual used to stall at 3e-8 and the gap at 2e-6 ("optimal_inaccurate"), until the
    # directions were refined by GCR and the residual kept in the neighbourhood of mu (ipm.py).
    d = check_robust_region(n_units, "both")
    assert d.solver.name.startswith("IPM")
    assert d.solver.status == "optimal" and d.certificate.passed


def test_ipm_and_clarabel_reach_the_same_least_gain():
    plant = train(5, "both")
    v = BOX.vertices()
    region = Region(alpha=ALPHA, min_damping=MIN_DAMPING)
    problem = LmiProblem(plant.A_at(v[:, 0], v[:, 1]), np.asarray(plant.B), region)
    a = solve_lmi(replace(problem, backend="ipm"))
    b = solve_lmi(replace(problem, backend="clarabel"))
    assert a.status == b.status == "ok"
    # Both stop at gap 1e-8 on t ~ 1e-3 (the bound is sqrt(t)): measured 1.1e-4 apart, Clarabel above.
    assert a.cost == pytest.approx(b.cost, rel=1e-3)
    np.testing.assert_allclose(a.K, b.K, rtol=1e-3, atol=1e-3 * np.abs(b.K).max())


def test_positions_in_millimetres_give_a_gain_per_millimetre():
    # x_mm = 1000 x: A' = D^-1 A D, B' = D^-1 B with D = diag(1e-3 on positions, 1); K' = K D is the
    # gain in N/mm.  Unscaled, a factor 1000 between the states; balanced, the same problem.
    plant = train(5)
    v = BOX.vertices()
    Av = plant.A_at(v[:, 0], v[:, 1])
    D = np.where(np.arange(plant.n_states) % 2 == 0, 1e-3, 1.0)
    region = Region(alpha=ALPHA, min_damping=MIN_DAMPING)
    base = solve_lmi(LmiProblem(Av, np.asarray(plant.B), region, "none"))
    Av_mm = Av * D[None, None, :] / D[None, :, None]
    mm = solve_lmi(LmiProblem(Av_mm, np.asarray(plant.B) / D[:, None], region, "none"))
    assert base.status == mm.status == "ok"
    assert_poles_in_region(plant, base.K, v, ALPHA, MIN_DAMPING)
    assert_poles_in_region(plant, mm.K / D[None, :], v, ALPHA, MIN_DAMPING)


def test_state_scaling_is_exact_and_balances_the_chain():
    from locodesign.designs.lmi.solve import state_scaling

    plant = ld.Plant(tuple([1e5] * 5), (1e7,), 0.002)   # a real train: omega ~ sqrt(k / M) = 10 1/s
    T = state_scaling(plant.A[None])
    assert np.all(np.log2(T) == np.round(np.log2(T)))            # powers of 2: T^-1 A T exact
    ratio = T[0::2] / T[1::2]                                     # position / velocity scale
    assert np.all((ratio > 1 / 40) & (ratio < 1 / 2.5))           # ~ 1/omega, within the power-of-2 grid


def test_an_infeasible_region_is_a_status_not_a_failed_check():
    # One engine, the paper's 4:1 coupler range and damping 0.5: no common Lyapunov matrix.
    plant = train(5)
    spec = LmiRegionSpec(name="r", method="lmi-region", robust=True, alpha=0.05, min_damping=0.5)
    d = lmi_region(plant, spec, ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0)))
    assert d.status == "infeasible" and d.K is None and d.certificate is None
    assert d.details["infeasibility"] > 0 and "infeasible" in d.message


def test_the_uniform_trains_of_docs_performance_are_reported_infeasible():
    # Formerly "Clarabel numerical error" (docs/performance.md): one engine, Re s <= -0.005 over the
    # paper's box.  Only certificates with cond Q ~ 1e9 and gains ~ 1e7 exist; the status says so.
    plant = ld.Plant.train(5)
    spec = LmiRegionSpec(name="r", method="lmi-region", robust=True, alpha=0.005)
    d = lmi_region(plant, spec, ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0)))
    assert d.status == "infeasible" and d.details["infeasibility"] > 0


def lqr_reference(plant, R):
    Rm = R * np.eye(plant.n_inputs)
    P = solve_continuous_are(plant.A, plant.B, np.eye(plant.n_states), Rm)
    return np.linalg.solve(Rm, plant.B.T @ P), P


@pytest.mark.parametrize("n_units", [5, 10])
def test_h2_on_trains_is_the_riccati_gain_and_cost(n_units):
    # State-feedback H2 optimum = LQR: K = R^-1 B'P, ||T_zw||_2^2 = tr(B1' P B1) (Zhou, Doyle & Glover 14).
    plant = train(n_units, "both")
    d = h2(plant, H2Spec(name="h", method="h2", R=0.01))
    assert d.status == "ok" and d.certificate.passed
    K, P = lqr_reference(plant, 0.01)
    B1 = disturbance_matrix(plant, "track")
    np.testing.assert_allclose(d.K, K, rtol=0, atol=1e-5 * np.abs(K).max())
    assert d.details["h2_cost"] == pytest.approx(np.trace(B1.T @ P @ B1), rel=1e-6)


def hinf_optimum(plant, B1, R, lo, hi, steps=30):
    """The least gamma by bisection on the state-feedback H-infinity Riccati equation
    A'X + XA + X (B1 B1'/gamma^2 - B R^-1 B') X + I = 0 (Doyle, Glover, Khargonekar & Francis
    1989; scipy's ARE with the indefinite weight diag(R, -gamma^2 I)): gamma is achieved when X
    exists, X >= 0, and its central gain R^-1 B'X gives ||T_zw||_inf < gamma by SLICOT's ab13dd
    (python-control ``linfnorm``) -- near the optimum scipy still returns an X whose gain does not."""
    import control

    A, B, n, m = plant.A, plant.B, plant.n_states, plant.n_inputs
    C1 = np.vstack([np.eye(n), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.sqrt(R) * np.eye(m)])

    def achieved(gamma):
        weight = np.diag([R] * m + [-gamma**2] * B1.shape[1])
        try:
            X = solve_continuous_are(A, np.hstack([B, B1]), np.eye(n), weight)
        except (np.linalg.LinAlgError, ValueError):
            return False
        if np.linalg.eigvalsh(0.5 * (X + X.T)).min() < -1e-9:
            return False
        K = B.T @ X / R
        loop = control.ss(A - B @ K, B1, C1 - D12 @ K, np.zeros((n + m, B1.shape[1])))
        return bool(np.linalg.eigvals(A - B @ K).real.max() < 0 and control.linfnorm(loop)[0] < gamma)

    for _ in range(steps):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if achieved(mid) else (mid, hi)
    return hi


def test_hinf_on_a_train_matches_the_riccati_bisection():
    plant = train(5, "both")
    d = hinf(plant, HinfSpec(name="h", method="hinf", R=0.01))
    assert d.status == "ok" and d.certificate.passed
    B1 = disturbance_matrix(plant, "track")
    gamma = hinf_optimum(plant, B1, 0.01, 1e-3, 1e3)
    assert d.details["hinf_infimum"] == pytest.approx(gamma, rel=0.01)
    # The design sits at 1.005 x the infimum; its closed loop, on a plain dense grid, stays below that.
    norm = closed_loop_hinf_norm(plant, d.K, B1, np.eye(plant.n_states), np.array([[0.01]]) * np.eye(2))
    w = np.logspace(-4, 2, 20_000)
    from scipy.linalg import sqrtm

    n, m = plant.n_states, plant.n_inputs
    C1 = np.vstack([np.eye(n), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.real(sqrtm(0.01 * np.eye(m)))])
    Acl, Ccl = plant.A - plant.B @ d.K, C1 - D12 @ d.K
    G = Ccl @ np.linalg.solve(1j * w[:, None, None] * np.eye(n) - Acl, np.broadcast_to(B1, (len(w),) + B1.shape))
    grid = np.linalg.norm(G, ord=2, axis=(1, 2)).max()
    assert grid <= d.details["hinf_bound"] and grid == pytest.approx(norm, rel=1e-3)


@pytest.mark.slow
def test_robust_h2_and_hinf_on_ten_units():
    plant = train(10, "both")
    for design, spec in ((h2, H2Spec(name="h", method="h2", R=0.01, robust=True)),
                         (hinf, HinfSpec(name="h", method="hinf", R=0.01, robust=True))):
        d = design(plant, spec, BOX)
        assert d.status == "ok" and d.certificate.passed
        assert np.linalg.eigvals(plant.A_at(BOX.vertices()[:, 0], BOX.vertices()[:, 1])
                                 - (plant.B @ d.K)[None]).real.max() < 0


def test_robust_region_holds_for_the_empty_and_the_loaded_train():
    """[uncertainty] mass: the LMIs are imposed at the box's vertices for the nominal train and for
    the load scenarios (car 1 empty at 20 kg, loaded at 30 kg); checked here for each of those trains."""
    from locodesign.model.uncertainty import Box, LoadRange

    plant = train(3, "head")
    box = Box(BOX.mu, BOX.k, (LoadRange(1, 1, 20.0, 30.0),))
    d = lmi_region(plant, region_spec(), box)
    assert d.status == "ok" and d.certificate.passed, d.message
    assert d.details["load_scenarios"] == ["every load range empty", "every load range loaded"]
    points = np.vstack([BOX.vertices(), BOX.sample(200, seed=3)])
    for car in (20.0, 30.0):
        loaded = plant.with_parameters(masses=[plant.masses[0], car, plant.masses[2]])
        assert_poles_in_region(loaded, d.K, points, ALPHA, MIN_DAMPING)


def test_a_load_on_a_locomotive_is_refused_by_the_lmi_designs():
    from locodesign.errors import ProblemError
    from locodesign.model.uncertainty import Box, LoadRange

    box = Box(BOX.mu, BOX.k, (LoadRange(0, 1, 20.0, 30.0),))
    with pytest.raises(ProblemError, match="powered unit"):
        lmi_region(train(3, "head"), region_spec(), box)
