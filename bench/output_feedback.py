"""Wall time of the output-feedback designs on the paper plant (issue 12).

``hinf_output_s``: the full-order H-infinity output-feedback design (two LMI solves: the
infimum, then gamma = 1.005 x infimum with the coupling margin; the numpy certificate
included) measuring v1 and coupler_force1, median of repeated runs in one process;
``hinf_state_s`` the state-feedback H-infinity design of the same plant, its baseline.
``kalman_s``: LQR plus a steady-state Kalman filter from the same sensors (LQG, with the
separation certificate), against ``lqr_s``, the same LQR measuring the full state.
``structured_robust_s``: the robust static design ``u = -K_y y`` (``structured``) on v1 and
coupler_force1 over the box mu in [0.001, 0.01], k in [2.5, 10]: 13 scenarios, the
cutting-plane rounds and the dense box check of 3685 points included.
Each measurement is a small function returning seconds; ``main`` collects them in one dict.

Run:  python bench/output_feedback.py
"""

from __future__ import annotations

import json
import statistics
from dataclasses import replace

import locodesign as ld
from locodesign.model.sensors import Sensors
from locodesign.problem import HinfSpec, LqrSpec
from locodesign.problem.specs import StructuredSpec
from timing import median_time

# Q on the deflection and the velocities (the sensors cannot see the position), R on the force.
Q_RELATIVE = [[10.0, 0.0, -10.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-10.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


def _hinf_output():
    plant = replace(ld.Plant.paper(), sensors=Sensors(("v1", "coupler_force1"), (1e-4, 0.5), 1.0))
    spec = HinfSpec(name="hinf-output", method="hinf", Q=Q_RELATIVE, R=0.01)
    return lambda: ld.run_design(plant, spec)


def hinf_output_s(repeat: int = 21) -> float:
    """The H-infinity output-feedback design on the paper plant with v1 and coupler_force1, s."""
    run = _hinf_output()
    design = run()
    if not design.ok:
        raise RuntimeError(f"the benchmarked design is {design.status}: {design.message}")
    return median_time(run, repeat)


def hinf_output_parts(repeat: int = 21) -> dict:
    """Of that design: the median seconds inside Clarabel and assembling the LMIs (both solves)."""
    run = _hinf_output()
    run()
    solver = [run().solver for _ in range(repeat)]
    return {"hinf_output_clarabel_s": statistics.median(s.solve_time for s in solver),
            "hinf_output_assembly_s": statistics.median(s.build_time for s in solver)}


def _timed_design(plant, spec, repeat: int) -> float:
    design = ld.run_design(plant, spec)
    if not design.ok:
        raise RuntimeError(f"the benchmarked design {spec.name} is {design.status}: {design.message}")
    return median_time(lambda: ld.run_design(plant, spec), repeat)


def hinf_state_s(repeat: int = 21) -> float:
    """The state-feedback H-infinity design of the paper plant (the full state measured), s."""
    return _timed_design(ld.Plant.paper(), HinfSpec(name="hinf", method="hinf", Q=Q_RELATIVE, R=0.01), repeat)


def kalman_s(repeat: int = 51) -> float:
    """LQR on deflection and velocities plus a Kalman filter from v1 and coupler_force1 (LQG), s."""
    plant = replace(ld.Plant.paper(), sensors=Sensors(("v1", "coupler_force1"), (1e-4, 0.5), 1.0))
    return _timed_design(plant, LqrSpec(name="lqg", method="lqr", Q=Q_RELATIVE, R=0.01, observer="kalman"), repeat)


def lqr_s(repeat: int = 51) -> float:
    """The same LQR measuring the full state (the baseline of :func:`kalman_s`), s."""
    return _timed_design(ld.Plant.paper(), LqrSpec(name="lqr", method="lqr", Q=Q_RELATIVE, R=0.01), repeat)


def _structured_robust():
    spec = StructuredSpec(name="structured-robust", method="structured", measured=["v1", "coupler_force1"],
                          robust=True, max_gain=200.0)
    box = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))
    return lambda: ld.run_design(ld.Plant.paper(), spec, box)


def structured_robust_s(repeat: int = 5) -> float:
    """The robust static output-feedback design on v1 and coupler_force1, s."""
    run = _structured_robust()
    design = run()
    if not design.ok:
        raise RuntimeError(f"the benchmarked design is {design.status}: {design.message}")
    return median_time(run, repeat)


def structured_robust_parts(repeat: int = 5) -> dict:
    """Of that design: the median seconds in IPOPT's setup (both NLPs, built once) and its solves."""
    run = _structured_robust()
    run()
    solver = [run().solver for _ in range(repeat)]
    return {"structured_robust_build_s": statistics.median(s.build_time for s in solver),
            "structured_robust_ipopt_s": statistics.median(s.solve_time for s in solver)}


def main() -> None:
    results = {"hinf_output_s": hinf_output_s(), **hinf_output_parts(), "hinf_state_s": hinf_state_s(),
               "kalman_s": kalman_s(), "lqr_s": lqr_s(),
               "structured_robust_s": structured_robust_s(), **structured_robust_parts()}
    results["hinf_output_over_state"] = results["hinf_output_s"] / results["hinf_state_s"]
    results["kalman_over_lqr"] = results["kalman_s"] / results["lqr_s"]
    print(f"H-infinity output feedback, paper plant, v1 + coupler_force1: {results['hinf_output_s'] * 1e3:.1f} ms "
          f"(median; two LMI solves: Clarabel {results['hinf_output_clarabel_s'] * 1e3:.1f} ms, assembly "
          f"{results['hinf_output_assembly_s'] * 1e3:.1f} ms; the rest is the numpy certificate); "
          f"{results['hinf_output_over_state']:.2f} x the state-feedback H-infinity design")
    print(f"LQG (LQR + Kalman filter, separation certificate): {results['kalman_s'] * 1e3:.2f} ms, "
          f"{results['kalman_over_lqr']:.2f} x the full-state LQR ({results['lqr_s'] * 1e3:.2f} ms)")
    print(f"structured, robust, v1 + coupler_force1: {results['structured_robust_s'] * 1e3:.1f} ms (median; IPOPT "
          f"setup {results['structured_robust_build_s'] * 1e3:.1f} ms, solves "
          f"{results['structured_robust_ipopt_s'] * 1e3:.1f} ms; the rest is the numpy scans and the dense check)")
    print(json.dumps({k: round(v, 5) for k, v in results.items()}))


if __name__ == "__main__":
    main()
