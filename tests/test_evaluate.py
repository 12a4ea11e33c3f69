"""The common evaluator: responses and metrics checked against closed forms and
independent solvers (scipy's ODE integrator, Lyapunov equations, python-control)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

from locodesign import Design, Plant, evaluate
from locodesign.analysis.riccati import riccati_gain
from locodesign.analysis.frequency import frequency_response, loop_margins
from locodesign.analysis.modal import rigid_tolerance
from locodesign.analysis.simulate import final_value, settling_time


@pytest.fixture
def lqr_design():
    p = Plant.paper()
    K, _ = riccati_gain(p.A, p.B, np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]]))
    return Design(name="lqr", method="lqr", plant=p, status="ok", K=K)


def dense_impulse(A, b, T):
    sol = solve_ivp(lambda t, x: A @ x, (0, T), b, rtol=1e-11, atol=1e-14, dense_output=True,
                    t_eval=np.linspace(0, T, 200_001))
    return sol.t, sol.y.T


def test_settling_time_of_an_exponential_is_ln_50():
    t = np.linspace(0, 10, 100_001)
    assert settling_time(t, np.exp(-t), 0.0, 0.02) == pytest.approx(np.log(50), abs=1e-8)


def test_impulse_response_and_metrics_match_an_ode_solver(lqr_design):
    ev = evaluate(lqr_design, t_final=60.0)
    A = lqr_design.closed_loop_A()
    p = lqr_design.plant
    t, X = dense_impulse(A, p.B[:, 0], ev.metrics["metric_horizon_s"])
    r = ev.responses["impulse"]
    X_at = np.array([np.interp(r.t, t, X[:, i]) for i in range(4)]).T
    assert np.allclose(r.x, X_at, rtol=0, atol=1e-9)
    deflection = X[:, 0] - X[:, 2]
    assert ev.metrics["peak_deflection"] == pytest.approx(np.abs(deflection).max(), rel=1e-6)
    assert ev.metrics["settling_time_v1"] == pytest.approx(settling_time(t, X[:, 1], 0.0), abs=2e-3)
    assert ev.metrics["settling_time_deflection"] == pytest.approx(settling_time(t, deflection, 0.0), abs=2e-3)


def test_control_energy_equals_the_gramian_closed_form(lqr_design):
    # int F^2 dt = b' X b with Acl' X + X Acl + K'K = 0 (closed form, Hurwitz Acl).
    p, K = lqr_design.plant, lqr_design.K
    A = lqr_design.closed_loop_A()
    X = solve_continuous_lyapunov(A.T, -K.T @ K)
    b = p.B[:, 0]
    assert evaluate(lqr_design).metrics["control_energy"] == pytest.approx(b @ X @ b, rel=1e-9)


def test_output_feedback_peak_force_is_gain_over_M1():
    # The impulse sets v1(0+) = 1/M1, so F(0+) = -g/M1 is the peak (the response only decays).
    p = Plant.paper()
    d = Design(name="pg", method="output-feedback", plant=p, status="ok", K=30.5 * p.C)
    assert evaluate(d).metrics["peak_force"] == pytest.approx(30.5 / 50.0, rel=1e-12)


def test_rigid_body_final_value_is_momentum_over_total_mass():
    # Without friction an impulse of 1 N s leaves the train rolling at 1/(M1 + M2).
    p = Plant((50.0, 25.0), (5.0,), 0.0, 9.8)
    v_final = final_value(np.asarray(p.A), p.B[:, 0], p.C, rigid_tolerance(p.A))
    assert v_final[0] == pytest.approx(1 / 75.0, rel=1e-12)
    ev = evaluate(Design(name="ol", method="open-loop", plant=p, status="ok", K=None))
    assert ev.modal.rigid_body_modes == 2
    # No external force after the impulse: momentum M1 v1 + M2 v2 stays 1 N s exactly.
    x = ev.responses["impulse"].x
    assert np.allclose(50.0 * x[:, 1] + 25.0 * x[:, 3], 1.0, rtol=1e-10)


def test_open_loop_paper_settles_on_its_slowest_mode():
    ev = evaluate(Design(name="ol", method="open-loop", plant=Plant.paper(), status="ok", K=None))
    assert ev.metrics["spectral_abscissa"] == pytest.approx(-0.0098, rel=1e-9)
    assert ev.metrics["rigid_body_modes"] == 1
    assert 300 < ev.metrics["settling_time_deflection"] < 400  # 2 % of a 0.0098 1/s decay: ~ln(50)/0.0098


def test_unstable_design_never_settles():
    p = Plant.paper()
    ev = evaluate(Design(name="bad", method="place", plant=p, status="ok", K=np.array([[0.0, -5.0, 0.0, 0.0]])))
    assert ev.metrics["spectral_abscissa"] > 0 and ev.metrics["settling_time_v1"] == np.inf


def test_bode_matches_python_control(lqr_design):
    import control

    ev = evaluate(lqr_design)
    sys = control.ss(lqr_design.closed_loop_A(), lqr_design.plant.B, lqr_design.plant.C, 0)
    resp = control.frequency_response(sys, ev.frequency.omega)
    assert np.allclose(ev.frequency.to_v1, resp.complex.ravel(), rtol=1e-10)


@pytest.mark.parametrize("K", [[[0, 30.5, 0, 0]], [[0, 30.0, 0, -60.0]], [[2.0, 20.0, -6.0, 0.0]]])
def test_margins_match_python_control(K):
    import control

    p = Plant.paper()
    K = np.array(K, dtype=float)
    gm, pm, *_ = control.stability_margins(control.ss(p.A, p.B, K, 0))
    m = loop_margins(p.A, p.B, K)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-8)
    assert m.gain_margin == pytest.approx(gm, rel=1e-8) if np.isfinite(gm) else m.gain_margin == np.inf


def test_frequency_response_is_the_transfer_function():
    # F -> v1 of the paper plant at s = j w: s X1(s)/F(s) from the two equations of motion.
    p = Plant.paper()
    w = np.array([0.1, 0.5, 2.0])
    s = 1j * w
    M1, M2, k, c = 50.0, 25.0, 5.0, 0.0196
    d1 = M1 * s**2 + M1 * c * s + k
    d2 = M2 * s**2 + M2 * c * s + k
    x1 = d2 / (d1 * d2 - k**2)
    assert np.allclose(frequency_response(p.A, p.B, p.C, w)[:, 0, 0], s * x1, rtol=1e-12)
