"""Long trains (issue 13): every method at the sizes the issue names, against baselines in the same run.

The train is heavy-haul: locomotives of 120 t at the head and in the middle, cars of 25 t (empty)
and 100 t (loaded) alternating, couplers of 5 MN/m with 50 kN s/m of damping.

- ``lqr_N100_s``: LQR of a 100-unit train (200 states, 2 powered units; the certificate's
  Riccati residual included), against ``lqr_N100_python_control_s``, python-control's ``lqr``
  on the same A, B, Q, R, both on one BLAS thread (target: no slower); the ``_default_threads``
  figures are the same two as each runs out of the box;
- ``evaluate_N100_s``: the common evaluator on that design (responses, metrics, every coupler's
  extremes, Bode and root locus); ``modal_N100_s`` the modal table; ``place_N100_s`` pole
  placement with two inputs (200 poles: its status says whether the poles were reached);
- ``sweep_N10_1e5_s``: the eigenvalue sweep (spectral abscissa, damping, region) of LQR on a
  10-unit train over 317 x 316 = 100,172 points of the box, in one process (target: <= 2 s);
- ``lmi_robust_N20_s`` / ``lmi_robust_N20_status`` and ``mpc_N20_step_s`` /
  ``mpc_N20_daqp_floor_s`` come from bench/lmi_trains.py and bench/mpc_trains.py when present.

Run:  python bench/trains.py        (the last line is JSON)
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import locodesign as ld
from locodesign.problem import problem_from_dict
from threadpoolctl import threadpool_limits
from timing import median_time


def heavy_train(n_units: int, cars: int | None = None) -> dict:
    """[plant] of a train of ``n_units``: a locomotive at the head and one in the middle."""
    half = n_units // 2
    return {"units": [{"count": 1, "mass": 120e3, "powered": True},
                      {"count": half - 1, "mass": [25e3, 100e3]},
                      {"count": 1, "mass": 120e3, "powered": True},
                      {"count": n_units - half - 1, "mass": [100e3, 25e3]}],
            "k": 5e6, "coupler_damping": 5e4, "mu": 0.002, "g": 9.8}


BOX = {"mu": [0.001, 0.004], "k": [4e6, 6e6]}


def _problem(n_units: int, designs: list[dict], sweep: dict | None = None):
    data = {"plant": heavy_train(n_units), "uncertainty": BOX, "design": designs}
    if sweep is not None:
        data["sweep"] = sweep
    return problem_from_dict(data)


def lqr_n100(repeat: int = 5) -> dict:
    """LQR of the 100-unit train by locodesign and by python-control, and the evaluator on it."""
    import control

    problem = _problem(100, [{"name": "lqr", "method": "lqr", "R": 1e-6}])
    plant, spec = problem.plant, problem.design_spec("lqr")
    design = ld.run_design(plant, spec, problem.box)
    if not design.ok:
        raise RuntimeError(f"LQR N = 100 is {design.status}: {design.message}")
    Q, R = np.eye(plant.n_states), 1e-6 * np.eye(plant.n_inputs)
    K_pc, _, _ = control.lqr(plant.A, plant.B, Q, R)
    with threadpool_limits(1, user_api="blas"):
        ours = median_time(lambda: ld.run_design(plant, spec, problem.box), repeat)
        theirs = median_time(lambda: control.lqr(plant.A, plant.B, Q, R), repeat)
        evaluate = median_time(lambda: ld.evaluate(design), 1)
        modal = median_time(lambda: design.modal_table(plant), repeat)
    # As each runs out of the box (every core for BLAS): locodesign pins one BLAS thread for its
    # designs (locodesign/threads.py), python-control does not -- reported beside, not instead.
    ours_default = median_time(lambda: ld.run_design(plant, spec, problem.box), repeat)
    theirs_default = median_time(lambda: control.lqr(plant.A, plant.B, Q, R), repeat)
    return {"lqr_N100_s": ours, "lqr_N100_python_control_s": theirs, "lqr_N100_ratio": ours / theirs,
            "lqr_N100_default_threads_s": ours_default,
            "lqr_N100_python_control_default_threads_s": theirs_default,
            "lqr_N100_default_threads_ratio": ours_default / theirs_default,
            "lqr_N100_gain_agreement": float(np.abs(design.K - K_pc).max() / np.abs(K_pc).max()),
            "evaluate_N100_s": evaluate, "modal_N100_s": modal}


def place_n100() -> dict:
    """Pole placement with both locomotives' forces on the 100-unit train: the LQR's poles
    moved 10 % further left (a requested set that is reachable)."""
    problem = _problem(100, [{"name": "lqr", "method": "lqr", "R": 1e-6}])
    plant = problem.plant
    lqr = ld.run_design(plant, problem.design_spec("lqr"), problem.box)
    poles = np.linalg.eigvals(plant.A - plant.B @ lqr.K) * 1.1
    text = [f"{p.real:.17g}{p.imag:+.17g}j" if abs(p.imag) > 0 else float(p.real) for p in poles]
    spec = _problem(100, [{"name": "place", "method": "place", "poles": text}]).design_spec("place")
    with threadpool_limits(1, user_api="blas"):   # one run: a minute (two Tits-Yang sweeps of O(n^4))
        start = time.perf_counter()
        design = ld.run_design(plant, spec, problem.box)
        seconds = time.perf_counter() - start
    return {"place_N100_s": seconds, "place_N100_status": design.status,
            "place_N100_pole_error": design.details.get("relative_pole_error"),
            "place_N100_certificate": bool(design.certificate.passed) if design.certificate else None}


def sweep_n10(repeat: int = 3) -> dict:
    """The eigenvalue sweep of LQR on a 10-unit train over 100,172 points, one process."""
    from locodesign.sweep import run_sweep

    problem = _problem(10, [{"name": "lqr", "method": "lqr", "R": 1e-6}],
                       {"mu": {"min": 0.001, "max": 0.004, "n": 317}, "k": {"min": 4e6, "max": 6e6, "n": 316},
                        "responses": False})
    with threadpool_limits(1, user_api="blas"):
        seconds = median_time(lambda: run_sweep(problem, workers=1), repeat)
    return {"sweep_N10_1e5_s": seconds, "sweep_N10_points": 317 * 316}


def _optional(module: str, function: str) -> dict:
    """The figures of a sibling bench script, when it is there."""
    sys.path.insert(0, str(Path(__file__).parent))
    try:
        return getattr(__import__(module), function)()
    except ImportError:
        return {}


def main() -> dict:
    out = {}
    out.update(lqr_n100())
    out.update(place_n100())
    out.update(sweep_n10())
    out.update(_optional("lmi_trains", "lmi_robust_N20"))
    out.update(_optional("mpc_trains", "mpc_N20"))
    return out


if __name__ == "__main__":
    result = main()
    for key, value in result.items():
        print(f"{key:32s} {value:.4g}" if isinstance(value, float) else f"{key:32s} {value}")
    print(json.dumps(result))
