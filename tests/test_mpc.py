"""MPC with force limits (issue 5): limits, backend agreement, the LQR limit, robustness, failures."""

import json

import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.mpc.backends import CasadiController
from locodesign.mpc.closed_loop import simulate
from locodesign.problem import MpcSpec
from conftest import PROBLEMS


@pytest.fixture(scope="module")
def force_limited():
    problem = ld.load_problem(PROBLEMS / "force-limited.toml")
    designs = {s.name: ld.run_design(s, problem.plant, problem.box) for s in problem.designs}
    return problem, designs


def runs_of(problem, design, t_final=30.0):
    policy = design.controller
    starts = [policy.task_start(problem.x0), problem.plant.B[:, 0]]
    return [policy.simulate(problem.plant, x, t_final) for x in starts]


def test_force_limits_are_never_exceeded(force_limited):
    problem, designs = force_limited
    for spec in problem.designs:
        for run in runs_of(problem, designs[spec.name]):
            assert run.ok, run.message
            assert np.abs(run.F).max() <= spec.F_max + 1e-6, spec.name


def test_limits_are_active_in_the_problem_files(force_limited):
    # The comparison is only interesting if the limits bite: LQR unclipped would exceed them.
    problem, designs = force_limited
    for name in ("mpc-casadi", "speed-mpc-casadi"):
        run = runs_of(problem, designs[name])[0]
        assert np.isclose(np.abs(run.F).max(), problem.design_spec(name).F_max, rtol=1e-9)


@pytest.mark.parametrize("pair", [("mpc-casadi", "mpc-cvxpy"), ("speed-mpc-casadi", "speed-mpc-cvxpy")])
def test_casadi_and_cvxpy_agree_on_every_step(force_limited, pair):
    problem, designs = force_limited
    cas, cvx = (designs[n].controller for n in pair)
    run = cas.simulate(problem.plant, cas.task_start(problem.x0), 30.0)
    cvx.controller.reset()
    F_prev = np.zeros(1)
    worst = 0.0
    for x, F in zip(run.x, run.F):
        other = cvx.controller.step(x, F_prev)
        assert other.ok, other.status
        worst = max(worst, float(np.abs(other.F - F).max()))
        F_prev = F
    assert worst <= 1e-5


def test_warm_and_cold_starts_give_the_same_moves(force_limited):
    problem, designs = force_limited
    qp = designs["speed-mpc-casadi"].controller.controller.qp
    warm, cold = CasadiController(qp, warm_start=True), CasadiController(qp, warm_start=False)
    plant = problem.plant
    a = simulate(warm, plant, plant, np.zeros(4), 30.0, 0.1)
    b = simulate(cold, plant, plant, np.zeros(4), 30.0, 0.1)
    assert np.abs(a.F - b.F).max() <= 1e-9


def test_loose_limits_give_the_discrete_lqr_gain():
    from scipy.linalg import solve_discrete_are

    p = ld.Plant.paper()
    spec = MpcSpec(name="m", method="mpc", dt=0.1, horizon=50, F_max=1e6, Q=[10.0, 1.0, 10.0, 1.0], R=0.01)
    d = ld.run_design(spec, p)
    Ad, Bd = p.discretize(0.1)
    Q, R = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]])
    P = solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=4)
        F = d.controller.controller.step(x, 0.0).F
        assert F == pytest.approx(-K @ x, rel=1e-6, abs=1e-9)
    assert np.allclose(d.K, K, rtol=1e-6)


@pytest.mark.parametrize("name", ["mpc-robust", "speed-mpc-robust"])
def test_robust_mpc_keeps_the_limits_at_the_vertices(force_limited, name):
    problem, designs = force_limited
    spec = problem.design_spec(name)
    policy = designs[name].controller
    for mu, k in problem.box.vertices():
        plant = problem.plant.with_parameters(mu=mu, k=k)
        run = policy.simulate(plant, policy.task_start(problem.x0), 30.0)
        assert run.ok, run.message
        assert np.abs(run.F).max() <= spec.F_max + 1e-6
        if spec.deflection_max is not None:
            # Soft limit: the scenario branches hold their moves for 5 steps (move blocking),
            # so the closed loop may exceed it slightly; measured: 2.8 % at (0.001, 2.5).
            assert np.abs(run.deflection).max() <= spec.deflection_max * 1.03


def test_nominal_mpc_breaks_the_soft_deflection_limit_where_robust_does_not(force_limited):
    # Why multi-stage: at the soft, low-friction vertex the nominal design overshoots its
    # limit by 17 % (measured 0.350 m), the multi-stage one by under 3 %.
    problem, designs = force_limited
    plant = problem.plant.with_parameters(mu=0.001, k=2.5)
    peak = lambda n: np.abs(designs[n].controller.simulate(plant, np.zeros(4), 30.0).deflection).max()
    assert peak("speed-mpc-casadi") > 0.3 * 1.1 and peak("speed-mpc-robust") <= 0.3 * 1.03


def test_a_hard_limit_that_cannot_be_met_stops_the_run_with_its_status(tmp_path, capsys):
    text = (PROBLEMS / "force-limited.toml").read_text().split("# -- regulation")[0]
    text += ('[[design]]\nname = "hard"\nmethod = "mpc"\ndt = 0.1\nhorizon = 20\nF_max = 20.0\n'
             'deflection_max = 0.1\ndeflection_soft = false\nQ = [10.0, 1.0, 10.0, 1.0]\nR = 0.01\n'
             '[simulation]\nt_final = 5.0\nx0 = [0.5, 0.2, -0.5, -0.2]\n')
    path = tmp_path / "hard.toml"
    path.write_text(text)
    out = tmp_path / "run.json"
    assert main(["mpc", str(path), "--design", "hard", "--json", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "stopped" in printed and "step 0" in printed
    data = json.loads(out.read_text())
    assert data["failed_step"] == 0 and "infeasible" in data["status"][0].lower()


def test_mpc_json_follows_the_contract(tmp_path):
    out = tmp_path / "run.json"
    assert main(["mpc", str(PROBLEMS / "force-limited.toml"), "--design", "mpc-casadi", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert {"design", "t", "x", "F", "status", "solve_time", "max_violation"} <= set(data)
    assert len(data["t"]) == len(data["x"]) == len(data["F"]) == len(data["status"]) == 601
    assert data["max_violation"] <= 1e-6 and max(abs(f) for f in data["F"]) <= 20.0 + 1e-6


def test_model_mismatch_from_the_command_line(tmp_path):
    out = tmp_path / "run.json"
    assert main(["mpc", str(PROBLEMS / "force-limited.toml"), "--design", "mpc-robust", "--mu", "0.01",
                 "--k", "2.5", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["plant"] == {"mu": 0.01, "k": 2.5}


def test_mpc_modal_table_is_its_unconstrained_gain(force_limited):
    problem, designs = force_limited
    d = designs["mpc-casadi"]
    table = d.modal_table()
    Ad, Bd = problem.plant.discretize(0.1)
    z = np.linalg.eigvals(Ad - Bd @ d.K)
    assert np.allclose(np.sort_complex(table.poles), np.sort_complex(np.log(z) / 0.1), rtol=1e-9)
