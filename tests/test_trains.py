"""Trains of many units: the chain's modes, the compact `units` syntax, uncertain loads and the
sweep's sampled robustness report (issue 13)."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

import locodesign as ld
from locodesign.analysis.modal import matrix_modal_table
from locodesign.cli import main
from locodesign.model.uncertainty import LoadRange, clopper_pearson_lower, sample_masses, samples_for
from locodesign.errors import ProblemError
from locodesign.problem import problem_from_dict
from locodesign.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("n_units", [2, 3, 10, 50, 100])
def test_identical_units_have_the_chains_closed_form_modes(n_units):
    # Free-free chain of N equal masses m and springs k (no friction): omega_j = 2 sqrt(k/m) sin(j pi / (2N)),
    # j = 1 .. N-1, plus the rigid-body mode (e.g. Meirovitch, Elements of Vibration Analysis, the lumped rod).
    m, k = 40.0, 7.0
    plant = ld.Plant(tuple([m] * n_units), tuple([k] * (n_units - 1)), mu=0.0)
    table = matrix_modal_table(plant.A)
    assert table.rigid_body_modes == 2   # position and speed of the whole train (a Jordan block at 0)
    oscillatory = table.kind.count("oscillatory")
    assert oscillatory == 2 * (n_units - 1)
    omega = np.sort(table.frequency[table.moving])[::2]   # each +-omega pair once
    expected = 2.0 * np.sqrt(k / m) * np.sin(np.arange(1, n_units) * np.pi / (2 * n_units))
    np.testing.assert_allclose(omega, expected, rtol=1e-9)
    np.testing.assert_allclose(table.damping[table.moving], 0.0, atol=1e-9)   # no friction: undamped


def test_two_units_are_the_papers_matrices():
    # Paper eq. (5): A = [[0,1,0,0], [-k/M1, -2 mu g, k/M1, 0], [0,0,0,1], [k/M2, 0, -k/M2, -2 mu g]] ... as
    # written in docs/paper.md with M1 = 50, M2 = 25, k = 5, mu = 0.002, g = 9.8; B = [0, 1/M1, 0, 0].
    plant = problem_from_dict({"plant": {"units": [{"count": 1, "mass": 50.0, "powered": True},
                                                   {"count": 1, "mass": 25.0}]},
                               "design": [{"name": "o", "method": "open-loop"}]}).plant
    np.testing.assert_array_equal(plant.A, ld.Plant.paper().A)
    np.testing.assert_array_equal(plant.B, ld.Plant.paper().B)


def test_units_blocks_repeat_their_mass_pattern_and_say_which_are_powered():
    plant = problem_from_dict({"plant": {"units": [{"count": 1, "mass": 120e3, "powered": True},
                                                   {"count": 5, "mass": [25e3, 100e3]},
                                                   {"count": 2, "mass": 120e3, "powered": True}], "k": 8e6},
                               "design": [{"name": "o", "method": "open-loop"}]}).plant
    assert plant.masses == (120e3, 25e3, 100e3, 25e3, 100e3, 25e3, 120e3, 120e3)
    assert plant.powered == (0, 6, 7) and plant.n_inputs == 3


@pytest.mark.parametrize("plant, key", [
    ({"units": [{"count": 3, "mass": 1.0}]}, "plant"),                                        # nothing powered
    ({"units": [{"count": 3, "mass": 1.0, "powered": True}], "powered": [0]}, "plant"),       # two ways
    ({"units": [{"count": 3, "mass": 1.0, "powered": True}], "masses": [1.0, 1.0]}, "plant"),
    ({"units": [{"count": 0, "mass": 1.0, "powered": True}]}, "plant.units[0].count"),
    ({"units": [{"count": 2, "mass": [], "powered": True}]}, "plant.units[0].mass"),
])
def test_bad_units_blocks_name_the_key(tmp_path, capsys, plant, key):
    with pytest.raises(ProblemError) as error:
        problem_from_dict({"plant": plant, "design": [{"name": "o", "method": "open-loop"}]})
    assert error.value.key == key and "\n" not in error.value.one_line()


def test_a_load_beyond_the_train_is_refused(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[plant]\nmasses = [50.0, 25.0, 25.0]\n[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n'
                    'mass = [{ units = [1, 3], range = [20.0, 80.0] }]\n[[design]]\nname = "o"\nmethod = "open-loop"\n')
    assert main(["eig", str(path)]) == 2
    assert "uncertainty.mass[0].units" in capsys.readouterr().err


def test_sampled_masses_stay_in_their_ranges_and_blocks_move_together():
    nominal = [120.0, 25.0, 25.0, 25.0, 100.0, 100.0]
    loads = [LoadRange(1, 3, 20.0, 80.0), LoadRange(4, 5, 90.0, 110.0, each=False)]
    m = sample_masses(nominal, loads, 2000, seed=3)
    assert np.all(m[:, 0] == 120.0)
    assert np.all((m[:, 1:4] >= 20.0) & (m[:, 1:4] <= 80.0)) and np.all(m[:, 4] == m[:, 5])
    assert abs(m[:, 1:4].mean() - 50.0) < 1.5          # uniform on [20, 80]: mean 50, sd of the mean 0.4
    assert not np.all(m[:, 1] == m[:, 2])


@pytest.mark.parametrize("hits, n", [(100, 100), (97, 100), (0, 20), (5, 7), (299, 299)])
def test_clopper_pearson_matches_scipys_exact_interval(hits, n):
    # The one-sided 95 % bound is the lower end of the two-sided 90 % exact (Clopper-Pearson) interval.
    reference = binomtest(hits, n).proportion_ci(confidence_level=0.90, method="exact").low
    assert clopper_pearson_lower(hits, n) == pytest.approx(reference, rel=1e-9, abs=1e-12)


def test_the_sample_size_bound_of_randomized_analysis():
    # Tempo, Calafiore & Dabbene: n >= ln(1/delta) / ln(1/(1 - epsilon)); 299 for (0.01, 0.05), 59 for (0.05, 0.05).
    assert samples_for(0.01, 0.05) == 299 and samples_for(0.05, 0.05) == 59
    assert clopper_pearson_lower(59, 59) >= 0.95 - 1e-12   # the same statement as a confidence bound


LOADS = """
[plant]
units = [{ count = 1, mass = 100.0, powered = true }, { count = 4, mass = [25.0, 60.0] }]
k = 5.0
[uncertainty]
mu = [0.001, 0.01]
k = [2.5, 10.0]
mass = [{ units = [1, 4], range = [20.0, 80.0] }]
[[design]]
name = "lqr"
method = "lqr"
[[design]]
name = "damped"
method = "place"
poles = [-0.5, -0.55, -0.6, -0.65, -0.7, "-0.3+0.5j", "-0.3-0.5j", "-0.35+1.0j", "-0.35-1.0j", -0.8]
[[design]]
name = "mpc"
method = "mpc"
backend = "daqp"
F_max = 20.0
horizon = 15
[simulation]
t_final = 15.0
[sweep]
mu = { min = 0.001, max = 0.01, n = 2 }
k = { min = 2.5, max = 10.0, n = 2 }
trains = 30
"""


@pytest.fixture(scope="module")
def loads_sweep(tmp_path_factory):
    path = tmp_path_factory.mktemp("loads") / "loads.toml"
    path.write_text(LOADS)
    problem = ld.load_problem(path)
    return problem, run_sweep(problem, workers=1)


def test_the_sampled_report_counts_what_numpy_finds_on_each_train(loads_sweep):
    problem, result = loads_sweep
    trains = result.trains
    assert trains["masses"].shape == (30, 5)
    design = ld.run_design(problem.plant, problem.design_spec("damped"), problem.box)
    # Independent: numpy eigvals of A - B K on each sampled train, rigid mode (|s| < 1e-7) left out.
    stable = []
    for masses, mu, k in zip(trains["masses"], trains["mu"], trains["k"]):
        p = problem.plant.with_parameters(mu=mu, k=k, masses=masses)
        s = np.linalg.eigvals(p.A - p.B @ design.K)
        stable.append(bool(np.all(s[np.abs(s) > 1e-7].real < 0)))
    report = result.train_report("damped")
    assert report["met"] == sum(stable) and report["trains"] == 30
    assert report["lower_bound_95"] == pytest.approx(clopper_pearson_lower(sum(stable), 30))
    sa = np.asarray(result.train_metrics["damped"]["spectral_abscissa"])
    assert report["worst"]["index"] == int(np.argmax(sa)) and report["worst"]["masses"] == list(trains["masses"][int(np.argmax(sa))])


def test_mpc_on_sampled_trains_holds_its_force_limit(loads_sweep):
    _, result = loads_sweep
    metrics = result.train_metrics["mpc"]
    assert np.nanmax(metrics["max_force_violation"]) <= 1e-6
    assert result.train_report("mpc")["met"] == int(np.nansum(metrics["met"]))
    assert result.status["mpc"] == "ok"


def test_sweep_json_and_report_carry_the_sampled_trains(tmp_path):
    path = tmp_path / "loads.toml"
    path.write_text(LOADS.replace('[[design]]\nname = "mpc"', '[[design]]\nname = "mpc-not-here"')
                    .replace('method = "mpc"\nbackend = "daqp"\nF_max = 20.0\nhorizon = 15\n', 'method = "lqr"\nR = 2.0\n'))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["trains"]["masses"]) == 30 and set(data["trains"]["designs"]) == {"lqr", "damped", "mpc-not-here"}
    assert data["trains"]["designs"]["lqr"]["report"]["trains"] == 30
    assert "## Sampled trains (uncertain loads)" in (out / "sweep.md").read_text()


def test_sweep_json_with_trains_validates_against_its_schema(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    path = tmp_path / "loads.toml"
    path.write_text(LOADS.replace('[[design]]\nname = "mpc"\nmethod = "mpc"\nbackend = "daqp"\nF_max = 20.0\nhorizon = 15\n', ''))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    schema = json.loads((ROOT / "docs" / "schemas" / "sweep.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(json.loads((out / "sweep.json").read_text()))


# -- coupler forces along the train ----------------------------------------------------------

FIVE_UNITS = {"masses": [50.0, 25.0, 40.0, 30.0, 20.0], "k": [5.0, 4.0, 6.0, 5.0], "coupler_damping": 0.3,
              "mu": 0.002, "g": 9.8, "powered": [0, 2]}


def test_coupler_force_extremes_of_a_linear_loop_are_exact_between_samples():
    from scipy.linalg import expm
    from scipy.optimize import minimize_scalar

    problem = problem_from_dict({"plant": FIVE_UNITS, "design": [
        {"name": "lqr", "method": "lqr", "Q": [10.0, 1.0] * 5, "R": 0.01}]})
    design = ld.run_design(problem.plant, problem.design_spec("lqr"), problem.box)
    cf = ld.evaluate(design).coupler_forces
    assert cf.run == "impulse" and cf.exact and cf.max.shape == (4,)
    # Independent: a 1 ms grid of expm steps over 100 s, then a bounded scalar search around each
    # sampled extreme of k_j (x_j - x_j+1) + c_j (v_j - v_j+1), written here from the parameters.
    A = design.closed_loop_A(problem.plant)
    x0 = problem.plant.B[:, 0]
    t = np.arange(100_001) * 1e-3
    Phi, X = expm(A * 1e-3), np.empty((len(t), 10))
    X[0] = x0
    for i in range(1, len(t)):
        X[i] = Phi @ X[i - 1]
    for j, k in enumerate(FIVE_UNITS["k"]):
        row = np.zeros(10)
        row[[2 * j, 2 * j + 2]] = k, -k
        row[[2 * j + 1, 2 * j + 3]] = 0.3, -0.3
        y = X @ row
        for sign, found in ((1.0, cf.max[j]), (-1.0, cf.min[j])):
            i = int(np.argmax(sign * y))
            best = minimize_scalar(lambda s: -sign * (row @ expm(A * s) @ x0), bounds=(t[i - 1], t[i + 1]),
                                   method="bounded", options={"xatol": 1e-12})
            assert found == pytest.approx(row @ expm(A * best.x) @ x0, rel=1e-10, abs=1e-15)
    metrics = ld.evaluate(design).metrics
    assert metrics["peak_tension"] == pytest.approx(cf.max.max()) and metrics["peak_compression"] == pytest.approx(-cf.min.min())


def test_an_mpc_speed_task_reports_its_coupler_forces_at_its_samples(tmp_path):
    problem = problem_from_dict({"plant": FIVE_UNITS, "design": [
        {"name": "speed", "method": "mpc", "backend": "daqp", "v_ref": 1.0, "F_max": [4.0, 3.0],
         "F_min": [-2.0, -2.0], "horizon": 20, "R": 0.01}], "simulation": {"t_final": 20.0}})
    design = ld.run_design(problem.plant, problem.design_spec("speed"), problem.box)
    ev = ld.evaluate(design, t_final=20.0)
    cf = ev.coupler_forces
    assert cf.run == "initial" and not cf.exact
    x = ev.responses["initial"].x
    first = 5.0 * (x[:, 0] - x[:, 2]) + 0.3 * (x[:, 1] - x[:, 3])   # coupler 1 by hand
    assert cf.max[0] == pytest.approx(first.max(), rel=1e-12) and cf.min[0] == pytest.approx(first.min(), rel=1e-12)
    # Accelerating from rest pulls every coupler: the head coupler carries the most tension.
    assert cf.max[0] > 0.5 and ev.metrics["peak_tension"] == pytest.approx(cf.max.max())


def test_the_report_draws_the_coupler_forces_along_the_train(tmp_path):
    out = tmp_path / "dp"
    assert main(["compare", str(Path(__file__).parents[1] / "problems" / "distributed-power.toml"), "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    for design in data["designs"]:
        assert len(design["coupler_forces"]["max"]) == 2, design["name"]
        assert design["metrics"]["peak_tension"] == pytest.approx(max(design["coupler_forces"]["max"]))
    assert (out / "coupler_forces.png").stat().st_size > 10_000
    assert "Peak tension and compression of every coupler" in (out / "report.md").read_text()


def test_place_that_cannot_reach_its_poles_says_so():
    """60 poles from two locomotives: YT's gain misses the requested set by far more than any
    rounding floor (the poles of an LQR loop, 50 % further left: about 15 %)."""
    plant = {"units": [{"count": 1, "mass": 120e3, "powered": True}, {"count": 14, "mass": [25e3, 100e3]},
                       {"count": 1, "mass": 120e3, "powered": True}, {"count": 14, "mass": [100e3, 25e3]}],
             "k": 5e6, "coupler_damping": 5e4, "mu": 0.002, "g": 9.8}
    problem = problem_from_dict({"plant": plant, "design": [{"name": "lqr", "method": "lqr", "R": 1e-6}]})
    lqr = ld.run_design(problem.plant, problem.design_spec("lqr"), problem.box)
    A, B = problem.plant.A, problem.plant.B
    wanted = np.linalg.eigvals(A - B @ lqr.K) * 1.5
    text = [f"{p.real:.17g}{p.imag:+.17g}j" if p.imag else float(p.real) for p in wanted]
    spec = problem_from_dict({"plant": plant, "design": [{"name": "p", "method": "place", "poles": text}]}).design_spec("p")
    design = ld.run_design(problem.plant, spec, problem.box)
    assert design.status == "failed" and "ill-conditioned" in design.message
    # Independent: each requested pole's distance to the nearest achieved one, relative to its size.
    achieved = np.linalg.eigvals(A - B @ design.K)
    worst = max(np.abs(achieved - p).min() / abs(p) for p in wanted)
    assert worst > 1e-3 and not design.certificate.passed and design.certificate.tolerance <= 1e-6
    assert ld.evaluate(design).status == "failed"


def test_robust_mpc_takes_the_empty_and_the_loaded_train_as_scenarios(tmp_path):
    path = tmp_path / "loads.toml"
    path.write_text(LOADS.replace('name = "mpc"\nmethod = "mpc"', 'name = "mpc"\nmethod = "mpc"\nrobust = true\n'
                                  'scenarios = "vertices"'))
    problem = ld.load_problem(path)
    design = ld.run_design(problem.plant, problem.design_spec("mpc"), problem.box)
    assert design.ok and len(design.details["load_scenarios"]) == 2
    pieces = design.controller.pieces
    assert len(pieces) == 1 + 4 + 2                       # nominal, the box's vertices, empty, loaded
    # The scenario models are the empty (20 kg cars) and the loaded (80 kg) trains: their ZOH
    # velocity response to the engine's force differs by the total mass.
    plant_empty = problem.plant.with_parameters(masses=[100.0, 20, 20, 20, 20])
    plant_full = problem.plant.with_parameters(masses=[100.0, 80, 80, 80, 80])
    for piece, plant in zip(pieces[-2:], (plant_empty, plant_full)):
        Ad, _ = plant.discretize(design.controller.settings.dt)
        assert np.allclose(piece.Ad, piece.task.T @ Ad @ np.linalg.pinv(piece.task.T), atol=1e-12)


def test_lqr_with_default_weights_on_a_freight_train_is_polished_to_the_riccati_gain():
    """Q = I, R = 1 on 1e5 kg units: P is so ill-conditioned that the Schur solve's gain misses the
    1e-6 check (1.7e-4, found by an independent review); Kleinman's step brings it back."""
    import control

    plant = {"units": [{"count": 1, "mass": 120e3, "powered": True}, {"count": 4, "mass": [100e3, 25e3]},
                       {"count": 4, "mass": 60e3}, {"count": 1, "mass": 110e3, "powered": True},
                       {"count": 4, "mass": 80e3}],
             "k": 5e6, "coupler_damping": 5e4, "mu": 0.002, "g": 9.8}
    problem = problem_from_dict({"plant": plant, "design": [{"name": "lqr", "method": "lqr"}]})
    design = ld.run_design(problem.plant, problem.design_spec("lqr"), problem.box)
    assert design.status == "ok" and design.details["newton_polish_steps"] >= 1
    # Independent: python-control's gain, refined here by two Newton (Kleinman) steps of scipy's own.
    from scipy.linalg import solve_continuous_lyapunov

    A, B = problem.plant.A, problem.plant.B
    Q, R = np.eye(len(A)), np.eye(B.shape[1])
    K, _, _ = control.lqr(A, B, Q, R)
    for _ in range(2):
        Acl = A - B @ K
        K = np.linalg.solve(R, B.T @ solve_continuous_lyapunov(Acl.T, -(Q + K.T @ R @ K)))
    assert np.abs(design.K - K).max() <= 1e-6 * np.abs(K).max()


@pytest.mark.parametrize("uncertainty, key", [
    ({"mass": [{"units": [1, 3], "range": [20.0, 80.0]}, {"units": [2, 4], "range": [30.0, 40.0]}]},
     "uncertainty.mass[1].units"),
    ({"mass": [{"units": [1, 1], "range": [1e-300, 1e-300]}]}, "uncertainty.mass[0].range"),
])
def test_overlapping_or_absurd_load_ranges_are_refused(tmp_path, capsys, uncertainty, key):
    """Found by fuzzing: an overlap silently took the later range; 1e-300 kg made a sweep say "met"."""
    path = tmp_path / "bad.toml"
    ranges = ", ".join("{ units = %s, range = [%r, %r] }" % (m["units"], *m["range"]) for m in uncertainty["mass"])
    path.write_text(LOADS.replace("mass = [{ units = [1, 4], range = [20.0, 80.0] }]", f"mass = [{ranges}]"))
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]


def test_a_mass_below_a_gram_is_refused(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text("[plant]\nM1 = 50.0\nM2 = 1e-300\n[[design]]\nname = \"o\"\nmethod = \"open-loop\"\n")
    assert main(["eig", str(path)]) == 2
    assert "plant.M2" in capsys.readouterr().err


def _long_train(n_units=50):
    """A 50-unit freight train (100 states: the size from which LQR takes the eigenvector path)."""
    masses = [120e3] + [(25e3, 100e3)[i % 2] for i in range(n_units - 1)]
    return ld.Plant(tuple(masses), (5e6,), 0.002, 9.8, (5e4,), (0, n_units // 2))


def test_lqr_of_a_long_train_by_the_hamiltonians_eigenvectors_is_python_controls_gain():
    """From 100 states the Riccati solve takes the stable eigenvectors of the Hamiltonian and the
    certificate's Lyapunov solve their basis (refined to a backward-stable residual); reference:
    python-control's lqr (SLICOT sb02md) on the same A, B, Q, R."""
    import control
    from locodesign.analysis.riccati import EIGENVECTOR_SOLVER
    from locodesign.problem import LqrSpec

    plant = _long_train()
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    assert d.ok and d.solver.name == EIGENVECTOR_SOLVER and d.certificate.passed
    K_ref, _, _ = control.lqr(plant.A, plant.B, np.eye(plant.n_states), 1e-6 * np.eye(plant.n_inputs))
    assert np.abs(d.K - K_ref).max() / np.abs(K_ref).max() < 1e-8
    assert d.certificate.checks["gain_residual"] < 1e-8


def test_an_eigenvector_gain_that_fails_its_certificate_falls_back_to_schur(monkeypatch):
    """A wrong eigenvector answer (here: its gain 1 % off) is not returned: sb02md's is."""
    import control
    from locodesign.analysis import riccati
    from locodesign.problem import LqrSpec

    real = riccati.riccati_by_eigenvectors

    def spoiled(A, B, Q, R):
        K, P, basis = real(A, B, Q, R)
        return 1.01 * K, P, basis

    monkeypatch.setattr("locodesign.designs.lqr.riccati_by_eigenvectors", spoiled)
    plant = _long_train()
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    assert d.ok and d.solver.name == riccati.RICCATI_SOLVER
    K_ref, _, _ = control.lqr(plant.A, plant.B, np.eye(plant.n_states), 1e-6 * np.eye(plant.n_inputs))
    assert np.abs(d.K - K_ref).max() / np.abs(K_ref).max() < 1e-8


def test_the_lyapunov_solve_in_the_eigenvector_basis_equals_schurs():
    """The certificate's P(K) by the closed loop's eigenvectors, refined, against SLICOT sb03md."""
    from locodesign.analysis.riccati import lyapunov, riccati_by_eigenvectors
    from locodesign.designs._riccati_check import _lyapunov_by_basis

    plant = _long_train()
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    Q, R = np.eye(plant.n_states), 1e-6 * np.eye(plant.n_inputs)
    K, _, basis = riccati_by_eigenvectors(A, B, Q, R)
    Acl, W = A - B @ K, Q + K.T @ R @ K
    X = _lyapunov_by_basis(Acl, W, basis)
    ref = lyapunov(Acl, W)
    assert X is not None
    assert np.abs(X - ref).max() / np.abs(ref).max() < 1e-9
