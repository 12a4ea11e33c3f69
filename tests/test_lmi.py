"""LMI designs over the box (issue 4): regions, H2, H-infinity, infeasibility."""

import numpy as np
from pathlib import Path

import pytest

import locodesign as ld
from locodesign import Box, Plant
from locodesign.designs.lmi import closed_loop_hinf_norm, disturbance_matrix, lmi_region
from locodesign.analysis.riccati import riccati_gain
from locodesign.problem import H2Spec, HinfSpec, LmiRegionSpec
from locodesign.model.region import Region

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

BOX = Box.from_bounds((0.001, 0.01), (2.5, 10.0))


def poles_in_region(plant, K, box, region, n=2000, seed=11):
    pts = box.sample(n, seed)
    eig = np.linalg.eigvals(plant.A_at(pts[:, 0], pts[:, 1]) - (plant.B @ K)[None])
    return region.margin(eig).max()


@pytest.fixture(scope="module")
def robust_box():
    problem = ld.load_problem(PROBLEMS / "robust-box.toml")
    return problem, {s.name: ld.run_design(problem.plant, s, problem.box) for s in problem.designs}


def test_every_ok_design_of_robust_box_has_its_poles_in_its_region(robust_box):
    problem, designs = robust_box
    for name in ("region-robust", "hinf-robust"):
        d = designs[name]
        assert d.status == "ok" and d.certificate.passed
        region = Region.from_spec(problem.design_spec(name))
        assert poles_in_region(problem.plant, d.K, problem.box, region) <= 0


def test_clarabel_reports_optimal_on_the_problem_files(robust_box):
    _, designs = robust_box
    for name in ("region-nominal", "region-robust", "h2-track", "hinf-robust"):
        assert designs[name].solver.status == "optimal", name


def test_nominal_region_design_leaves_the_box(robust_box):
    # Why robust = true matters: the nominal design's region is violated somewhere in the box.
    problem, designs = robust_box
    d = designs["region-nominal"]
    region = Region.from_spec(problem.design_spec("region-nominal"))
    # The dense check reports it (measured 0.121 1/s), and an independent scan of the box agrees.
    assert d.details["worst_case"]["metric"] == "region_margin" and d.details["worst_case"]["value"] > 0.05
    assert poles_in_region(problem.plant, d.K, problem.box, region) > 0.05


@pytest.mark.parametrize("seed", range(4))
def test_random_boxes_random_regions(seed):
    rng = np.random.default_rng(seed)
    mu_lo, k_lo = rng.uniform(0.0005, 0.005), rng.uniform(1.0, 5.0)
    box = Box.from_bounds((mu_lo, mu_lo * rng.uniform(1.5, 5)), (k_lo, k_lo * rng.uniform(1.5, 4)))
    spec = LmiRegionSpec(name="r", method="lmi-region", robust=True, alpha=float(rng.uniform(0.02, 0.2)),
                         min_damping=float(rng.uniform(0.2, 0.6)), max_frequency=float(rng.uniform(1.5, 4)))
    plant = Plant.paper().with_parameters(mu=box.mu.center, k=box.k.center)
    d = lmi_region(plant, spec, box)
    if d.status == "ok":
        assert d.certificate.passed
        assert poles_in_region(plant, d.K, box, Region.from_spec(spec)) <= 0
    else:
        # Infeasible must be proved, not assumed: the least achievable largest LMI eigenvalue is positive.
        assert d.status == "infeasible" and d.details["infeasibility"] > 0


def test_h2_lmi_without_region_equals_lqr_from_riccati():
    p = Plant.paper()
    spec = H2Spec(name="h2", method="h2", Q=[10.0, 1.0, 10.0, 1.0], R=0.01, disturbance="track")
    d = ld.run_design(p, spec)
    K, _ = riccati_gain(p.A, p.B, np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]]))
    assert d.status == "ok"
    assert np.abs(d.K - K).max() / np.abs(K).max() < 1e-5
    assert d.details["h2_cost"] <= d.details["h2_bound"] * (1 + 1e-6)


def _grid_hinf_norm(plant, K, B1, Q, R):
    # Independent of the refinement in the design module: a plain, dense log grid.
    from scipy.linalg import sqrtm

    C1 = np.vstack([np.real(sqrtm(Q)), np.zeros((1, 4))])
    D12 = np.vstack([np.zeros((4, 1)), np.sqrt(R) * np.ones((1, 1))])
    Acl, Ccl = plant.A - plant.B @ K, C1 - D12 @ K
    w = np.logspace(-5, 4, 200_000)
    G = Ccl @ np.linalg.solve(1j * w[:, None, None] * np.eye(4) - Acl, np.broadcast_to(B1, (len(w),) + B1.shape))
    return np.linalg.norm(G, ord=2, axis=(1, 2)).max()


@pytest.mark.parametrize("disturbance", ["track", "car", "engine"])
def test_hinf_bound_covers_the_grid_norm_and_is_tight(disturbance):
    p = Plant.paper()
    spec = HinfSpec(name="h", method="hinf", Q=[10.0, 1.0, 10.0, 1.0], R=0.01, disturbance=disturbance)
    d = ld.run_design(p, spec)
    assert d.status == "ok"
    norm = _grid_hinf_norm(p, d.K, disturbance_matrix(p, disturbance), np.diag([10.0, 1.0, 10.0, 1.0]), 0.01)
    bound = d.details["hinf_bound"]
    assert norm <= bound and norm >= 0.99 * bound
    assert closed_loop_hinf_norm(p, d.K, disturbance_matrix(p, disturbance), np.diag([10.0, 1, 10, 1]),
                                 np.array([[0.01]])) == pytest.approx(norm, rel=1e-6)


def test_infeasible_region_is_a_status_with_a_distance():
    problem = ld.load_problem(PROBLEMS / "infeasible.toml")
    d = ld.run_design(problem.plant, problem.design_spec("too-fast"), problem.box)
    assert d.status == "infeasible" and d.K is None
    assert "infeasible" in d.message and d.details["infeasibility"] > 0


def test_infeasible_design_does_not_stop_the_others(tmp_path):
    from locodesign.cli import main
    import json

    assert main(["compare", str(PROBLEMS / "infeasible.toml"), "--out", str(tmp_path / "o")]) == 1
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    status = {d["name"]: d["status"] for d in data["designs"]}
    assert status == {"lqr": "ok", "too-fast": "infeasible", "fast-and-gentle": "infeasible"}
    assert next(d for d in data["designs"] if d["name"] == "too-fast")["K"] is None


@pytest.mark.parametrize("robust", [True, False])
def test_direct_clarabel_assembly_equals_cvxpy(robust):
    problem = ld.load_problem(PROBLEMS / "robust-box.toml")
    results = {}
    for modeler in ("direct", "cvxpy"):
        spec = LmiRegionSpec(name="r", method="lmi-region", alpha=0.1, min_damping=0.5, max_frequency=2.0,
                             robust=robust, modeler=modeler)
        results[modeler] = lmi_region(problem.plant, spec, problem.box)
    a, b = results["direct"], results["cvxpy"]
    assert a.status == b.status == "ok" and a.certificate.passed and b.certificate.passed
    assert a.details["gain_bound"] == pytest.approx(b.details["gain_bound"], rel=1e-6)
    assert np.allclose(a.K, b.K, rtol=1e-4)


def test_svec_matches_clarabel_convention():
    from locodesign.designs.lmi.clarabel import svec

    M = np.array([[1.0, 2.0, 4.0], [2.0, 3.0, 5.0], [4.0, 5.0, 6.0]])
    s2 = np.sqrt(2.0)
    assert np.allclose(svec(M), [1.0, 2 * s2, 3.0, 4 * s2, 5 * s2, 6.0])
