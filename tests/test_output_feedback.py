"""Output feedback (issue 12): sensors, observers, dynamic controllers in the evaluator and the sweep,
MPC from the sensors.  References: python-control's ``lqe`` / ``lqr`` (SLICOT), the separation
principle, Parseval's theorem, python-control's simulation of ``Design.closed_loop()``."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.designs.observers import kalman_gain
from locodesign.model.sensors import Coordinates, Sensors
from locodesign.problem import LqrSpec, MpcSpec, problem_from_dict

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
# LQR on deflection and velocities only: the train's position is nobody's business.
Q_RELATIVE = [[10.0, 0.0, -10.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-10.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


def paper_with(measured, noise, q=1.0):
    return replace(ld.Plant.paper(), sensors=Sensors(tuple(measured), tuple(noise), q))


@pytest.mark.parametrize("measured, noise", [(["v1", "coupler_force1"], [1e-4, 0.5]), (["x1", "v1"], [1e-4, 1e-4]),
                                             (["v1"], [1e-3])])
def test_kalman_gain_equals_python_control_lqe(measured, noise):
    import control

    plant = paper_with(measured, noise, q=2.0)
    coords = Coordinates.for_sensors(plant, plant.sensors)
    A, _, C, E = coords.model(plant, plant.sensors.C(plant))
    L, _ = kalman_gain(A, C, 2.0 * E @ E.T, np.diag(noise))
    L_ref, _, _ = control.lqe(A, E, C, 2.0 * np.eye(E.shape[1]), np.diag(noise))   # python-control (SLICOT)
    assert np.abs(L - L_ref).max() <= 1e-8 * np.abs(L_ref).max()
    assert coords.relative == ("x1" not in measured)


def test_lqg_poles_are_the_lqr_poles_and_the_kalman_poles():
    """Separation principle, each part from python-control: ``lqr`` in the coordinates the sensors see
    (the rigid-body mode stays at 0) and ``lqe`` on the same model."""
    import control

    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    spec = LqrSpec(name="lqg", method="lqr", Q=Q_RELATIVE, R=0.01, observer="kalman")
    d = ld.run_design(plant, spec)
    assert d.ok and d.certificate.passed and d.dynamic and d.measures == "v1, coupler_force1"
    coords = Coordinates.for_sensors(plant, plant.sensors)
    A, B, C, E = coords.model(plant, plant.sensors.C(plant))
    Qz = coords.T_pinv.T @ np.array(Q_RELATIVE) @ coords.T_pinv
    K, _, _ = control.lqr(A, B, Qz, 0.01 * np.eye(1))
    L, _, _ = control.lqe(A, E, C, np.eye(2), np.diag([1e-4, 0.5]))
    expected = np.concatenate([[0.0], np.linalg.eigvals(A - B @ K), np.linalg.eigvals(A - L @ C)])
    closed = np.linalg.eigvals(d.closed_loop_A())
    from locodesign.analysis.spectrum import match_poles

    matched = match_poles(expected, closed)
    assert np.abs(matched - expected).max() <= 1e-8 * np.abs(expected).max()
    assert np.abs(d.K - K @ coords.T).max() <= 1e-8 * np.abs(K).max()   # K = K_z T


def test_observer_poles_are_placed_and_the_table_marks_the_controller_modes():
    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    spec = LqrSpec.model_validate({"name": "o", "method": "lqr", "Q": Q_RELATIVE, "R": 0.01,
                                   "observer": {"poles": [-2.0, "-1.5+1j", "-1.5-1j"]}})
    d = ld.run_design(plant, spec)
    table = d.modal_table()
    controller = np.sort_complex(table.poles[np.array(table.origin) == "controller"])
    assert controller == pytest.approx(np.sort_complex([-2.0, -1.5 + 1j, -1.5 - 1j]), abs=1e-8)


def test_a_dynamic_controller_responds_as_python_control_simulates_it():
    import control

    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    d = ld.run_design(plant, LqrSpec(name="lqg", method="lqr", Q=Q_RELATIVE, R=0.01, observer="kalman"))
    ev = ld.evaluate(d, t_final=30.0, dt=0.01)
    r = ev.responses["impulse"]
    sys = d.closed_loop("v1")                               # force on the engine -> v1, states [x; xc]
    _, y = control.impulse_response(sys, T=r.t)
    assert np.abs(np.squeeze(y) / plant.masses[0] * plant.masses[0] - r.v1).max() <= 1e-8 * np.abs(r.v1).max()
    # The controller as a system: negative feedback of the plant's sensors closes the same loop.
    P = control.ss(plant.A, plant.B, plant.sensors.C(plant), 0)
    loop = control.feedback(P, -d.controller_system(), sign=-1)   # u = C_c(sI - A_c)^-1 B_c y, plus feedback
    ours = np.sort_complex(np.linalg.eigvals(d.closed_loop_A()))
    theirs = np.sort_complex(control.poles(loop))
    from locodesign.analysis.spectrum import match_poles

    assert np.abs(match_poles(ours, theirs) - ours).max() <= 1e-8 * np.abs(ours).max()


def test_sensor_noise_rms_agrees_with_parseval():
    """RMS of the force from the sensor noise: the Lyapunov solution against
    (1/2 pi) int |G(jw)|^2 V dw over the frequency axis (Parseval), integrated numerically."""
    from scipy.integrate import quad

    from locodesign.analysis.frequency import frequency_response

    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    d = ld.run_design(plant, LqrSpec(name="lqg", method="lqr", Q=Q_RELATIVE, R=0.01, observer="kalman"))
    ev = ld.evaluate(d, t_final=30.0)
    A_cl, R = d.output_feedback.closed_loop(plant)
    G_n, _ = d.output_feedback.noise_inputs(plant)
    V = np.asarray(plant.sensors.sensor_noise)

    def density(w):
        G = frequency_response(A_cl, G_n, R, [w])[0]       # (m, p): noise -> force
        return float(np.sum(np.abs(G[0]) ** 2 * V))

    total = 2 * sum(quad(density, a, b, limit=400)[0] for a, b in ((1e-6, 1.0), (1.0, 100.0), (100.0, 1e5)))
    assert ev.metrics["noise_rms_force"] == pytest.approx(np.sqrt(total / (2 * np.pi)), rel=1e-4)


def test_the_sweep_evaluates_a_dynamic_controller_at_every_point_as_the_evaluator_does():
    from locodesign.sweep import closed_loop_metrics

    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    d = ld.run_design(plant, LqrSpec(name="lqg", method="lqr", Q=Q_RELATIVE, R=0.01, observer="kalman"))
    mus, ks = np.array([plant.mu, 0.006]), np.array([plant.k, 8.0])
    sweep = closed_loop_metrics(d, plant, mus, ks, None, True, 0.02, 60.0)
    for i, (mu, k) in enumerate(zip(mus, ks)):
        ev = ld.evaluate(d, plant.with_parameters(mu=mu, k=k), t_final=60.0, detail=False)
        for metric in ("spectral_abscissa", "min_damping", "settling_time_v1", "peak_deflection", "peak_force"):
            assert sweep[metric][i] == pytest.approx(ev.metrics[metric], rel=1e-9), (metric, mu, k)


def test_mpc_from_the_sensors_is_offset_free_on_an_unknown_grade():
    plant = paper_with(["v1", "coupler_force1"], [1e-4, 0.5])
    spec = MpcSpec(name="m", method="mpc", backend="daqp", F_max=5.0, dF_max=0.5, deflection_max=0.3, v_ref=1.0,
                   R=0.01)
    policy = ld.run_design(plant, spec).controller
    run = policy.simulate(plant, np.zeros(4), 60.0, grade=0.0015)
    assert run.ok and abs(run.x[-1, 1] - 1.0) <= 0.02
    assert np.abs(run.F).max() <= 5.0 + 1e-6


GOOD = '[plant]\nM1 = 50.0\nM2 = 25.0\n'
SENSORS = '[sensors]\nmeasured = ["v1", "coupler_force1"]\nsensor_noise = [1e-4, 0.5]\n'
LQR = '[[design]]\nname = "l"\nmethod = "lqr"\nQ = [[10.0, 0.0, -10.0, 0.0], [0.0, 1.0, 0.0, 0.0], ' \
      '[-10.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 1.0]]\nR = 0.01\n'
BAD = {
    "unknown output": (GOOD + '[sensors]\nmeasured = ["v9"]\n', "sensors.measured[0]"),
    "noise of the wrong length": (GOOD + '[sensors]\nmeasured = ["v1"]\nsensor_noise = [1e-4, 0.5]\n',
                                  "sensors.sensor_noise"),
    "observer pole count": (GOOD + SENSORS + LQR + 'observer = { poles = [-1.0, -2.0] }\n', "design[0].observer.poles"),
    "no way to the state": (GOOD + SENSORS + LQR, "design[0].observer"),
    "observer without sensors": (GOOD + LQR + 'observer = "kalman"\n', "design[0].observer"),
    "position-weighting Q": (GOOD + SENSORS + '[[design]]\nname = "l"\nmethod = "lqr"\nQ = [10.0, 1.0, 10.0, 1.0]\n'
                             'R = 0.01\nobserver = "kalman"\n', "design[0].Q"),
    "regulation MPC without a position": (GOOD + SENSORS + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 20.0\n',
                                          "design[0].v_ref"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_output_feedback_input_is_exit_2_naming_the_key(case, tmp_path, capsys):
    text, key = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and key in err[0], err


def test_the_paper_gain_measures_v1():
    problem = problem_from_dict({"design": [{"name": "paper", "method": "output-feedback", "gain": 30.5}]})
    d = ld.run_design(problem.plant, problem.design_spec("paper"))
    assert d.measures == "v1" and not d.dynamic
    assert np.allclose(d.closed_loop_A(), problem.plant.A - problem.plant.B @ d.K, atol=0)
