"""In-train (coupler) force limits in MPC: held where clipped LQR and unconstrained MPC exceed them, the
soft limit equals the hard one where that is feasible, casadi = cvxpy = daqp, an infeasible start is
reported, bad input exits 2."""

import json

import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.mpc.closed_loop import LIMIT_TOL
from locodesign.mpc.qp import coupler_checked_steps
from locodesign.problem import MpcSpec

# Two trains with two powered units each: the paper's pair, both pulling (the car's own traction is
# weak), and five units with their own stiffnesses and viscous coupler damping, powered at the head
# and in the middle.
TRAINS = {
    "2 units": dict(plant=ld.Plant((50.0, 25.0), (5.0,), 0.002, powered=(0, 1)),
                    F_max=[4.0, 1.0], F_min=[-2.0, -1.0], limit=1.0),
    "5 units": dict(plant=ld.Plant((50.0, 25.0, 40.0, 30.0, 20.0), (5.0, 4.0, 6.0, 5.0), 0.002,
                                   coupler_damping=(0.5,) * 4, powered=(0, 2)),
                    F_max=[4.0, 3.0], F_min=[-2.0, -2.0], limit=1.2),
}
T_FINAL = 30.0


def spec(train, backend="casadi", limit=True, **kw):
    t = TRAINS[train]
    keys = dict(dt=0.1, horizon=50, v_ref=1.0, F_max=t["F_max"], F_min=t["F_min"], R=0.01,
                coupler_force_max=t["limit"] if limit else None)
    return MpcSpec(name=f"{train} {backend}", method="mpc", backend=backend, **{**keys, **kw})


def policy_of(train, backend="casadi", limit=True, **kw):
    design = ld.run_design(TRAINS[train]["plant"], spec(train, backend, limit, **kw))
    assert design.status == "ok", design.message
    return design.controller


def coupler_forces(plant, x):
    """Every coupler's force k_j (x_j - x_j+1) + c_j (v_j - v_j+1) (N), written out here as the check
    of what the closed loop measures."""
    x = np.atleast_2d(x)
    pos, vel = x[:, 0::2], x[:, 1::2]
    return (np.asarray(plant.stiffness) * (pos[:, :-1] - pos[:, 1:])
            + np.asarray(plant.coupler_damping) * (vel[:, :-1] - vel[:, 1:]))


@pytest.fixture(scope="module")
def runs():
    """The speed task from rest on each train: MPC with the limit (casadi), unconstrained MPC, clipped LQR."""
    out = {}
    for train, t in TRAINS.items():
        plant = t["plant"]
        start = np.zeros(plant.n_states)
        for label, kw in (("mpc", {}), ("unconstrained", dict(limit=False)), ("clipped", dict(backend="clipped-lqr"))):
            policy = policy_of(train, **kw)
            out[train, label] = (policy, policy.simulate(plant, start, T_FINAL))
    return out


@pytest.mark.parametrize("train", sorted(TRAINS))
def test_mpc_keeps_every_coupler_force_within_its_limit_where_the_others_exceed_it(runs, train):
    plant, limit = TRAINS[train]["plant"], TRAINS[train]["limit"]
    policy, run = runs[train, "mpc"]
    assert run.ok, run.message
    forces = coupler_forces(plant, run.x)
    assert np.allclose(run.coupler_force, forces, rtol=1e-12, atol=1e-12)   # the measurement is the formula
    assert forces.max() <= limit + LIMIT_TOL and forces.min() >= -limit - LIMIT_TOL
    assert run.coupler_excess <= LIMIT_TOL
    assert forces.max() == pytest.approx(limit, abs=1e-6)      # the limit is active ...
    # ... where unconstrained MPC (same weights, same traction limits) and clipped LQR pull harder.
    for other in ("unconstrained", "clipped"):
        _, other_run = runs[train, other]
        assert coupler_forces(plant, other_run.x).max() > 1.2 * limit, other
    assert runs[train, "clipped"][1].coupler_excess > 0.2 * limit
    assert runs[train, "unconstrained"][1].coupler_excess == 0.0       # no limits, nothing to exceed
    # The traction / braking limits stay exact.
    assert np.all(run.F <= policy.F_max) and np.all(run.F >= policy.F_min)


@pytest.mark.parametrize("train", sorted(TRAINS))
def test_casadi_cvxpy_and_daqp_give_the_same_moves_on_every_step(runs, train):
    """Three solvers of one QP along the casadi run (same states, same disturbance estimates)."""
    policy, run = runs[train, "mpc"]
    others = [policy_of(train, "cvxpy").new_controller(), policy_of(train, "daqp").new_controller()]
    worst = 0.0
    for x, F in zip(run.x, run.F):
        for other in others:
            step = other.step(x)
            assert step.ok and step.source.startswith(("cvxpy", "daqp")), step.status
            worst = max(worst, float(np.abs(step.F - F).max()))
            other.F_prev = F
            if other.observer is not None:
                other.observer.applied(F)
    assert worst <= 1e-6


def hard_cvxpy(qp, theta):
    """The hard-constrained QP (the coupler rows without their slack), built here in CVXPY from the
    condensed matrices and solved by DAQP: the first move (N) and every row's multiplier, or
    ``(None, None)`` where it is infeasible."""
    import cvxpy as cp

    hard = qp.hardened()
    w = cp.Variable(hard.H.shape[0])
    lba, uba = hard.bounds(theta)
    lo, up = np.isfinite(lba), np.isfinite(uba)
    rows = [hard.A[up] @ w <= uba[up], hard.A[lo] @ w >= lba[lo]]
    finite = np.isfinite(hard.ubx)
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(w, cp.psd_wrap(hard.H)) + (hard.G @ theta) @ w),
                         [w >= hard.lbx, w[finite] <= hard.ubx[finite]] + rows)
    # An active-set solver: an exact answer (Clarabel at 1e-14 stalled on some of these states, and at
    # 1e-10 left the first move a few 1e-6 N off).
    problem.solve(solver=cp.DAQP, primal_tol=1e-10, zero_tol=1e-14, cycle_tol=50, iter_limit=5000)
    if problem.status != cp.OPTIMAL:
        return None, None
    duals = np.zeros(len(lba))
    duals[up] += rows[0].dual_value
    duals[lo] += rows[1].dual_value
    return hard.first_move(w.value), duals


@pytest.mark.slow
@pytest.mark.parametrize("train", sorted(TRAINS))
def test_the_soft_limit_is_the_hard_one_where_that_is_feasible(runs, train):
    """At every state of the run: where the hard QP is feasible, the soft QP's own answer (no re-solve)
    equals it to 1e-6 N wherever the penalty exceeds the hard multipliers (Fletcher's condition), and
    the controller's move equals it always."""
    from locodesign.mpc.backends import DaqpSolver, check

    policy, run = runs[train, "mpc"]
    qp = policy.qp
    replay = policy.new_controller()            # the controller, step by step on the run's states
    soft = DaqpSolver(qp, warm=False)
    feasible = exact = 0
    for k, x in enumerate(run.x):
        d = None
        if replay.observer is not None:
            _, d = replay.observer.update(x)
            replay.observer.applied(run.F[k])
        theta = qp.theta(x, run.F[k - 1] if k else np.zeros(qp.n_inputs), d)
        F_hard, duals = hard_cvxpy(qp, theta)
        if F_hard is None:
            continue
        feasible += 1
        assert run.F[k] == pytest.approx(F_hard, abs=1e-6), k
        lba, uba = qp.bounds(theta)
        answer = check(qp, soft.solve(theta, qp.G @ theta, lba, uba), theta)
        # Exact where rho exceeds the multipliers weighted by the slack's coefficient in each row.
        if np.abs(duals) @ np.abs(qp.A[:, qp.coupler_slacks]).ravel() < qp.coupler_rho:
            exact += 1
            assert answer.F == pytest.approx(F_hard, abs=1e-6), k
    assert feasible == len(run.x) and exact >= 0.9 * feasible      # the condition holds almost everywhere


def test_a_start_beyond_the_limit_is_solved_and_its_excess_reported(tmp_path, capsys):
    """A start with the coupler stretched past its limit: no move brings it back at once (the hard QP
    is infeasible), the soft QP still answers, the run goes on and reports the excess, and the design's
    status and the mpc command say so."""
    train = "5 units"
    plant = TRAINS[train]["plant"]
    x0 = np.zeros(plant.n_states)
    x0[0] = 0.5                                  # coupler 1 stretched by 0.5 m: 2.5 N against 1.2 N
    policy = policy_of(train, "casadi", v_ref=None, Q=[10.0, 1.0] * 5)
    theta = policy.qp.theta(x0, np.zeros(2))
    assert hard_cvxpy(policy.qp, theta)[0] is None
    run = policy.simulate(plant, x0, 10.0)
    assert run.ok and run.coupler_excess_at == (0, 0)
    assert run.coupler_excess == pytest.approx(2.5 - 1.2, abs=1e-12)
    assert run.coupler_force[-1, 0] < 1.2                        # and it is brought back within
    design = ld.run_design(plant, spec(train, "casadi", v_ref=None, Q=[10.0, 1.0] * 5))
    ev = ld.evaluate(design, x0=x0, t_final=10.0, detail=False)
    assert ev.status == "limit exceeded"
    assert ev.metrics["coupler_excess"] == pytest.approx(1.3, abs=1e-9)
    assert ev.reason.startswith("coupler limit exceeded by 1.3 N (coupler 1, t = 0 s, initial run)")

    path = tmp_path / "stretched.toml"
    path.write_text(PROBLEM_5 + "\n[simulation]\nt_final = 10.0\nx0 = [0.5, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n")
    out = tmp_path / "run.json"
    assert main(["mpc", str(path), "--design", "regulation", "--json", str(out)]) == 1
    assert "coupler limit exceeded by 1.3 N" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["coupler_excess"] == pytest.approx(1.3, abs=1e-9) and "coupler 1" in data["message"]


PROBLEM_5 = """
[plant]
masses = [50.0, 25.0, 40.0, 30.0, 20.0]
k = [5.0, 4.0, 6.0, 5.0]
coupler_damping = 0.5
mu = 0.002
powered = [0, 2]

[[design]]
name = "regulation"
method = "mpc"
F_max = [4.0, 3.0]
F_min = [-2.0, -2.0]
Q = [10.0, 1.0, 10.0, 1.0, 10.0, 1.0, 10.0, 1.0, 10.0, 1.0]
R = 0.01
coupler_force_max = 1.2
"""


@pytest.mark.parametrize("keys, key, words", [
    ("coupler_force_max = -1.0", "coupler_force_max", "greater than 0"),
    ("coupler_force_max = 0.0", "coupler_force_max", "greater than 0"),
    ("coupler_force_max = nan", "coupler_force_max", "finite"),
    ("coupler_force_max = inf", "coupler_force_max", "larger in magnitude"),
    ("coupler_force_max = [1.0, 2.0]", "coupler_force_max", "expected 1 or 4 (one per coupler)"),
    ("coupler_force_max = 1.0\ncoupler_force_min = [-1.0, -1.0, -1.0]", "coupler_force_min", "expected 1 or 4"),
    ("coupler_force_max = 1.0\ncoupler_force_min = 1.0", "coupler_force_min", "below coupler_force_max"),
    ("coupler_force_max = [1.0, 1.0, 2.0, 1.0]\ncoupler_force_min = [0.0, 0.0, 2.0, 0.0]", "coupler_force_min",
     "below coupler_force_max"),
    ("coupler_force_max = 1.0\ncoupler_force_min = -inf", "coupler_force_min", "larger in magnitude"),
    ("coupler_force_min = -1.0", "coupler_force_min", "needs coupler_force_max"),
    ("coupler_force_max = 1.0\ncoupler_penalty = 0.0", "coupler_penalty", "greater than 0"),
    ("coupler_force_max = 0.9\nv_ref = 1.0", "coupler_force_max", "coupler 3 carries 0.98 N at v_ref"),
    ("coupler_force_max = 1.0\nrobust = true\nmove_block = 5", "move_block", "branch_block"),
])
def test_bad_coupler_limits_exit_2_naming_the_file_and_the_key(tmp_path, capsys, keys, key, words):
    design = '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = [4.0, 3.0]\nR = 0.01\n' + keys + "\n"
    text = PROBLEM_5.split("[[design]]")[0] + "[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n" + design
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0], err
    assert f"design[0].{key}" in lines[0] and words in lines[0], err


def test_a_plant_without_couplers_has_no_coupler_limit(tmp_path, capsys):
    path = tmp_path / "one.toml"
    path.write_text('[plant]\nmasses = [50.0]\n[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 5.0\nQ = [1.0, 1.0]\n'
                    'coupler_force_max = 1.0\n')
    assert main(["eig", str(path)]) == 2
    line = capsys.readouterr().err.strip()
    assert str(path) in line and "design[0].coupler_force_max" in line and "no coupler" in line


def test_the_speed_task_bound_knows_what_a_coupler_limit_passes_on():
    # The paper's train with the coupler limited to 0.75 N in tension: the car (25 kg) is pulled by at
    # most 0.75 N against mu M g v, so (as a block) v(t) = a/b (1 - exp(-b t)), a = 0.75/25, b = mu g,
    # and the time to 98 % of v_ref = 1 m/s is -ln(1 - b 0.98/a)/b; the same as 0.3 m on a 2.5 N/m coupler.
    from locodesign.evaluate import speed_task_bound

    p = ld.Plant.paper()
    time, best, reason = speed_task_bound(p, [5.0], 1.0, 0.02, 0.0, None, coupler_limits=([-0.75], [0.75]))
    a, b = 0.75 / 25.0, 0.002 * 9.8
    assert time == pytest.approx(-np.log(1 - b * 0.98 / a) / b, rel=1e-12)
    assert best == pytest.approx(0.75 / (9.8 * 25.0) / 0.002, rel=1e-12)
    assert "behind coupler 1 (its tension limit 0.75 N)" in reason
    same, _, _ = speed_task_bound(p.with_parameters(k=2.5), [5.0], 1.0, 0.02, 0.0, 0.3)
    assert same == pytest.approx(time, rel=1e-12)


def test_move_blocking_keeps_the_limits_with_a_smaller_qp():
    # move_block = 5: the first move and ceil(49 / 5) = 10 held blocks per powered unit, one coupler slack.
    train = "5 units"
    plant = TRAINS[train]["plant"]
    design = ld.run_design(plant, spec(train, "casadi", move_block=5))
    assert design.status == "ok" and design.controller.qp.H.shape == (2 * (1 + 10) + 1,) * 2
    # The unconstrained blocked MPC is not the LQR any more: the gain check is informative, not passed.
    assert design.certificate.checks["gain_vs_dlqr"] > 1e-3 and design.certificate.passed
    run = design.controller.simulate(plant, np.zeros(plant.n_states), T_FINAL)
    assert run.ok and run.coupler_excess <= LIMIT_TOL
    assert np.abs(coupler_forces(plant, run.x)).max() == pytest.approx(TRAINS[train]["limit"], abs=1e-6)


@pytest.mark.slow
def test_multi_stage_mpc_takes_the_coupler_limits_on_every_scenario():
    train = "5 units"
    plant = TRAINS[train]["plant"]
    box = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))
    design = ld.run_design(plant, spec(train, "daqp", robust=True, scenarios="vertices"), box)
    assert design.status == "ok"
    qp = design.controller.qp
    n_rows = 2 * 4 * len(coupler_checked_steps(50))
    assert qp.A.shape[0] == 5 * n_rows and qp.coupler_slacks.stop - qp.coupler_slacks.start == 1
    run = design.controller.simulate(plant, np.zeros(plant.n_states), T_FINAL)
    assert run.ok and run.coupler_excess <= LIMIT_TOL
    # At a soft vertex too (k = 2.5 on every coupler: the model's branch for it).
    soft = plant.with_parameters(mu=0.001, k=2.5)
    assert design.controller.simulate(soft, np.zeros(plant.n_states), T_FINAL).coupler_excess <= LIMIT_TOL
