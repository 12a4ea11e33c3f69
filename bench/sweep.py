"""Sweep speed: the modal metrics of one linear design over a 1000 x 1000 grid of (mu, k),
against a Python loop of numpy eigvals per point, in the same process; response metrics
over 101 x 101; MPC sweep points per second with 1 and 2 workers.

Run:  python bench/sweep.py            (about a minute)
"""

from __future__ import annotations

import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

import locodesign as ld
from locodesign.sweep import modal_metrics_grid, response_metrics_points, run_sweep

ROOT = Path(__file__).resolve().parents[1]


def loop_baseline(plant, K, mus, ks, n_points):
    """numpy eigvals per point, metrics in Python: the obvious implementation."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(mus), n_points), rng.integers(0, len(ks), n_points)
    BK = plant.B @ K
    A0, Am, Ak = plant.affine_split()
    start = time.perf_counter()
    for i, j in zip(*idx):
        e = np.linalg.eigvals(A0 + mus[i] * Am + ks[j] * Ak - BK)
        moving = e[np.abs(e) > 1e-7]
        _ = moving.real.max(), (-moving.real / np.abs(moving)).min()
    return n_points / (time.perf_counter() - start)


def agreement(plant, K, mus, ks, n=2000):
    """Max relative difference to numpy eigvals on a random sample of the grid."""
    from itertools import permutations

    from locodesign.analysis.spectrum import CharPolyGrid, quartic_roots

    rng = np.random.default_rng(1)
    i, j = rng.integers(0, len(mus), n), rng.integers(0, len(ks), n)
    poly = CharPolyGrid(plant, K, (mus.min(), mus.max()), (ks.min(), ks.max()))
    ours = quartic_roots(poly.at(mus[i], ks[j]))
    ref = np.linalg.eigvals(plant.A_at(mus[i], ks[j]) - (plant.B @ K)[None])
    worst = 0.0
    for a, b in zip(ours, ref):
        d = min(np.abs(a[list(p)] - b).max() for p in permutations(range(4)))
        worst = max(worst, d / np.abs(b).max())
    return worst


def main() -> None:
    problem = ld.load_problem(ROOT / "problems" / "paper.toml")
    plant = problem.plant
    design = ld.run_design(plant, problem.design_spec("paper-gain"))
    K = design.K
    mus, ks = np.linspace(0.001, 0.01, 1000), np.linspace(2.5, 10.0, 1000)

    loop_rate = loop_baseline(plant, K, mus, ks, 50_000)
    modal_metrics_grid(plant, K, mus[:10], ks[:10])          # warm up
    start = time.perf_counter()
    grid = modal_metrics_grid(plant, K, mus, ks)
    sweep_s = time.perf_counter() - start
    points = len(mus) * len(ks)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    err = agreement(plant, K, mus, ks)
    assert np.isfinite(grid["spectral_abscissa"]).all()

    m101, k101 = np.meshgrid(np.linspace(0.001, 0.01, 101), np.linspace(2.5, 10.0, 101), indexing="ij")
    start = time.perf_counter()
    response_metrics_points(plant, K, m101.ravel(), k101.ravel(), 0.02, 60.0)
    response_s = time.perf_counter() - start

    mpc_rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        text = (ROOT / "problems" / "force-limited.toml").read_text()
        path = Path(tmp) / "mpc.toml"
        path.write_text(text + "\n[sweep]\nmu = { min = 0.001, max = 0.01, n = 8 }\nk = { min = 2.5, max = 10.0, n = 8 }\n")
        mpc_problem = ld.load_problem(path)
        for workers in (1, 2):
            start = time.perf_counter()
            run_sweep(mpc_problem, ["mpc-casadi"], workers=workers, chunk_points=8)
            mpc_rates[workers] = 64 / (time.perf_counter() - start)

    print(f"loop of numpy eigvals:        {loop_rate:,.0f} points/s")
    print(f"vectorised modal sweep:       {points:,} points in {sweep_s:.3f} s = {points / sweep_s:,.0f} points/s "
          f"({points / sweep_s / loop_rate:.1f}x the loop)")
    print(f"max relative difference to numpy eigvals on 2000 points: {err:.2e}")
    print(f"peak RSS of this process:     {rss_mb:.0f} MB")
    print(f"response metrics 101 x 101:   {response_s:.2f} s")
    print(f"MPC sweep (mpc-casadi, 8x8, t_final 60 s): {mpc_rates[1]:.2f} points/s with 1 worker, "
          f"{mpc_rates[2]:.2f} with 2 (process start-up included)")
    print(json.dumps({"points": points, "sweep_s": round(sweep_s, 4), "points_per_s": round(points / sweep_s),
                      "loop_points_per_s": round(loop_rate), "speedup_vs_loop": round(points / sweep_s / loop_rate, 1),
                      "peak_rss_mb": round(rss_mb), "max_rel_eig_error": err, "response_101x101_s": round(response_s, 3),
                      "mpc_points_per_s_1_worker": round(mpc_rates[1], 3),
                      "mpc_points_per_s_2_workers": round(mpc_rates[2], 3)}))


if __name__ == "__main__":
    main()
