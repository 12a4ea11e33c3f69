"""Full-order H2 and H-infinity output feedback by LMI (issue 12): h2 / hinf with [sensors] and no observer.

References: python-control's ``hinfsyn`` (SLICOT sb10ad) and ``h2syn`` (SLICOT sb10hd) on the same
generalized plant, built here from the formulas of docs/designs.md; the optimal H-infinity level
from the two Riccati equations of Doyle, Glover, Khargonekar & Francis (Zhou, Doyle & Glover,
*Robust and Optimal Control*, 1996, Theorem 16.4), by bisection; SLICOT's ab13dd
(``control.norm``) for the closed-loop norms.
"""

import json
from dataclasses import replace

import control
import numpy as np
import pytest
from scipy.linalg import sqrtm

import locodesign as ld
from locodesign import Plant
from locodesign.cli import main
from locodesign.designs.lmi.certificate import hinf_norm
from locodesign.designs.lmi.output import NORM_RTOL, GeneralizedPlant
from locodesign.errors import ProblemError
from locodesign.model.sensors import Sensors
from locodesign.problem import H2Spec, HinfSpec

Q_RELATIVE = [[10.0, 0.0, -10.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-10.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
Q_FULL = [10.0, 1.0, 10.0, 1.0]   # with x1 measured the position is seen, and must be weighted (else a zero at s = 0)
R = 0.01
CASES = {   # the paper plant (M1 = 50, M2 = 25, k = 5, mu = 0.002, g = 9.8), process_noise 1
    "v1": (("v1",), (1e-4,), Q_RELATIVE),
    "v1+coupler_force1": (("v1", "coupler_force1"), (1e-4, 0.5), Q_RELATIVE),
    "x1+v1": (("x1", "v1"), (1e-4, 1e-4), Q_FULL),
}


def sensed(measured, noise, process_noise=1.0):
    return replace(Plant.paper(), sensors=Sensors(measured, noise, process_noise))


def case(name):
    measured, noise, Q = CASES[name]
    return sensed(measured, noise), Q


def state_weight(plant, Q):
    """Q in the coordinates the sensors see: ``T+' Q T+`` in z = T x when no sensor sees a position."""
    Tp = np.linalg.pinv(coordinates(plant))
    return Tp.T @ (np.diag(Q) if np.ndim(Q) == 1 else np.asarray(Q)) @ Tp


def coordinates(plant):
    C_y = plant.sensor_matrix(plant.sensors.measured)
    sees = np.abs(C_y[:, 0::2].sum(axis=1)).max() > 0     # a position row that does not cancel
    return np.eye(4) if sees else np.asarray(plant.relative_coordinates)


def generalized_plant(plant, Q):
    """``(A, B1, B2, C1, D12, C2, D21)`` from the formulas, in z = T x when no sensor sees a position."""
    s = plant.sensors
    T = coordinates(plant)
    Tp = np.linalg.pinv(T)
    A, B2, C2, E = T @ plant.A @ Tp, T @ plant.B, plant.sensor_matrix(s.measured) @ Tp, T @ plant.force_input
    n, p = len(A), len(s.measured)
    B1 = np.hstack([E * np.sqrt(s.process_noise), np.zeros((n, p))])
    D21 = np.hstack([np.zeros((p, 2)), np.diag(np.sqrt(s.sensor_noise))])
    C1 = np.vstack([np.real(sqrtm(state_weight(plant, Q))), np.zeros((1, n))])
    D12 = np.vstack([np.zeros((n, 1)), [[np.sqrt(R)]]])
    return A, B1, B2, C1, D12, C2, D21


def partitioned(A, B1, B2, C1, D12, C2, D21):
    """The plant for hinfsyn / h2syn: inputs [w, u], outputs [z, y]."""
    nz, nw, p, m = C1.shape[0], B1.shape[1], C2.shape[0], B2.shape[1]
    D = np.block([[np.zeros((nz, nw)), D12], [D21, np.zeros((p, m))]])
    return control.ss(A, np.hstack([B1, B2]), np.vstack([C1, C2]), D)


def closed_loop(gp, K):
    """The loop of ``gp`` and a controller ``K`` (u = K y, positive feedback, as hinfsyn's) from w to z."""
    A, B1, B2, C1, D12, C2, D21 = gp
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (K.A, K.B, K.C, K.D))
    A_cl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
    B_cl = np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21])
    C_cl = np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck])
    return control.ss(A_cl, B_cl, C_cl, D12 @ Dk @ D21)


def riccati_gamma_opt(A, B1, B2, C1, D12, C2, D21):
    """The least gamma of Zhou, Doyle & Glover Thm 16.4 (X, Y >= 0 stabilising, rho(XY) < gamma^2), by
    bisection; the plant normalised to D12'D12 = I, D21 D21' = I (here D12'C1 = 0 and B1 D21' = 0)."""
    B2 = B2 @ np.linalg.inv(np.real(sqrtm(D12.T @ D12)))
    C2 = np.linalg.inv(np.real(sqrtm(D21 @ D21.T))) @ C2

    def ric(H):
        n = len(H) // 2
        w, V = np.linalg.eig(H)
        if np.abs(w.real).min() < 1e-9:
            return None
        U = V[:, np.argsort(w.real)[:n]]
        X = np.real(U[n:] @ np.linalg.inv(U[:n]))
        return 0.5 * (X + X.T)

    def feasible(g):
        X = ric(np.block([[A, B1 @ B1.T / g**2 - B2 @ B2.T], [-C1.T @ C1, -A.T]]))
        Y = ric(np.block([[A.T, C1.T @ C1 / g**2 - C2.T @ C2], [-B1 @ B1.T, -A]]))
        if X is None or Y is None or min(np.linalg.eigvalsh(X).min(), np.linalg.eigvalsh(Y).min()) < -1e-10:
            return False
        return bool(np.abs(np.linalg.eigvals(X @ Y)).max() < g**2)

    lo, hi = 1e-2, 1e2
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return hi


@pytest.fixture(scope="module")
def designs():
    out = {}
    for name in CASES:
        plant, Q = case(name)
        out[name, "hinf"] = ld.run_design(plant, HinfSpec(name="hinf", method="hinf", Q=Q, R=R))
        out[name, "h2"] = ld.run_design(plant, H2Spec(name="h2", method="h2", Q=Q, R=R))
    return out


def test_the_generalized_plant_is_the_documented_one():
    for name in CASES:
        plant, Q = case(name)
        gp = GeneralizedPlant.from_plant(plant, state_weight(plant, Q), np.array([[R]]))
        for ours, theirs in zip((gp.A, gp.B1, gp.B2, gp.C1, gp.D12, gp.C2, gp.D21), generalized_plant(plant, Q)):
            np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ["v1+coupler_force1", "x1+v1"])
def test_hinf_gamma_within_1_percent_of_hinfsyn(designs, name):
    d = designs[name, "hinf"]
    assert d.ok and d.certificate.passed
    gp = generalized_plant(*case(name))
    _, _, gam, _ = control.hinfsyn(partitioned(*gp), gp[5].shape[0], 1)
    # The design sits at 1.005 x its infimum (as hinfsyn's suboptimal mode); the issue asks for 1 %.
    assert abs(d.details["hinf_bound"] / gam - 1) <= 0.01
    # Both are exact characterisations of the same infimum; 1e-4 leaves room for Clarabel's 1e-8 gap.
    assert abs(d.details["hinf_infimum"] / gam - 1) <= 1e-4


@pytest.mark.parametrize("name", list(CASES))
def test_hinf_infimum_is_the_riccati_optimum(designs, name):
    d = designs[name, "hinf"]
    gamma_opt = riccati_gamma_opt(*generalized_plant(*case(name)))
    assert abs(d.details["hinf_infimum"] / gamma_opt - 1) <= 1e-4
    assert abs(d.details["hinf_bound"] / gamma_opt - 1) <= 0.01


def test_hinf_on_v1_alone_no_worse_than_hinfsyn_achieves(designs):
    # With v1 alone hinfsyn (python-control 0.10.2, sb10ad) reports gamma 0.634, below the Riccati optimum
    # 0.834 of the test above (its Y-Riccati condition estimate is 3e-14), and its own controller's loop has
    # an H-infinity norm of 1.08: what it achieves is the reference here, not what it reports.
    gp = generalized_plant(*case("v1"))
    K, _, _, _ = control.hinfsyn(partitioned(*gp), 1, 1)
    achieved = control.norm(closed_loop(gp, K), "inf")
    assert designs["v1", "hinf"].details["hinf_bound"] <= 1.01 * achieved


@pytest.mark.parametrize("name", list(CASES))
def test_h2_cost_within_1_percent_of_h2syn(designs, name):
    d = designs[name, "h2"]
    assert d.ok and d.certificate.passed
    gp = generalized_plant(*case(name))
    K = control.h2syn(partitioned(*gp), gp[5].shape[0], 1)
    reference = control.norm(closed_loop(gp, K), 2) ** 2      # SLICOT ab13bd on h2syn's loop
    assert abs(d.details["h2_cost"] / reference - 1) <= 0.01
    assert d.details["h2_cost"] <= d.details["h2_bound"] * (1 + 1e-6)


@pytest.mark.parametrize("name", list(CASES))
def test_closed_loop_is_stable_and_its_norm_within_gamma(designs, name):
    d = designs[name, "hinf"]
    of = d.output_feedback
    assert of.kind == "full-order" and of.order == (3 if name != "x1+v1" else 4) and d.K is None
    assert d.details["measured"] == list(CASES[name][0])
    # The loop on the plant (LinearController.closed_loop): stable but for the rigid-body mode the sensors
    # cannot see, which stays at 0.
    poles = np.linalg.eigvals(d.closed_loop_A())
    rigid = np.abs(poles) < 1e-9
    assert rigid.sum() == (0 if name == "x1+v1" else 1)
    assert poles[~rigid].real.max() < 0
    # The loop of the generalized plant (in z when position-blind) and the controller, from w to z.
    T_zw = closed_loop(generalized_plant(*case(name)), control.ss(of.A, of.B, of.C, of.D))
    assert np.linalg.eigvals(T_zw.A).real.max() < 0
    assert control.norm(T_zw, "inf") <= d.details["hinf_bound"] * (1 + NORM_RTOL)
    assert abs(control.norm(T_zw, "inf") / d.details["hinf_norm"] - 1) <= NORM_RTOL


def test_hinf_norm_matches_slicot_on_random_systems():
    # To the certificate's tolerance NORM_RTOL = 1e-6: SLICOT's ab13dd (control.norm) sits up to ~3e-7
    # below the peak on these systems, where a brute-force refine of sigma agrees with hinf_norm to 1e-10.
    rng = np.random.default_rng(3)
    for _ in range(20):
        sys = control.rss(int(rng.integers(2, 8)), int(rng.integers(1, 4)), int(rng.integers(1, 4)))
        assert abs(hinf_norm(sys.A, sys.B, sys.C) / control.norm(control.ss(sys.A, sys.B, sys.C, 0), "inf") - 1) \
            <= NORM_RTOL


def test_a_decay_rate_holds_on_the_closed_loop():
    plant, Q = case("v1+coupler_force1")
    d = ld.run_design(plant, HinfSpec(name="h", method="hinf", Q=Q, R=R, alpha=0.1))
    assert d.ok and d.certificate.passed
    poles = np.linalg.eigvals(d.closed_loop_A())
    assert poles[np.abs(poles) > 1e-9].real.max() <= -0.1 + 1e-9
    # A region costs performance: the bound is above the unconstrained optimum (0.6241, the tests above).
    assert d.details["hinf_infimum"] > 0.6241


@pytest.mark.parametrize("keys, key", [
    ({"Q": Q_FULL}, "Q"),                       # weights the position, which v1 and coupler_force1 cannot see
    ({"Q": Q_RELATIVE, "robust": True}, "robust"),
    ({"Q": Q_RELATIVE, "disturbance": "car"}, "disturbance"),
])
def test_what_output_feedback_cannot_do_is_refused(keys, key):
    plant, _ = case("v1+coupler_force1")
    for spec, method in ((HinfSpec, "hinf"), (H2Spec, "h2")):
        with pytest.raises(ProblemError) as e:
            ld.run_design(plant, spec(name="x", method=method, R=R, **keys))
        assert e.value.key == key


@pytest.mark.parametrize("plant, Q, key", [
    # A position sensor sees the rigid-body mode: a Q that does not weight it leaves a zero at s = 0.
    (sensed(("x1", "v1"), (1e-4, 1e-4)), Q_RELATIVE, "Q"),
    # One unit measuring its speed: its position is undetectable (and there is no deflection to work in).
    (replace(Plant((50.0,), ()), sensors=Sensors(("v1",), (1e-4,), 1.0)), [0.0, 1.0], "sensors.measured"),
])
def test_no_optimum_or_no_stabilising_controller_is_refused(plant, Q, key):
    with pytest.raises(ProblemError, match="s = 0 ") as e:
        ld.run_design(plant, HinfSpec(name="x", method="hinf", Q=Q, R=R))
    assert e.value.key == key


PROBLEM = """
[plant]
M1 = 50.0
M2 = 25.0
k = 5.0
mu = 0.002
g = 9.8

[uncertainty]
mu = [0.001, 0.01]
k = [2.5, 10.0]

[sensors]
measured = ["v1", "coupler_force1"]
sensor_noise = [1e-4, 0.5]
process_noise = 1.0

[[design]]
name = "hinf-output"
method = "hinf"
R = 0.01
"""
DEFLECTIONS_AND_VELOCITIES = "Q = [[10.0, 0.0, -10.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-10.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 1.0]]\n"


def test_problem_file_runs_through_eig(tmp_path, capsys):
    path = tmp_path / "output.toml"
    path.write_text(PROBLEM + DEFLECTIONS_AND_VELOCITIES)
    assert main(["eig", str(path), "--json"]) == 0
    design = json.loads(capsys.readouterr().out)["designs"][0]
    assert design["status"] == "ok" and design["K"] is None and design["certificate"]["passed"]


@pytest.mark.parametrize("keys, key", [
    ("Q = [10.0, 1.0, 10.0, 1.0]\n", "design[0].Q"),
    (DEFLECTIONS_AND_VELOCITIES + "robust = true\n", "design[0].robust"),
])
def test_problem_file_refusals_exit_2_naming_the_key(tmp_path, capsys, keys, key):
    path = tmp_path / "bad.toml"
    path.write_text(PROBLEM + keys)
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and key in err
