"""Wall time of each design on the paper plant, and LQR for trains of N = 2, 10, 50, 100 units,
against python-control's ``lqr`` (slycot) in the same process.

Run:  python bench/designs.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import locodesign as ld
from locodesign.analysis.riccati import riccati_gain
from locodesign.problem import LqrSpec
from timing import median_time as timed

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import control

    problem = ld.load_problem(ROOT / "problems" / "designs.toml")
    plant, box = problem.plant, problem.box
    run = lambda name: (lambda: ld.run_design(plant, problem.design_spec(name), box))
    results = {
        "place_s": timed(run("place"), 50),
        "robust_place_s": timed(run("robust-place"), 3),
        "lqr_riccati_s": timed(run("lqr-riccati"), 50),
        "lqr_cvxpy_s": timed(run("lqr-cvxpy"), 10),
        "lqr_casadi_s": timed(run("lqr-casadi"), 20),
    }
    Q4, R = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.01]])
    results["riccati_solve_only_s"] = timed(lambda: riccati_gain(plant.A, plant.B, Q4, R), 200)
    results["python_control_lqr_s"] = timed(lambda: control.lqr(plant.A, plant.B, Q4, R), 200)
    print("paper plant, median wall time per design (certificate included):")
    for key in ("place_s", "robust_place_s", "lqr_riccati_s", "lqr_cvxpy_s", "lqr_casadi_s"):
        print(f"  {key[:-2]:<14} {results[key] * 1e3:10.3f} ms")
    print(f"  Riccati solve alone {results['riccati_solve_only_s'] * 1e3:.3f} ms; python-control lqr "
          f"{results['python_control_lqr_s'] * 1e3:.3f} ms "
          f"(ratio {results['riccati_solve_only_s'] / results['python_control_lqr_s']:.2f})")
    print("trains: LQR by Riccati (solve; design = solve + certificate) against python-control lqr")
    for n_units in (2, 10, 50, 100):
        train = ld.Plant.train(n_units)
        spec = LqrSpec(name="l", method="lqr", Q=[1.0] * train.n_states, R=0.01)
        repeat = 20 if n_units <= 10 else 3
        ours = timed(lambda: ld.run_design(train, spec), repeat)
        solve = timed(lambda: riccati_gain(train.A, train.B, np.eye(train.n_states), R), repeat)
        ref = timed(lambda: control.lqr(train.A, train.B, np.eye(train.n_states), R), repeat)
        results[f"lqr_riccati_N{n_units}_s"] = solve          # the Riccati solve, as python-control's lqr
        results[f"lqr_design_N{n_units}_s"] = ours             # + the numpy certificate (Lyapunov, eigvals)
        results[f"python_control_lqr_N{n_units}_s"] = ref
        print(f"  N = {n_units:3d} ({train.n_states:3d} states): design {ours * 1e3:9.2f} ms, solve {solve * 1e3:9.2f} ms, "
              f"python-control {ref * 1e3:9.2f} ms, solve / python-control = {solve / ref:.2f}")
    print(json.dumps({k: round(v, 7) for k, v in results.items()}))


if __name__ == "__main__":
    main()
