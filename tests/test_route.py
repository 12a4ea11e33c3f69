"""Issue 14, the track and the real couplers: the nonlinear train, its route runs, the problem keys.

Done-when lines of the issue: (a) with no route, no slack and the paper's friction the nonlinear
simulator is the linear closed loop (against the exact ``expm`` response, 1e-8); (b) a free train
with slack conserves momentum (1e-9) and the energy of ideal couplers, the dead band counted as
elastic-free travel; (c) every design of problems/route.toml runs over the route through the CLI,
the report has the along-route figures, and bad keys exit 2.
"""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are

import locodesign as ld
from locodesign.cli import main
from locodesign.model.nonlinear import NonlinearTrain, simulate
from locodesign.model.plant import Plant
from locodesign.model.route import CouplerLaw, Davis, Route
from locodesign.problem import problem_from_dict
from locodesign.runner import run_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def paper_lqr(plant):
    """The LQR gain of problems/paper.toml's "lqr" design (Q = diag(10, 1, 10, 1), R = 0.01)."""
    Q, R = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]])
    return np.linalg.solve(R, plant.B.T @ solve_continuous_are(plant.A, plant.B, Q, R))


# -- (a) the linear case is the linear closed loop -----------------------------------------------
def test_the_linear_train_has_the_plants_right_hand_side():
    plant = Plant.paper()
    train = NonlinearTrain.linear(plant)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, F = rng.normal(size=4), rng.normal(size=1)
        np.testing.assert_allclose(train.rhs(x, F), plant.A @ x + plant.B @ F, rtol=1e-14, atol=1e-15)


def test_no_route_no_slack_reproduces_the_linear_closed_loop_to_1e_8():
    plant = Plant.paper()
    K = paper_lqr(plant)
    x0 = np.array([0.5, 0.2, -0.5, -0.2])           # problems/paper.toml [simulation] x0
    t = np.linspace(0.0, 60.0, 301)
    traj = simulate(NonlinearTrain.linear(plant), x0, (0.0, 60.0), lambda t, x, z: (-K @ x, ()), t_eval=t,
                    rtol=1e-12, atol=1e-14)
    exact = np.array([expm((plant.A - plant.B @ K) * tk) @ x0 for tk in t])
    assert np.abs(traj.x - exact).max() < 1e-8      # the issue's Done-when line (measured 8e-13)


def test_a_problem_without_route_or_slack_builds_the_plants_own_train():
    """[couplers] slack = 0 and no [resistance]: the train is the plant (mu M g v, ideal springs)."""
    data = tomllib.loads((PROBLEMS / "paper.toml").read_text())
    data["couplers"] = {"slack": 0.0}
    data["route"] = {"v_ref": 1.0}
    problem = problem_from_dict(data)
    train = problem.train
    assert train.couplers.linear and problem.plant.mu == 0.002
    x = np.array([0.3, -0.1, 0.2, 0.4])
    np.testing.assert_allclose(train.rhs(x, np.array([1.5])), problem.plant.A @ x + problem.plant.B @ [1.5],
                               rtol=1e-14, atol=1e-15)


def test_the_fast_right_hand_side_is_the_force_laws_as_written():
    route = Route(grade=((0.0, 0.0), (5.0, 0.01), (12.0, -0.02)), length=30.0, unit_spacing=2.0, train_length=4.0)
    plant = Plant((50.0, 25.0, 40.0), (5.0, 8.0), 0.002, coupler_damping=(0.3, 0.1))
    couplers = CouplerLaw(np.array([5.0, 8.0]), np.array([0.3, 0.1]), np.array([0.02, 0.05]),
                          ((0.01, 12.0), (0.04, 30.0)))
    train = NonlinearTrain(plant, Davis(np.array([0.1, 0.2, 0.0]), np.full(3, 0.4), np.full(3, 0.2)), couplers,
                           route)
    rng = np.random.default_rng(2)
    for _ in range(200):
        x = rng.normal(size=6) * [8, 1, 8, 1, 8, 1] + [8, 0, 8, 0, 8, 0]
        x[2], x[4] = x[0] - 0.05 * rng.normal(), x[0] - 0.08 * rng.normal()
        F = rng.normal(size=1)
        np.testing.assert_allclose(train.rhs(x, F), train.rhs_reference(x, F), rtol=1e-13, atol=1e-13)


# -- the force laws -------------------------------------------------------------------------------
def test_the_coupler_force_is_the_derivative_of_its_energy_and_zero_in_the_dead_band():
    law = CouplerLaw(np.array([5.0]), np.zeros(1), np.array([0.02]), ((0.03, 20.0), (0.1, 60.0)))
    delta = np.linspace(-0.3, 0.3, 6001)[:, None]
    h = 1e-6
    numeric = (law.energy(delta + h) - law.energy(delta - h)) / (2 * h)
    smooth = np.abs(delta - law.breaks(0)[None, :]).min(axis=1) > 2 * h   # the energy is quadratic there
    np.testing.assert_allclose(law.spring(delta)[smooth, 0], numeric[smooth], atol=1e-7)
    assert np.all(law.spring(np.array([[-0.01], [0.0], [0.01]])) == 0.0)           # |delta| <= slack / 2
    assert law.spring(np.array([0.01 + 0.03 + 0.01]))[0] == pytest.approx(5 * 0.03 + 20 * 0.01)   # closed form
    np.testing.assert_allclose(law.breaks(0), [-0.11, -0.04, -0.01, 0.01, 0.04, 0.11])


def test_davis_opposes_the_motion_and_linearises_at_the_cruise_speed():
    davis = Davis(np.array([0.5]), np.array([0.1]), np.array([0.02]))
    assert davis.force(np.array([2.0]))[0] == pytest.approx(0.5 + 0.1 * 2 + 0.02 * 4, rel=1e-12)
    assert davis.force(np.array([-2.0]))[0] == pytest.approx(-(0.5 + 0.1 * 2 + 0.02 * 4), rel=1e-12)
    v0, h = 1.3, 1e-6
    slope = (davis.force(np.array([v0 + h])) - davis.force(np.array([v0 - h]))) / (2 * h)
    np.testing.assert_allclose(davis.slope(v0), slope, rtol=1e-6)                   # B + 2 C v0


def test_problem_file_davis_gives_the_designs_the_linearised_mu():
    problem = ld.load_problem(PROBLEMS / "route.toml")
    r = tomllib.loads((PROBLEMS / "route.toml").read_text())["resistance"]
    v_ref = problem.train.route.v_ref
    masses = np.asarray(problem.plant.masses)
    expected = len(masses) * (r["B"] + 2 * r["C"] * v_ref) / (problem.plant.g * masses.sum())
    assert problem.plant.mu == pytest.approx(expected, rel=1e-14)


# -- (b) a free train conserves momentum and energy -------------------------------------------------
@pytest.mark.parametrize("stiffening", [(), ((0.03, 20.0),)])
def test_a_free_train_with_slack_conserves_momentum_and_energy(stiffening):
    masses = (50.0, 25.0, 25.0, 40.0)
    plant = Plant(masses, (5.0, 8.0, 3.0), 0.0)
    couplers = CouplerLaw(np.array([5.0, 8.0, 3.0]), np.zeros(3), np.array([0.02, 0.05, 0.01]), stiffening)
    train = NonlinearTrain(plant, Davis(np.zeros(4), np.zeros(4), np.zeros(4)), couplers)
    x0 = np.array([0.0, 0.3, 0.0, -0.2, 0.0, 0.1, 0.0, 0.05])
    t = np.linspace(0.0, 60.0, 601)
    traj = simulate(train, x0, (0.0, 60.0), lambda t, x, z: (np.zeros(1), ()), t_eval=t, rtol=1e-11, atol=1e-13)
    assert traj.restarts > 10                  # the couplers went in and out of their slack many times
    momentum = traj.x[:, 1::2] @ np.array(masses)
    assert np.abs(momentum - momentum[0]).max() < 1e-9                          # the issue's line
    energy = train.energy(traj.x)
    # Kinetic + spring energy of the travel beyond the dead band: constant to the integration's
    # accuracy (measured 2e-10 .. 4e-9 relative over this run at rtol 1e-11).
    assert np.abs(energy - energy[0]).max() < 1e-8 * energy[0]


# -- the route and its runs -----------------------------------------------------------------------------
def test_the_planned_speed_keeps_every_limit_and_brakes_before_a_lower_one():
    route = Route(speed_limit=((0.0, 1.2), (70.0, 0.7), (110.0, 1.2)), length=140.0, v_ref=1.0, margin=0.1,
                  train_length=9.0)
    s = np.linspace(-5.0, 140.0, 2901)
    target = route.target_speed(s)
    assert np.all(target <= route.train_limit_at(s) - route.margin + 1e-12)
    assert np.all(target[(s >= 70) & (s < 119)] == pytest.approx(0.6))     # until the tail (9 m) is past 110 m
    np.testing.assert_allclose(route.target_speed(60.0), np.sqrt(0.6 ** 2 + route.accel * 10.0))
    ref = route.reference(300.0)
    samples = np.array([ref(t) for t in np.linspace(0.0, 300.0, 3001)])
    assert np.all(samples[:, 1] <= route.train_limit_at(samples[:, 0]) + 1e-9)


def test_a_speed_limit_violation_is_the_designs_status():
    """With no margin and no lookahead the planned run itself touches the slow stretch's limit and the
    LQR's car surges over it at the crest: reported as status "speed-limit", with the numbers."""
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    data["route"].update(margin=0.0, lookahead=0.5)
    data["design"] = [d for d in data["design"] if d["name"] == "lqr"]
    ev = run_problem(problem_from_dict(data)).evaluations[0]
    assert ev.status == "speed-limit" and ev.route.status == "speed-limit"
    assert ev.metrics["route_max_speed_excess"] > 1e-3 and ev.metrics["route_distance_over_limit"] > 0
    assert "over a speed limit by up to" in ev.reason


def test_observers_and_output_feedback_drive_the_route():
    """problems/output-feedback.toml's LQG (Kalman observer on v1 and the coupler force) and static
    v1 + coupler-force feedback over a short route: both arrive, inside the limits; the load cell
    reads the real (slack) coupler force."""
    data = tomllib.loads((PROBLEMS / "output-feedback.toml").read_text())
    data["design"] = [d for d in data["design"] if d["name"] in ("lqg", "structured-v1-force")]
    data["route"] = {"grade": [[0.0, 0.0], [20.0, 0.003], [40.0, -0.002]], "speed_limit": [[0.0, 1.5], [30.0, 0.8]],
                     "length": 60.0, "v_ref": 1.0, "margin": 0.1, "lookahead": 4.0}
    data["couplers"] = {"slack": 0.02}
    problem = problem_from_dict(data)
    assert "coupler_force1" in problem.plant.sensors.measured
    evaluations = run_problem(problem).evaluations
    assert [ev.name for ev in evaluations] == ["lqg", "structured-v1-force"]
    for ev in evaluations:
        assert ev.status == "ok" and ev.route.ok, ev.reason
        assert ev.metrics["route_reached"] == 1 and ev.metrics["route_max_speed_excess"] == 0


def test_an_mpcs_coupler_limits_are_measured_on_the_real_train():
    """The linear MPC with coupler_force_max = 2.5 N drives the route on the slack train: the real
    coupler force goes over its limit (the model has no slack) and the run says by how much."""
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    data["design"] = [dict(d, coupler_force_max=2.5) for d in data["design"] if d["name"] == "mpc"]
    data["simulation"]["t_final"] = 30.0
    ev = run_problem(problem_from_dict(data)).evaluations[0]
    excess = ev.metrics["route_coupler_excess"]
    assert excess == pytest.approx(max(ev.route.peak_tension[0] - 2.5, ev.route.peak_compression[0] - 2.5, 0.0),
                                   abs=1e-9)
    assert excess > 1e-6 and ev.status != "ok"
    assert "over the design's limit by up to" in ev.reason


# -- the nonlinear MPC ---------------------------------------------------------------------------------
def _short_route(design_names):
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    data["design"] = [d for d in data["design"] if d["name"] in design_names]
    data["route"].update(grade=[[0.0, 0.0], [10.0, 0.008], [25.0, -0.006]], speed_limit=[[0.0, 1.2], [25.0, 0.7]],
                         length=35.0)
    data["simulation"]["t_final"] = 40.0     # the linear evaluation's three runs: 400 steps each
    return problem_from_dict(data)


def test_nonlinear_mpc_keeps_the_force_limit_every_step_and_sees_the_limits_ahead():
    problem = _short_route(["nmpc"])
    ev = run_problem(problem).evaluations[0]
    assert ev.status == "ok" and ev.route.ok, ev.reason
    F_max = tomllib.loads((PROBLEMS / "route.toml").read_text())["design"][-1]["F_max"]
    assert np.nanmax(np.abs(ev.route.F)) <= F_max + 1e-6            # the issue's line, on every step
    assert ev.metrics["max_force_violation"] <= 1e-6                  # and on the linear evaluation's runs
    assert ev.metrics["route_max_speed_excess"] == 0                  # soft, and kept: it brakes ahead
    # its modal table is its linear twin's (the speed-task MPC of the same keys)
    assert ev.modal is not None and ev.design.details["model"] == "nonlinear"


@pytest.mark.parametrize("change, key", [({"v_ref": None}, "v_ref"), ({"robust": True, "horizon": 10}, "robust")])
def test_nonlinear_mpc_refuses_what_it_cannot_do(change, key):
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    nmpc = next(d for d in data["design"] if d["name"] == "nmpc")
    for k, v in change.items():
        if v is None:
            nmpc.pop(k)
        else:
            nmpc[k] = v
    data["uncertainty"] = {"mu": [0.001, 0.01], "k": [2.5, 10.0]}
    data["route"]["v_ref"] = 1.0
    data["design"] = [nmpc]
    with pytest.raises(ld.ProblemError) as info:
        run_problem(problem_from_dict(data))
    assert info.value.key.endswith(key)


# -- (c) through the command line --------------------------------------------------------------------
def test_every_design_of_route_toml_runs_over_the_route_and_the_report_shows_it(tmp_path, capsys):
    from test_house import assert_keys, contract
    from test_schemas import validate

    out = tmp_path / "route"
    assert main(["compare", str(PROBLEMS / "route.toml"), "--out", str(out)]) == 0
    capsys.readouterr()
    results = json.loads((out / "results.json").read_text())
    validate(results, "results.schema.json")
    spec = contract()
    names = [d["name"] for d in tomllib.loads((PROBLEMS / "route.toml").read_text())["design"]]
    assert [d["name"] for d in results["designs"]] == names
    for d in results["designs"]:
        assert d["status"] == "ok" and d["route"]["status"] == "ok", d["message"]
        assert_keys(set(d["route"]), "results.json designs[].route", spec)
        m = d["metrics"]
        assert m["route_reached"] == 1 and m["route_distance"] == pytest.approx(140.0, abs=1e-6)
        assert m["route_traction_work"] > 0 and m["route_braking_work"] > 0   # a downhill with a slow stretch
        assert len(d["route"]["peak_tension"]) == 1 and d["route"]["peak_tension"][0] > 0
    assert_keys(set(results["problem"]["route"]), "results.json problem.route", spec)
    for name in ("route.png", "route_each.png"):
        assert (out / name).stat().st_size > 10_000
    html = (out / "report.html").read_text()
    assert "Along the route on the nonlinear train" in html and "Each design along the route" in html
    assert "Route (nonlinear train)" in html and "Linearisation:" in html


BAD = [
    ({"route": {"grade": [[10.0, 0.0], [5.0, 0.01]]}}, "route.grade"),
    ({"route": {"grade": [[0.0, 0.5]]}}, "route.grade"),
    ({"route": {"speed_limit": [[0.0, -1.0]]}}, "route.speed_limit"),
    ({"route": {"speed_limit": [[0.0, 1.0, 2.0]]}}, "route.speed_limit[0]"),
    ({"route": {"length": 50.0}}, "route.length"),
    ({"route": {"t_max": 5000.0}}, "route.t_max"),
    ({"route": {"colour": "red"}}, "route.colour"),
    ({"resistance": {"A": [0.1, 0.2, 0.3]}}, "resistance.A"),
    ({"resistance": {"B": -1.0}}, "resistance.B"),
    ({"resistance": {"C": "x"}}, "resistance.C"),
    ({"couplers": {"slack": -0.01}}, "couplers.slack"),
    ({"couplers": {"slack": [0.01, 0.02]}}, "couplers.slack"),
    ({"couplers": {"stiffening": [[0.0, 10.0]]}}, "couplers.stiffening"),
    ({"plant": {"mu": 0.002}}, "plant.mu"),
    ({"design": [{"name": "m", "method": "mpc", "F_max": 10.0}]}, "design[0].v_ref"),
    # Found by fuzzing, each ran on for minutes: a plan the integrator chatters on, a band thinner
    # than rounding; and keys the nonlinear MPC would ignore.
    ({"route": {"lookahead": 1e-4}}, "route.lookahead"),
    ({"couplers": {"slack": 1e-100}}, "couplers.slack"),
    ({"design": [{"name": "n", "method": "mpc", "model": "nonlinear", "v_ref": 1.0, "F_max": 10.0,
                  "backend": "daqp"}]}, "design[0].backend"),
    ({"design": [{"name": "n", "method": "mpc", "v_ref": 1.0, "F_max": 10.0, "coupler_penalty": 10.0}]},
     "design[0].coupler_penalty"),
]


@pytest.mark.slow
def test_a_stiff_resistance_law_fails_the_route_run_in_bounded_work():
    """A Davis A of 1e6 N on the paper's 50 kg engine, moving: the integrator's steps shrink without end;
    the run stops at its evaluation budget and says why (it ran for hours before)."""
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    data["resistance"]["A"] = 1e6
    data["design"] = [d for d in data["design"] if d["name"] == "lqr"]
    problem = problem_from_dict(data)
    design = ld.run_design(problem.plant, problem.design_spec("lqr"), problem.box)
    with pytest.raises(RuntimeError, match="evaluations of its model"):
        simulate(problem.train, np.array([0.0, 0.1, 0.0, 0.1]), (0.0, 10.0), lambda t, x, z: (-design.K @ x, ()))


@pytest.mark.parametrize("change, key", BAD)
def test_bad_route_keys_exit_2_with_one_line_naming_file_and_key(tmp_path, capsys, change, key):
    data = tomllib.loads((PROBLEMS / "route.toml").read_text())
    for section, values in change.items():
        if section == "design":
            data["design"] = values
        else:
            data.setdefault(section, {}).update(values)
    path = tmp_path / "bad.toml"
    path.write_text(_toml(data))
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: {key}"), err


def _toml(data: dict) -> str:
    """A small TOML writer for the test's documents (tables, arrays of tables, numbers, strings, lists)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = []
    for section, body in data.items():
        if section == "design":
            for d in body:
                lines += ["[[design]]"] + [f"{k} = {value(v)}" for k, v in d.items()] + [""]
        else:
            lines += [f"[{section}]"] + [f"{k} = {value(v)}" for k, v in body.items()] + [""]
    return "\n".join(lines)


ROUTE_DOC = tomllib.loads((PROBLEMS / "route.toml").read_text())


def test_mutated_route_files_never_crash(tmp_path):
    """tests/test_fuzz.py's hostile input on problems/route.toml ([route], [resistance], [couplers] and
    the designs): eig exits 0, 1 or 2, with at most one bounded error line and no traceback."""
    from hypothesis import given, settings
    from test_fuzz import FUZZ, check_command, mutated

    @settings(FUZZ, max_examples=40)
    @given(doc=mutated(base=ROUTE_DOC))
    def check(tmp_path_factory, doc):
        check_command(tmp_path_factory, doc, "eig")

    check(_Factory(tmp_path))


class _Factory:
    """The piece of pytest's tmp_path_factory that check_command uses: numbered directories in ``root``."""

    def __init__(self, root: Path):
        self.root, self.count = root, 0

    def mktemp(self, name: str) -> Path:
        self.count += 1
        path = self.root / f"{name}{self.count}"
        path.mkdir()
        return path


@pytest.mark.slow
def test_the_ten_unit_train_runs_over_the_route(tmp_path, capsys):
    out = tmp_path / "route-10"
    assert main(["compare", str(PROBLEMS / "route-10.toml"), "--out", str(out)]) in (0, 1)
    capsys.readouterr()
    results = json.loads((out / "results.json").read_text())
    for d in results["designs"]:
        assert d["route"]["status"] in ("ok", "speed-limit"), d["message"]
        assert len(d["route"]["peak_tension"]) == 9
    assert (out / "route.png").is_file()
