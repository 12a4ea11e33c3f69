"""place, robust-place and LQR three ways (issue 3)."""

import numpy as np
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import locodesign as ld
from locodesign import Plant
from locodesign.designs._riccati_check import riccati_certificate
from locodesign.designs.lqr import lqr
from locodesign.designs.pole import place
from locodesign.designs.robust_place import closed_loop_poly_map
from locodesign.problem import LqrSpec, PlaceSpec

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

Q_PAPER, R_PAPER = [10.0, 1.0, 10.0, 1.0], 0.01


def lqr_gain(plant, solver, Q=Q_PAPER, R=R_PAPER):
    d = lqr(plant, LqrSpec(name="l", method="lqr", Q=Q, R=R, solver=solver))
    assert d.status == "ok", d.message
    return d


def test_three_lqr_solvers_agree_on_the_paper_plant():
    p = Plant.paper()
    K = {s: lqr_gain(p, s).K for s in ("riccati", "cvxpy", "casadi")}
    for s in ("cvxpy", "casadi"):
        assert np.abs(K[s] - K["riccati"]).max() / np.abs(K["riccati"]).max() < 1e-6


def test_riccati_gain_matches_python_control():
    import control

    p = Plant.paper()
    K_ref, _, _ = control.lqr(p.A, p.B, np.diag(Q_PAPER), R_PAPER)
    assert np.allclose(lqr_gain(p, "riccati").K, K_ref, rtol=1e-9)


@given(M1=st.floats(10, 1e4), ratio=st.floats(0.05, 20), wc=st.floats(0.05, 5.0), mu=st.floats(5e-4, 0.05),
       r=st.floats(0.1, 10))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_three_lqr_solvers_agree_on_random_plants(M1, ratio, wc, mu, r):
    # Engine 10 kg - 10 t, car 1/20 to 20 times the engine, coupler frequency
    # sqrt(k (1/M1 + 1/M2)) from 0.05 to 5 rad/s (so k spans 1e-2 .. 1e5 N/m); weights
    # normalised by the engine mass (R in (N / M1)^-2) so that every plant is a sane LQR
    # problem.  Outside that (a 10 t train on a 0.5 N/m coupler, cond(P) ~ 1e7) Clarabel
    # cannot reach 1e-6 and the cvxpy design reports "failed" from its numpy check.
    M2 = M1 * ratio
    k = wc**2 / (1 / M1 + 1 / M2)
    p = Plant((M1, M2), (k,), mu)
    R = r / M1**2
    K = {s: lqr_gain(p, s, Q=[1.0, 1.0, 1.0, 1.0], R=R).K for s in ("riccati", "cvxpy", "casadi")}
    for s in ("cvxpy", "casadi"):
        assert np.abs(K[s] - K["riccati"]).max() / np.abs(K["riccati"]).max() < 1e-6


def test_certificates_are_rechecked_in_numpy():
    p = Plant.paper()
    for s in ("riccati", "cvxpy", "casadi"):
        cert = lqr_gain(p, s).certificate
        assert cert.passed and cert.checks["riccati_residual"] < 1e-6 and cert.checks["gain_residual"] < 1e-6
    # The same check refuses a gain that is not optimal.
    bad = riccati_certificate(p.A, p.B, np.diag(Q_PAPER), np.array([[R_PAPER]]), lqr_gain(p, "riccati").K * 1.01)
    assert not bad.passed and bad.checks["gain_residual"] > 1e-3


def test_output_weighted_lqr_is_lqr_with_C_weights():
    p = Plant.paper()
    d = lqr(p, LqrSpec(name="o", method="lqr", Q=[0.1, 0.0, 0.1, 0.0], R=0.01,
                       output_weights={"v1": 10.0, "coupler_deflection": 100.0}))
    Cd = p.output_matrix("coupler_deflection")
    Q = np.diag([0.1, 0.0, 0.1, 0.0]) + 10.0 * p.C.T @ p.C + 100.0 * Cd.T @ Cd
    import control

    K_ref, _, _ = control.lqr(p.A, p.B, Q, 0.01)
    assert np.allclose(d.K, K_ref, rtol=1e-9)


POLES = ["-0.35+0.357j", "-0.35-0.357j", "-0.5+0.51j", "-0.5-0.51j"]


def test_place_achieves_the_requested_poles():
    d = place(Plant.paper(), PlaceSpec(name="p", method="place", poles=POLES))
    requested = np.array([complex(s.replace("j", "j")) for s in POLES])
    achieved = np.linalg.eigvals(Plant.paper().A - Plant.paper().B @ d.K)
    for r in requested:
        assert np.min(np.abs(achieved - r)) / abs(r) < 1e-8
    assert d.certificate.passed


def test_place_on_a_train_with_two_powered_units_reports_conditioning():
    t = Plant.train(3, powered=(0, 2))
    poles = [-0.3, -0.4, -0.5, -0.6, -0.3, -0.7]   # -0.3 twice: allowed with rank(B) = 2
    d = place(t, PlaceSpec(name="p", method="place", poles=poles))
    achieved = np.sort(np.linalg.eigvals(t.A - t.B @ d.K).real)
    assert np.allclose(achieved, np.sort(poles), rtol=1e-8)
    assert 1 <= d.details["eigenvector_condition"] < 1e6


@pytest.mark.parametrize("poles, msg", [([-1, -2, -3], "expected 4"), (["-1+1j", "-1+1j", -2, -3], "no conjugate"),
                                       ([-1, -1, -2, -3], "at most rank(B) = 1")])
def test_bad_pole_lists_are_refused(poles, msg):
    with pytest.raises(ld.ProblemError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        place(Plant.paper(), PlaceSpec(name="p", method="place", poles=poles))


def test_faddeev_leverrier_polynomial_is_affine_in_K():
    rng = np.random.default_rng(3)
    p = Plant.paper()
    c0, G = closed_loop_poly_map(np.asarray(p.A), np.asarray(p.B))
    for _ in range(5):
        K = rng.normal(size=(1, 4)) * 50
        assert np.allclose(c0 + G @ K[0], np.poly(p.A - p.B @ K), rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def robust_design():
    problem = ld.load_problem(PROBLEMS / "designs.toml")
    return ld.run_design(problem.plant, problem.design_spec("robust-place"), problem.box), problem


def test_robust_place_worst_case_confirmed_by_an_independent_sample(robust_design):
    d, problem = robust_design
    assert d.status == "ok" and d.certificate.passed
    # Independent: 200 x 200 grid of the box (not the 41 x 41 + random of the certificate).
    mus, ks = problem.box.grid(200, 200)
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    eig = np.linalg.eigvals(problem.plant.A_at(M.ravel(), Kk.ravel()) - (problem.plant.B @ d.K)[None])
    worst = eig.real.max()
    assert worst == pytest.approx(d.details["worst_case"]["value"], abs=1e-6)
    assert worst <= d.details["optimised_worst_spectral_abscissa"] + 1e-6
    assert np.linalg.norm(d.K) <= 200.0 * (1 + 1e-6)


def test_robust_place_beats_place_on_the_worst_case(robust_design):
    d, problem = robust_design
    dp = place(problem.plant, PlaceSpec(name="p", method="place", poles=POLES))
    pts = problem.box.dense_points(41)
    worst = lambda K: np.linalg.eigvals(problem.plant.A_at(pts[:, 0], pts[:, 1]) - (problem.plant.B @ K)[None]).real.max()
    assert worst(d.K) < worst(dp.K)


def test_infeasible_robust_place_is_a_status_not_a_crash():
    problem = ld.load_problem(PROBLEMS / "infeasible.toml")
    d = ld.run_design(problem.plant, problem.design_spec("fast-and-gentle"), problem.box)
    assert d.status == "infeasible" and d.K is None and "IPOPT" in d.message


@pytest.mark.parametrize("text, key", [
    ('method = "lqr"\nR = [[1.0, 2.0], [3.0, 4.0]]\n', "design[0].R"),
    ('method = "lqr"\nQ = [[1.0, 0.0], [0.0, 1.0]]\n', "design[0].Q"),
    ('method = "lqr"\nQ = [1.0, -1.0, 1.0, 1.0]\n', "design[0].Q"),
    ('method = "robust-place"\nalpha = 3.0\nmax_frequency = 2.0\nmax_gain = 10.0\n', "design[0]"),
    ('method = "lmi-region"\nmin_damping = 1.5\n', "design[0].min_damping"),
])
def test_bad_design_specs_exit_2_naming_the_key(text, key, tmp_path, capsys):
    from locodesign.cli import main

    path = tmp_path / "bad.toml"
    path.write_text('[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n[[design]]\nname = "d"\n' + text)
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and key in err and len(err.splitlines()) == 1


def test_slicot_lyapunov_matches_scipy():
    from scipy.linalg import solve_continuous_lyapunov

    from locodesign.analysis.riccati import lyapunov

    rng = np.random.default_rng(0)
    A = rng.normal(size=(8, 8)) - 4 * np.eye(8)
    Q = rng.normal(size=(8, 8))
    Q = Q @ Q.T
    X = lyapunov(A, Q)
    assert np.allclose(A.T @ X + X @ A + Q, 0, atol=1e-10)
    assert np.allclose(X, solve_continuous_lyapunov(A.T, -Q), rtol=1e-10)


def test_the_riccati_certificate_proves_stability_without_eigenvalues_and_still_catches_an_unstable_gain():
    """Lyapunov: P(K) > 0 and Q + K'RK > |E| I prove A - BK Hurwitz (no eigenvalues needed); a
    singular Q cannot give that proof and falls back to the eigenvalues; a destabilising gain
    fails.  Reference: python-control's lqr gain and numpy's eigenvalues."""
    import control

    p = Plant.paper()
    Q, R = np.diag(Q_PAPER), np.array([[R_PAPER]])
    K, _, _ = control.lqr(p.A, p.B, Q, R)
    good = riccati_certificate(p.A, p.B, Q, R, K)
    assert good.passed and "lyapunov_residual" in good.checks and "spectral_abscissa" not in good.checks
    Qs = np.diag([1.0, 0.0, 1.0, 0.0])                     # singular: the proof needs Q + K'RK > 0
    Ks, _, _ = control.lqr(p.A, p.B, Qs, R)
    singular = riccati_certificate(p.A, p.B, Qs, R, Ks)
    assert singular.passed
    assert singular.checks["spectral_abscissa"] == pytest.approx(np.linalg.eigvals(p.A - p.B @ Ks).real.max(), rel=1e-9)
    unstable = riccati_certificate(p.A, p.B, Q, R, -K)
    assert not unstable.passed and unstable.checks["spectral_abscissa"] > 0
