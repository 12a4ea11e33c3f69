"""MPC with force limits: limits, backends, the LQR limit, robustness, recovery, several powered units,
offset-free speed tracking."""

import json
from pathlib import Path

import numpy as np
import pytest

import locodesign as ld
from locodesign.problem import problem_from_dict
from locodesign.cli import main
from locodesign.evaluate import speed_task_bound
from locodesign.mpc.backends import Attempt
from locodesign.problem import MpcSpec

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
FORCE_TOL = 1e-6   # N: the contract for every applied move
GRADE = 0.0015     # the uphill grade (rise over run), unknown to every controller


@pytest.fixture(scope="module")
def force_limited():
    problem = ld.load_problem(PROBLEMS / "force-limited.toml")
    designs = {s.name: ld.run_design(problem.plant, s, problem.box) for s in problem.designs}
    return problem, designs


@pytest.fixture(scope="module")
def distributed():
    problem = ld.load_problem(PROBLEMS / "distributed-power.toml")
    designs = {s.name: ld.run_design(problem.plant, s, problem.box) for s in problem.designs}
    return problem, designs


def within_limits(run, policy) -> float:
    """Largest amount (N) by which any applied move leaves [F_min, F_max], recomputed here."""
    F = run.F[run.applied]
    return float(max(0.0, np.max(F - policy.F_max), np.max(policy.F_min - F)))


@pytest.mark.slow
def test_force_limits_are_never_exceeded(force_limited):
    problem, designs = force_limited
    for spec in problem.designs:
        policy = designs[spec.name].controller
        for start in (policy.task_start(problem.x0), problem.plant.B[:, 0]):
            run = policy.simulate(problem.plant, start, 30.0)
            assert run.ok, run.message
            # Exactly within: an accepted move is clipped to the limits in newtons (not to
            # scale * bound, which can round 1 ulp past them: the "exceeded by 7.105e-15").
            assert within_limits(run, policy) == 0.0, spec.name
            assert run.force_violation == 0.0


def test_limits_are_active_in_the_problem_files(force_limited):
    # The comparison is only interesting if the limits bite: LQR unclipped would exceed them.
    problem, designs = force_limited
    for name in ("mpc-casadi", "speed-mpc-casadi"):
        policy = designs[name].controller
        run = policy.simulate(problem.plant, policy.task_start(problem.x0), 30.0)
        assert np.isclose(np.abs(run.F).max(), problem.design_spec(name).F_max, rtol=1e-9)


@pytest.mark.parametrize("pair", [("mpc-casadi", "mpc-cvxpy"), ("speed-mpc-casadi", "speed-mpc-cvxpy")])
def test_casadi_cvxpy_and_daqp_solve_the_same_qp_on_every_step(force_limited, pair):
    """Three solvers of one QP agree along the casadi run (same states, same estimates)."""
    problem, designs = force_limited
    cas, cvx = (designs[n].controller for n in pair)
    run = cas.simulate(problem.plant, cas.task_start(problem.x0), 30.0)
    from dataclasses import replace

    others = [cvx.new_controller(), replace(cas, backend="daqp").new_controller()]
    worst = 0.0
    for x, F in zip(run.x, run.F):
        for other in others:
            step = other.step(x)
            assert step.ok and step.source.startswith(("cvxpy", "daqp")), step.status
            worst = max(worst, float(np.abs(step.F - F).max()))
            other.F_prev = F   # follow the casadi run exactly (rate limits and the observer see its moves)
            if other.observer is not None:
                other.observer.applied(F)
    assert worst <= 1e-5


def test_loose_limits_give_the_discrete_lqr_gain():
    from scipy.linalg import solve_discrete_are

    p = ld.Plant.paper()
    spec = MpcSpec(name="m", method="mpc", backend="daqp", dt=0.1, horizon=50, F_max=1e6,
                   Q=[10.0, 1.0, 10.0, 1.0], R=0.01)
    d = ld.run_design(p, spec)
    Ad, Bd = p.discretize(0.1)
    Q, R = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]])
    P = solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)   # reference: scipy's DARE
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=4)
        F = d.controller.new_controller().step(x).F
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
        assert within_limits(run, policy) <= FORCE_TOL
        if spec.deflection_max is not None:
            # Soft limit, and the scenario branches hold their moves for 5 steps (move blocking),
            # so the closed loop may exceed it slightly; the multi-stage design's purpose is to
            # keep that small where the nominal one overshoots (next test).
            assert np.abs(run.deflection).max() <= spec.deflection_max * 1.05


def test_nominal_mpc_breaks_the_soft_deflection_limit_where_robust_does_not(force_limited):
    # At the soft, low-friction vertex the nominal model (k = 5) underestimates the
    # deflection its moves cause; the multi-stage design predicts it in its k = 2.5 branch.
    problem, designs = force_limited
    plant = problem.plant.with_parameters(mu=0.001, k=2.5)
    peak = lambda n: np.abs(designs[n].controller.simulate(plant, np.zeros(4), 30.0).deflection).max()
    assert peak("speed-mpc-casadi") > 0.3 * 1.1
    assert peak("speed-mpc-robust") <= 0.3 * 1.02


@pytest.mark.slow
@pytest.mark.parametrize("name", ["speed-lqr-clipped", "speed-mpc-casadi", "speed-mpc-robust"])
def test_offset_free_speed_task_reaches_v_ref_on_an_unknown_grade_wherever_the_limits_allow(force_limited, name):
    """The issue's criterion: v1 within the 2 % band of v_ref at the end of the 60 s run at the nominal
    plant and at every vertex where the limits allow it, on a 0.0015 uphill grade no model knows."""
    from locodesign.evaluate import evaluate

    problem, designs = force_limited
    ev = evaluate(designs[name], x0=problem.x0, t_final=60.0, grade=GRADE, box=problem.box, detail=False)
    assert ev.status == "ok", ev.reason
    by_plant = {(t.mu, t.k): t for t in ev.task}
    assert len(by_plant) == 5
    for t in ev.task:
        if t.feasible:
            assert t.met and abs(t.final_error) <= 0.02 * 1.0, t.describe()
    # Closed form: at mu = 0.01 the resistance g 75 (0.01 + 0.0015) = 8.45 N > 5 N, and 5 N hold
    # (5 / (9.8 75) - 0.0015) / 0.01 = 0.530 m/s; at k = 2.5 a 0.3 m deflection limit (0.75 N)
    # holds the 25 kg car at (0.75 / (9.8 25) - 0.0015) / 0.01 = 0.156 m/s only.
    limited = problem.design_spec(name).deflection_max is not None
    force_bound = (5.0 / (9.8 * 75.0) - GRADE) / 0.01
    for k, best in ((10.0, force_bound), (2.5, (0.75 / (9.8 * 25.0) - GRADE) / 0.01 if limited else force_bound)):
        t = by_plant[(0.01, k)]
        assert not t.feasible and "8.453 N" in t.describe() and "limit 5 N" in t.describe()
        assert t.best_speed == pytest.approx(best, rel=1e-12)
        assert t.final_speed == pytest.approx(best, rel=0.03)
    assert "the limits cannot do the speed task" in ev.reason


def test_without_a_disturbance_observer_the_grade_leaves_an_offset(force_limited):
    # Why offset-free: the same MPC without the observer settles below v_ref on the grade.
    problem, designs = force_limited
    spec = problem.design_spec("speed-mpc-casadi").model_copy(update={"offset_free": False, "backend": "daqp"})
    policy = ld.run_design(problem.plant, spec, problem.box).controller
    run = policy.simulate(problem.plant, np.zeros(4), 60.0, grade=GRADE)
    assert run.x[-1, 1] < 1.0 - 0.02


def test_speed_task_bound_is_the_closed_form_time_to_speed():
    # A block of mass M pulled by P against mu M g v: v(t) = a/b (1 - exp(-b t)), a = P/M, b = mu g,
    # so the time to v* is -ln(1 - b v*/a)/b.  The paper's train, no deflection limit: P = 5 N, M = 75 kg.
    p = ld.Plant.paper()
    time, _, reason = speed_task_bound(p, [5.0], 1.0, 0.02, 0.0, None)
    a, b = 5.0 / 75.0, 0.002 * 9.8
    assert time == pytest.approx(-np.log(1 - b * 0.98 / a) / b, rel=1e-12)
    assert "force limit" in reason
    # With 0.3 m of deflection on a 2.5 N/m coupler the car (25 kg) gets at most 0.75 N.
    time, _, reason = speed_task_bound(p.with_parameters(k=2.5), [5.0], 1.0, 0.02, 0.0, 0.3)
    a, b = 0.75 / 25.0, 0.002 * 9.8
    assert time == pytest.approx(-np.log(1 - b * 0.98 / a) / b, rel=1e-12) and "coupler 1" in reason


class FlakySolver:
    """A solver that answers garbage at chosen steps (a QP failure injected for a test).

    ``clock`` is shared by the solvers of one chain: the first one advances it once per step.
    """

    def __init__(self, inner, bad_steps, clock, garbage="nan"):
        self.inner, self.bad_steps, self.clock, self.garbage = inner, set(bad_steps), clock, garbage
        self.label = inner.label

    def reset(self):
        self.inner.reset()

    def solve(self, theta, g, lba, uba):
        attempt = self.inner.solve(theta, g, lba, uba)
        if self.clock["first"] is self:
            self.clock["step"] += 1
        if self.clock["step"] not in self.bad_steps:
            return attempt
        w = np.full_like(attempt.w, np.nan) if self.garbage == "nan" else attempt.w + 10.0   # out of bounds
        return Attempt(w, "injected garbage", True, 0, 0.0)


def flaky_chain(chain, bad_steps, how_many, garbage="nan"):
    clock = {"step": -1}
    solvers = [FlakySolver(s, bad_steps, clock, garbage) if i < how_many else s for i, s in enumerate(chain)]
    clock["first"] = solvers[0]
    return solvers


@pytest.mark.parametrize("garbage", ["nan", "out of bounds"])
def test_an_injected_qp_failure_is_recovered_by_the_second_solver(force_limited, garbage):
    problem, designs = force_limited
    policy = designs["speed-mpc-robust"].controller
    chain = policy.solver_chain()
    ctrl = policy.new_controller(flaky_chain(chain, {100}, 1, garbage))
    run = policy.simulate(problem.plant, np.zeros(4), 20.0, controller=ctrl)
    assert run.ok and run.recovered_steps == 1 and run.fallback_steps == 0
    assert run.source[100] == "daqp (cold)" and "injected garbage" in run.status[100]
    assert within_limits(run, policy) <= FORCE_TOL


def test_when_every_solver_fails_the_shifted_plan_is_applied_within_the_limits(force_limited):
    problem, designs = force_limited
    policy = designs["speed-mpc-casadi"].controller
    bad = set(range(50, 56))
    chain = policy.solver_chain()
    ctrl = policy.new_controller(flaky_chain(chain, bad, len(chain)))
    run = policy.simulate(problem.plant, np.zeros(4), 20.0, controller=ctrl)
    reference = policy.simulate(problem.plant, np.zeros(4), 20.0)
    assert run.ok and run.fallback_steps == len(bad)
    assert all(run.source[k] == "shifted plan" for k in bad)
    # Step 50 applies the move the plan of step 49 had for it; the limits and rate limit hold.
    assert within_limits(run, policy) <= FORCE_TOL
    assert np.abs(np.diff(run.F[:, 0])).max() <= 0.5 + 1e-6   # rate rows hold to ROW_TOL
    assert run.x[-1, 1] == pytest.approx(reference.x[-1, 1], abs=0.05)   # and the task goes on


def test_a_hard_limit_lost_mid_run_is_softened_not_abandoned():
    # A hard 0.5 m deflection limit designed on k = 6 N/m, run on k = 3 (the coupler is softer
    # than the model): mid-run no move can keep the hard limit.  The controller solves that step
    # with the limit soft instead of holding a stale plan at full traction (which ran v1 to
    # 3.3 m/s for v_ref = 0.9 and the deflection to 0.78 m), and the task is still met.
    p = ld.Plant((60.0, 30.0), (6.0,), 0.003)
    spec = MpcSpec(name="hard", method="mpc", backend="daqp", dt=0.1, horizon=40, F_max=6.0, F_min=-3.0, dF_max=0.5,
                   deflection_max=0.5, deflection_soft=False, v_ref=0.9, R=0.01)
    policy = ld.run_design(p, spec).controller
    run = policy.simulate(p.with_parameters(mu=0.001, k=3.0), np.zeros(4), 70.0)
    assert run.ok and run.softened_steps > 0 and run.fallback_steps == 0
    assert run.deflection_excess < 0.1 and abs(run.x[-1, 1] - 0.9) <= 0.02 * 0.9
    assert within_limits(run, policy) <= FORCE_TOL
    # The excess is measured on the trajectory, not taken from the QP.
    assert run.deflection_excess == pytest.approx(max(0.0, np.abs(run.deflection).max() - 0.5), abs=0)


def test_the_shifted_plan_lasts_a_horizon_at_most(force_limited):
    problem, designs = force_limited
    policy = designs["speed-mpc-casadi"].controller
    chain = policy.solver_chain()
    ctrl = policy.new_controller(flaky_chain(chain, set(range(20, 200)), len(chain)))
    run = policy.simulate(problem.plant, np.zeros(4), 20.0, controller=ctrl)
    assert not run.ok and run.fallback_steps == policy.settings.horizon - 1
    assert "used up" in run.message and np.all(np.isnan(run.F[-1]))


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
    assert data["F"] == [None]       # the step that applied no move records none


def test_mpc_json_follows_the_contract(tmp_path):
    out = tmp_path / "run.json"
    assert main(["mpc", str(PROBLEMS / "force-limited.toml"), "--design", "mpc-casadi", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert {"design", "t", "x", "F", "status", "solve_time", "max_violation", "source", "recovered_steps",
            "fallback_steps"} <= set(data)
    assert len(data["t"]) == len(data["x"]) == len(data["F"]) == len(data["status"]) == 601
    assert data["max_violation"] == 0.0 and max(abs(f) for f in data["F"]) <= 20.0


def test_model_mismatch_from_the_command_line(tmp_path):
    out = tmp_path / "run.json"
    assert main(["mpc", str(PROBLEMS / "force-limited.toml"), "--design", "mpc-robust", "--mu", "0.01",
                 "--k", "2.5", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["plant"] == {"mu": 0.01, "k": 2.5, "grade": 0.0}


def test_mpc_modal_table_is_its_unconstrained_gain(force_limited):
    problem, designs = force_limited
    d = designs["mpc-casadi"]
    table = d.modal_table()
    Ad, Bd = problem.plant.discretize(0.1)
    z = np.linalg.eigvals(Ad - Bd @ d.K)
    assert np.allclose(np.sort_complex(table.poles), np.sort_complex(np.log(z) / 0.1), rtol=1e-9)


# -- several powered units, asymmetric limits ---------------------------------------------------
def test_two_powered_units_hold_their_own_asymmetric_limits(distributed):
    problem, designs = distributed
    for name, design in designs.items():
        policy = design.controller
        assert policy.F_min.shape == policy.F_max.shape == (2,)
        for mu, k in [(problem.plant.mu, problem.plant.k)] + [tuple(v) for v in problem.box.vertices()]:
            plant = problem.plant.with_parameters(mu=mu, k=k)
            run = policy.simulate(plant, policy.task_start(problem.x0), 30.0, grade=GRADE)
            assert run.ok, (name, run.message)
            assert run.F.shape[1] == 2
            assert within_limits(run, policy) <= FORCE_TOL, name
    # The regulation limits are active and asymmetric: the head unit brakes at its -10 N limit
    # (its traction limit is 20 N; unclipped LQR would ask -20.4 N at the start).
    run = designs["mpc"].controller.simulate(problem.plant, problem.x0, 30.0)
    assert run.F[:, 0].min() == pytest.approx(-10.0, abs=1e-9)
    assert run.F[:, 0].max() < 10.0


def test_two_powered_units_share_the_steady_traction_by_R(distributed):
    # With R = 0.01 I the steady traction at v_ref splits equally (least F'RF for the sum).
    problem, designs = distributed
    policy = designs["speed-mpc"].controller
    total = problem.plant.mu * problem.plant.g * sum(problem.plant.masses) * 1.0
    assert policy.task.f0 == pytest.approx([total / 2, total / 2], rel=1e-12)
    run = policy.simulate(problem.plant, np.zeros(6), 60.0)
    assert run.x[-1, 1::2] == pytest.approx([1.0, 1.0, 1.0], abs=0.02)


@pytest.mark.slow
def test_two_powered_units_in_compare_mpc_and_sweep(tmp_path):
    out = tmp_path / "dp"
    path = PROBLEMS / "distributed-power.toml"
    assert main(["compare", str(path), "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    for d in results["designs"]:
        assert d["status"] == "ok" and d["metrics"]["max_force_violation"] <= FORCE_TOL
    run_file = tmp_path / "run.json"
    assert main(["mpc", str(path), "--design", "speed-mpc", "--json", str(run_file)]) == 0
    run = json.loads(run_file.read_text())
    assert all(len(F) == 2 for F in run["F"]) and run["max_violation"] <= FORCE_TOL
    text = path.read_text().replace("n = 4", "n = 2")
    small = tmp_path / "dp-small.toml"
    small.write_text(text)
    assert main(["sweep", str(small), "--out", str(tmp_path / "sweep"), "--design", "mpc", "--workers", "1"]) == 0
    sweep = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    entry = sweep["designs"]["mpc"]
    assert entry["status"] == "ok" and entry["failed_points"] == 0
    assert np.nanmax(np.array(entry["max_force_violation"], dtype=float)) <= FORCE_TOL
    assert np.all(np.isfinite(np.array(entry["peak_force"], dtype=float)))


@pytest.mark.parametrize("backend", ["daqp", "casadi", "cvxpy"])
def test_a_saturated_move_is_exactly_at_its_limit(backend):
    # F_max / scale * scale rounds past F_max for F_max = 5.7, scale = 20 (5.700000000000001): the
    # applied move is clipped to the limit in newtons, so `mpc` never says "exceeded by 7e-15".
    assert (5.7 / 20.0) * 20.0 > 5.7
    problem = problem_from_dict({
        "plant": {"M1": 50.0, "M2": 25.0, "k": 5.0, "mu": 0.002, "g": 9.8},
        "design": [{"name": "m", "method": "mpc", "backend": backend, "dt": 0.1, "horizon": 20,
                    "F_max": 5.7, "F_min": -20.0, "Q": [10.0, 1.0, 10.0, 1.0], "R": 0.01}]})
    policy = ld.run_design(problem.plant, problem.designs[0], None).controller
    run = policy.simulate(problem.plant, np.array([-1.0, -0.5, 0.0, 0.0]), 5.0)
    assert run.ok and np.max(run.F[run.applied]) == 5.7   # the limit is active, and met exactly
    assert run.force_violation == 0.0
