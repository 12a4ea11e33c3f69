"""Structured output feedback, order 0 (issue 12): a static gain u = -K_y y on the measured outputs,
tuned for the worst damping (or decay) over the nominal plant or the [uncertainty] box.

Every reference is computed independently of the design: docs/paper.md (G* = 30.632, damping
0.129483) and :func:`locodesign.designs.pole.max_damping_gain` (a scan and Brent on eigenvalues)
for the nominal gain; dense numpy scans of static gains over a 41 x 41 grid of the box for the
robust ones; ``np.poly`` for the characteristic polynomial.
"""

import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.designs import structured as st
from locodesign.designs.pole import max_damping_gain
from locodesign.problem.specs import StructuredSpec

BOX = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))   # the box of docs/designs.md's problems
BOX_FILE = "[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n"


def spec(**keys):
    return StructuredSpec(name="s", method="structured", **({"max_gain": 200.0} | keys))


def grid_loops(plant, measured, K_y, n=41):
    """A(mu, k) - B K_y C_y(k) on an n x n grid of BOX, one sensor row per point (a coupler force moves with k)."""
    mus, ks = BOX.grid(n, n)
    M, K = (a.ravel() for a in np.meshgrid(mus, ks, indexing="ij"))
    C = np.stack([plant.with_parameters(k=k).sensor_matrix(measured) for k in K])
    return plant.A_at(M, K) - plant.B @ np.atleast_2d(K_y) @ C


def worst_over_grid(plant, measured, K_y):
    """(least damping, largest real part) over the grid, the one rigid root at 0 left out."""
    eig = np.linalg.eigvals(grid_loops(plant, measured, K_y))
    eig = np.take_along_axis(eig, np.argsort(np.abs(eig), axis=-1)[:, 1:], axis=-1)
    return float((-eig.real / np.abs(eig)).min()), float(eig.real.max())


def v1_worst(plant, A, gains):
    """Per v1 gain: (least damping, largest real part) of A - g B C over the stacked A, rigid root left out."""
    eig = np.linalg.eigvals(A[None] - np.asarray(gains)[:, None, None, None] * (plant.B @ plant.C)[None, None])
    eig = np.take_along_axis(eig, np.argsort(np.abs(eig), axis=-1)[..., 1:], axis=-1)
    return (-eig.real / np.abs(eig)).min(axis=(1, 2)), eig.real.max(axis=(1, 2))


@pytest.fixture(scope="module")
def v1_scan():
    """The best of every static v1 gain of [0, 200] (2001 of them) by its worst damping over the grid.

    Exact, and cheap: a gain's worst over the grid is at most its worst over the 4 vertices, so the
    gains are taken in the order of that bound and the scan stops when the bound drops below the
    best grid worst found.
    """
    plant = ld.Plant.paper()
    gains = np.linspace(0.0, 200.0, 2001)
    grid = grid_loops(plant, ["v1"], [[0.0]])
    bound = v1_worst(plant, plant.A_at(BOX.vertices()[:, 0], BOX.vertices()[:, 1]), gains)[0]
    best = {"damping": -np.inf}
    for chunk in np.array_split(np.argsort(-bound), 40):
        if bound[chunk[0]] <= best["damping"]:
            break
        zeta, abscissa = v1_worst(plant, grid, gains[chunk])
        i = int(np.argmax(zeta))
        if zeta[i] > best["damping"]:
            best = {"gain": gains[chunk[i]], "damping": zeta[i], "abscissa": abscissa[i]}
    return best


@pytest.fixture(scope="module")
def robust_v1():
    return ld.run_design(ld.Plant.paper(), spec(measured=["v1"], robust=True), BOX)


# -- the references ------------------------------------------------------------------------------
def test_nominal_v1_is_the_papers_max_damping_gain():
    plant = ld.Plant.paper()
    d = ld.run_design(plant, spec(measured=["v1"]))
    gain, zeta, _ = max_damping_gain(plant, plant.C)
    assert d.status == "ok" and d.certificate.passed
    assert d.details["gain"] == pytest.approx([30.632], abs=0.01)          # docs/paper.md: G* = 30.632
    assert d.details["gain"] == pytest.approx([gain], abs=0.01)
    assert d.details["damping"] == pytest.approx(0.129483, abs=1e-6)        # docs/paper.md: damping 0.129483
    assert d.details["damping"] == pytest.approx(zeta, abs=1e-9)
    assert d.certificate.tolerance == st.NOMINAL_TOL


def test_nominal_v1_on_a_three_unit_train_is_max_damping_gain():
    """Degree 5 after the rigid root: the formulation holds beyond the paper's degree 3."""
    plant = ld.Plant(masses=(60.0, 30.0, 45.0), stiffness=(5.0, 5.0))
    d = ld.run_design(plant, spec(measured=["v1"]))
    gain, zeta, _ = max_damping_gain(plant, plant.C)
    assert d.status == "ok"
    assert d.details["gain"] == pytest.approx([gain], abs=0.01)
    assert d.details["damping"] == pytest.approx(zeta, abs=1e-6)


def test_robust_v1_no_scanned_gain_is_better_over_the_box(robust_v1, v1_scan):
    d = robust_v1
    assert d.status == "ok" and d.certificate.passed
    zeta, _ = worst_over_grid(d.plant, ["v1"], d.details["gain"])
    assert zeta >= v1_scan["damping"] - 1e-3
    # and the design's own claim agrees with the dense check it reports
    assert d.details["worst_case"]["metric"] == "min_damping"
    assert d.details["worst_case"]["value"] == pytest.approx(zeta, abs=1e-3)


def test_v1_and_coupler_force_beats_every_v1_gain_without_being_slower(v1_scan):
    """The decay floor alpha is the best v1 gain's own worst decay rate, so the damping is not
    bought by slowing a mode down."""
    alpha = -v1_scan["abscissa"]
    measured = ["v1", "coupler_force1"]
    d = ld.run_design(ld.Plant.paper(), spec(measured=measured, robust=True, alpha=alpha), BOX)
    assert d.status == "ok" and d.certificate.passed
    zeta, abscissa = worst_over_grid(d.plant, measured, d.details["gain"])
    assert zeta > v1_scan["damping"] + 0.1
    assert abscissa <= -alpha + 1e-6
    assert np.linalg.norm(d.details["gain"]) <= 200.0 * (1 + 1e-6)


def test_max_damping_keeps_a_quarter_of_the_best_decay_rate_by_default():
    """Without alpha the floor comes from the decay design (docs/designs.md): on v1 + coupler_force1
    it keeps the optimiser off K_y = (0, -3), where the coupler spring is cancelled at every k."""
    measured = ["v1", "coupler_force1"]
    fastest = ld.run_design(ld.Plant.paper(), spec(measured=measured, robust=True, objective="decay"), BOX)
    d = ld.run_design(ld.Plant.paper(), spec(measured=measured, robust=True), BOX)
    floor = -st.AUTO_FLOOR * fastest.details["worst_case"]["value"]
    assert d.status == "ok" and d.certificate.passed
    assert d.details["alpha"] == pytest.approx(floor, abs=st.AUTO_FLOOR * st.ROBUST_TOL)
    assert worst_over_grid(d.plant, measured, d.details["gain"])[1] <= -floor + 1e-6
    assert np.linalg.norm(np.array(d.details["gain"]) - [0.0, -3.0]) > 1.0


def test_decay_nominal_matches_a_gain_scan():
    plant = ld.Plant.paper()
    d = ld.run_design(plant, spec(measured=["v1"], objective="decay"))
    gains = np.linspace(0.0, 200.0, 20001)
    eig = np.linalg.eigvals(plant.A[None] - gains[:, None, None] * (plant.B @ plant.C)[None])
    eig = np.take_along_axis(eig, np.argsort(np.abs(eig), axis=-1)[:, 1:], axis=-1)
    best = eig.real.max(axis=1).min()
    assert d.status == "ok" and d.certificate.passed
    assert d.certificate.checks["nominal_spectral_abscissa"] <= best + 1e-6


def test_the_rounds_find_the_worst_vertex_from_the_centre_alone(monkeypatch, robust_v1):
    """Cutting planes: with the centre as the only starting scenario, the dense check's worst points
    are added until the optimised and the dense worst agree; the result is the full design's."""
    monkeypatch.setattr(st, "_box_scenarios", lambda box: [(box.mu.center, box.k.center)])
    d = ld.run_design(ld.Plant.paper(), spec(measured=["v1"], robust=True), BOX)
    assert d.status == "ok" and d.certificate.passed
    assert 1 <= d.details["rounds"] <= st.MAX_ROUNDS
    assert len(d.details["scenarios"]) == 1 + d.details["rounds"]
    assert d.details["worst_case"]["value"] == pytest.approx(robust_v1.details["worst_case"]["value"], abs=1e-6)
    assert abs(d.certificate.checks["dense_minus_optimised"]) <= st.ROUND_TOL


# -- the controller --------------------------------------------------------------------------------
def test_the_static_controller_is_u_equals_minus_K_y_y(robust_v1):
    d = ld.run_design(ld.Plant.paper(), spec(measured=["v1", "coupler_force1"]))
    of = d.output_feedback
    K_y = np.array([d.details["gain"]])
    C_y = d.plant.sensor_matrix(["v1", "coupler_force1"])
    assert of.kind == "static" and of.order == 0 and of.sensors.measured == ("v1", "coupler_force1")
    assert of.A.shape == (0, 0) and of.B.shape == (0, 2) and of.C.shape == (1, 0)
    assert np.array_equal(of.D, -K_y)
    assert np.allclose(d.K, K_y @ C_y, rtol=1e-12)
    assert np.allclose(d.closed_loop_A(), d.plant.A - d.plant.B @ K_y @ C_y, rtol=1e-12)


def test_output_poly_map_is_affine_in_the_output_gain():
    rng = np.random.default_rng(4)
    plant = ld.Plant.train(3)
    C = plant.sensor_matrix(["v1", "coupler_force1", "deflection2"])
    c0, G = st.output_poly_map(plant.A, plant.B, C)
    for _ in range(5):
        K_y = rng.normal(size=(1, 3)) * [50.0, 2.0, 10.0]
        assert np.allclose(c0 + G @ K_y[0], np.poly(plant.A - plant.B @ K_y @ C), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("zeta", [0.0, 0.2, 0.7, 0.95])
def test_a_quadratic_factor_has_damping_zeta_iff_b_squared_reaches_4_zeta_squared_c(zeta):
    """The sector test of one factor s^2 + b s + c (b, c > 0) against its roots' damping."""
    rng = np.random.default_rng(5)
    for b, c in rng.uniform(0.01, 3.0, size=(200, 2)):
        roots = np.roots([1.0, b, c])
        damping = (-roots.real / np.abs(roots)).min()
        if abs(damping - zeta) > 1e-9:
            assert (b**2 - 4 * zeta**2 * c >= 0) == (damping >= zeta)


def test_factors_reproduce_the_polynomial():
    rng = np.random.default_rng(6)
    for n_pairs, n_real in [(0, 1), (2, 0), (1, 3), (2, 1), (4, 1), (0, 4)]:
        pairs = rng.uniform(-2.0, 0.5, n_pairs) + 1j * rng.uniform(0.1, 2.0, n_pairs)
        roots = np.concatenate([pairs, pairs.conj(), rng.uniform(-3.0, 1.0, n_real)])
        coeffs = np.real(np.poly(roots))
        factors = st.factors_of(coeffs)
        assert np.allclose([1.0] + st.factor_coefficients(factors, len(roots)), coeffs, atol=1e-9)


def test_structured_runs_through_eig_with_the_sensors_section(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(BOX_FILE + '[sensors]\nmeasured = ["v1"]\n[[design]]\nname = "s"\nmethod = "structured"\n'
                    "max_gain = 200.0\n")
    assert main(["eig", str(path), "--json"]) == 0
    assert '"status": "ok"' in capsys.readouterr().out


# -- bad input ------------------------------------------------------------------------------------
DESIGN = '[[design]]\nname = "s"\nmethod = "structured"\nmax_gain = 200.0\n'


@pytest.mark.parametrize("text, key", [
    (BOX_FILE + DESIGN + 'measured = ["v9"]\n', "design[0].measured[0]"),
    (BOX_FILE + DESIGN + 'measured = ["v1", "coupler_force7"]\n', "design[0].measured[1]"),
    (BOX_FILE + DESIGN, "design[0].measured"),
    (DESIGN + 'measured = ["v1"]\nrobust = true\n', "design[0].robust"),
    (BOX_FILE + DESIGN + 'measured = ["v1"]\norder = 1\n', "design[0].order"),
    (BOX_FILE + DESIGN + 'measured = ["v1"]\nobjective = "h2"\n', "design[0].objective"),
    (BOX_FILE + DESIGN + 'measured = ["v1"]\nobjective = "decay"\nalpha = 0.1\n', "design[0].alpha"),
    (BOX_FILE + '[plant]\nmasses = [50.0, 25.0]\npowered = [0, 1]\n' + DESIGN + 'measured = ["v1"]\n',
     "design[0].method"),
    (BOX_FILE + '[[design]]\nname = "s"\nmethod = "structured"\nmeasured = ["v1"]\n', "design[0].max_gain"),
])
def test_bad_input_exits_2_naming_the_key(text, key, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and key in err and len(err.splitlines()) == 1


def test_bad_input_in_python_names_the_key():
    with pytest.raises(ld.ProblemError) as e:
        ld.run_design(ld.Plant.paper(), spec())
    assert e.value.key == "measured"
    with pytest.raises(ld.ProblemError) as e:
        ld.run_design(ld.Plant.paper(), spec(measured=["v1"], robust=True))
    assert e.value.key == "robust"
