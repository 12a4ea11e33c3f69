"""Robustness sweeps (issue 6): agreement with the evaluator, robust regions, Dask, memory guard."""

import json

import numpy as np
from pathlib import Path

import pytest

import locodesign as ld
from locodesign.cli import main
from locodesign.analysis.spectrum import CharPolyGrid, quartic_roots
from locodesign.sweep import modal_metrics_grid, response_metrics_points, run_sweep

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"



def write_problem(tmp_path, name, sweep, designs=None):
    """A copy of problems/NAME with another [sweep] (and only some designs)."""
    text = (PROBLEMS / name).read_text()
    head = text.split("[sweep]")[0]
    if designs is not None:
        blocks = head.split("[[design]]")
        keep = [b for b in blocks[1:] if any(f'name = "{d}"' in b for d in designs)]
        tail = blocks[-1].split("[simulation]")
        head = blocks[0] + "".join("[[design]]" + b for b in keep)
        if "[simulation]" not in head:
            head += "[simulation]" + tail[1] if len(tail) > 1 else ""
    path = tmp_path / name
    path.write_text(head + "[sweep]\n" + sweep)
    return ld.load_problem(path)


def test_quartic_roots_match_numpy_eigvals():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(5000, 4, 4))
    from locodesign.analysis.spectrum import char_poly4

    ours = np.sort_complex(quartic_roots(char_poly4(A)))
    ref = np.sort_complex(np.linalg.eigvals(A))
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert np.max(np.abs(ours - ref) / scale) < 1e-9


def test_char_poly_grid_is_exact():
    p = ld.Plant.paper()
    K = np.array([[49.3, 70.0, -4.6, 63.7]])
    grid = CharPolyGrid(p, K, (0.001, 0.01), (2.5, 10.0))
    mus, ks = np.array([0.001, 0.0037, 0.01]), np.array([2.5, 6.1, 10.0])
    for i, m in enumerate(mus):
        for j, k in enumerate(ks):
            ref = np.poly(p.A_at(m, k) - p.B @ K)[1:]
            assert np.allclose(grid.on_grid(mus, ks)[i, j], ref, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ["paper-gain", "max-damping", "lqr"])
def test_sweep_at_the_nominal_point_equals_the_evaluator(paper_problem, name):
    p = paper_problem.plant
    d = ld.run_design(p, paper_problem.design_spec(name))
    ev = ld.evaluate(d, x0=paper_problem.x0, t_final=60.0)
    modal = modal_metrics_grid(p, d.K, np.array([p.mu, 0.005]), np.array([p.k, 7.0]))
    assert modal["spectral_abscissa"][0, 0] == pytest.approx(ev.metrics["spectral_abscissa"], rel=1e-12)
    assert modal["min_damping"][0, 0] == pytest.approx(ev.metrics["min_damping"], rel=1e-12)
    assert_responses_agree(p, d, ev)


def assert_responses_agree(p, d, ev):
    """The sweep's response metrics at the design's own point equal the evaluator's to 1e-9 relative,
    also when the point shares its sample grid with a slower one (another step and horizon)."""
    slow_mu = 0.25 * p.mu   # a slower plant in the same group: a longer horizon, another step
    resp = response_metrics_points(p, d.K, np.array([p.mu, slow_mu]), np.array([p.k, p.k]), 0.02, 60.0)
    for metric in ("settling_time_v1", "settling_time_deflection", "peak_deflection", "peak_force"):
        assert resp[metric][0] == pytest.approx(ev.metrics[metric], rel=1e-9), metric


def test_sweep_equals_the_evaluator_on_a_three_unit_train():
    from locodesign.problem import LqrSpec

    p = ld.Plant((50.0, 25.0, 30.0), (5.0, 5.0), 0.002, powered=(0,))   # a sweep sets every coupler to k
    d = ld.run_design(p, LqrSpec(name="l", method="lqr", Q=[10.0, 1.0, 10.0, 1.0, 10.0, 1.0], R=0.01))
    assert_responses_agree(p, d, ld.evaluate(d, t_final=60.0))


def test_robust_lmi_design_is_in_its_region_on_every_grid_point(tmp_path):
    problem = write_problem(tmp_path, "robust-box.toml",
                            "mu = { min = 0.001, max = 0.01, n = 60 }\nk = { min = 2.5, max = 10.0, n = 60 }\n"
                            "responses = false\n", designs=["region-robust", "region-nominal"])
    result = run_sweep(problem, workers=1)
    assert np.all(result.designs["region-robust"]["in_region"] == 1.0)
    assert np.all(result.designs["region-robust"]["spectral_abscissa"] <= -0.1)
    assert not np.all(result.designs["region-nominal"]["in_region"] == 1.0)   # why robust = true exists


SWEEP_RTOL = 1e-9   # docs/usage.md, "Determinism": how far two runs of one sweep may differ


def assert_same_sweep(a, b):
    """Every metric of every design equal to SWEEP_RTOL (NaN where the other is NaN, inf where inf)."""
    for part in ("designs", "sample_metrics"):
        A, B = getattr(a, part), getattr(b, part)
        assert A.keys() == B.keys()
        for name in A:
            assert A[name].keys() == B[name].keys()
            for metric, values in A[name].items():
                np.testing.assert_allclose(np.asarray(values, dtype=float), np.asarray(B[name][metric], dtype=float),
                                           rtol=SWEEP_RTOL, atol=0, equal_nan=True, err_msg=f"{name} {metric}")


@pytest.mark.slow
def test_one_worker_two_workers_and_dask_give_the_same_sweep(tmp_path):
    from dask.distributed import LocalCluster

    problem = write_problem(tmp_path, "force-limited.toml",
                            "mu = { min = 0.001, max = 0.01, n = 2 }\nk = { min = 2.5, max = 10.0, n = 2 }\n"
                            "samples = 2\n", designs=["mpc-casadi", "lqr-clipped"])
    problem = ld.load_problem(problem.path)
    one = run_sweep(problem, workers=1, chunk_points=3)
    two = run_sweep(problem, workers=2, chunk_points=3)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_sweep(problem, scheduler=cluster.scheduler_address, chunk_points=3)
    assert all(s == "ok" for s in one.status.values())
    assert_same_sweep(one, two)
    assert_same_sweep(one, remote)


def test_a_grid_too_big_for_memory_is_refused_before_any_work(tmp_path, capsys):
    path = tmp_path / "huge.toml"
    text = (PROBLEMS / "paper.toml").read_text().split("[sweep]")[0]
    path.write_text(text + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 100000 }\n"
                           "k = { min = 2.5, max = 10.0, n = 100000 }\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    from locodesign.limits import MAX_SWEEP_POINTS

    assert err.startswith("error: ") and "sweep" in err and str(MAX_SWEEP_POINTS) in err and not out.exists()


@pytest.mark.slow
def test_sweep_command_writes_the_contract(tmp_path):
    problem = write_problem(tmp_path, "paper.toml",
                            "mu = { min = 0.001, max = 0.01, n = 5 }\nk = { min = 2.5, max = 10.0, n = 4 }\n"
                            "samples = 3\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(problem.path), "--out", str(out)]) == 0
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["mu"]) == 5 and len(data["k"]) == 4
    sa = data["designs"]["paper-gain"]["spectral_abscissa"]
    assert len(sa) == 5 and len(sa[0]) == 4
    assert data["designs"]["paper-gain"]["worst"]["spectral_abscissa"]["mu"] == 0.001
    assert len(data["samples"]["points"]) == 3
    assert (out / "sweep.npz").exists() and (out / "sweep.html").exists() and (out / "sweep.md").exists()
    # One small-multiples figure per metric (a panel per design), not one per design and metric.
    metrics = {m for d in data["designs"].values() for m in d if isinstance(d[m], list) and m != "failures"}
    assert {p.name for p in out.glob("sweep_*.png")} == {f"sweep_{m}.png" for m in metrics}


def test_a_design_that_fails_at_every_point_is_failed_and_the_sweep_exits_1(tmp_path, capsys):
    # A hard deflection limit that no move can meet from x0: every closed-loop run stops at step 0
    # (as `locodesign mpc` says), so the sweep says "failed", counts every point, and exits 1.
    text = (PROBLEMS / "force-limited.toml").read_text().split("# -- regulation")[0]
    text += ('[[design]]\nname = "hard"\nmethod = "mpc"\nbackend = "daqp"\ndt = 0.1\nhorizon = 20\nF_max = 20.0\n'
             'deflection_max = 0.1\ndeflection_soft = false\nQ = [10.0, 1.0, 10.0, 1.0]\nR = 0.01\n'
             '[simulation]\nt_final = 5.0\nx0 = [0.5, 0.2, -0.5, -0.2]\n'
             '[sweep]\nmu = { min = 0.001, max = 0.01, n = 2 }\nk = { min = 2.5, max = 10.0, n = 2 }\n')
    path = tmp_path / "hard.toml"
    path.write_text(text)
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 1
    data = json.loads((out / "sweep.json").read_text())["designs"]["hard"]
    assert data["status"] == "failed" and data["failed_points"] == 4
    assert "infeasible" in data["failures"][0]["reason"]
    assert "hard" in capsys.readouterr().out
