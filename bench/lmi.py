"""Build and solve time of the robust LMI region design (4 vertices of the (mu, k) box):
the direct Clarabel assembly against CVXPY + Clarabel, in the same process, on the paper
plant and on trains of N = 2, 5, 10 units.

Run:  python bench/lmi.py
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

import locodesign as ld
from locodesign.designs.lmi import LmiProblem, solve_lmi
from locodesign.model.region import Region

BOX = ld.Box.from_bounds((0.001, 0.01), (2.5, 10.0))


def measure(plant, region, modeler, repeat):
    v = BOX.vertices()
    problem = LmiProblem(plant.A_at(v[:, 0], v[:, 1]), np.asarray(plant.B), region, "gain", modeler=modeler)
    solve_lmi(problem)   # warm up (imports)
    builds, solves, totals, statuses = [], [], [], set()
    for _ in range(repeat):
        start = time.perf_counter()
        result = solve_lmi(problem)
        totals.append(time.perf_counter() - start)
        builds.append(result.solver.build_time or float("nan"))
        solves.append(result.solver.solve_time or float("nan"))
        statuses.add(result.solver.status)
    return statistics.median(builds), statistics.median(solves), statistics.median(totals), ",".join(sorted(statuses))


def main() -> None:
    out = {}
    paper_region = Region(alpha=0.1, min_damping=0.5, max_frequency=2.0)
    train_region = Region(alpha=0.005)   # one engine pulling N - 1 cars: only a slow decay is reachable
    print("robust region design, 4 vertices (build = assembling the conic problem; total = build + solve + "
          "the numpy re-check of every block):")
    cases = [("paper", ld.Plant.paper(), paper_region, 20)] + \
            [(f"N{n}", ld.Plant.train(n), train_region, 3) for n in (2, 5, 10)]
    for label, plant, region, repeat in cases:
        for modeler in ("direct", "cvxpy"):
            build, solve, total, status = measure(plant, region, modeler, repeat)
            print(f"  {label:>5} ({plant.n_states:2d} states) {modeler:>6}: build {build * 1e3:8.2f} ms, "
                  f"solve {solve * 1e3:8.2f} ms, total {total * 1e3:8.2f} ms, status {status}")
            out[f"{label}_{modeler}"] = {"build_s": build, "solve_s": solve, "total_s": total, "status": status}
    paper = out["paper_direct"]
    ref = out["paper_cvxpy"]
    print(f"paper plant: direct total / CVXPY total = {paper['total_s'] / ref['total_s']:.2f}")
    print(json.dumps({"robust_region_build_s": round(paper["build_s"], 5),
                      "robust_region_solve_s": round(paper["solve_s"], 5),
                      "robust_region_total_s": round(paper["build_s"] + paper["solve_s"], 5),
                      "robust_region_status": paper["status"],
                      "cvxpy_build_s": round(ref["build_s"], 5), "cvxpy_solve_s": round(ref["solve_s"], 5),
                      "cvxpy_total_s": round(ref["build_s"] + ref["solve_s"], 5),
                      "ratio_direct_vs_cvxpy": round((paper["build_s"] + paper["solve_s"])
                                                     / (ref["build_s"] + ref["solve_s"]), 3),
                      "trains": {k: {kk: (round(vv, 5) if isinstance(vv, float) and vv == vv else
                                          (None if isinstance(vv, float) else vv)) for kk, vv in v.items()}
                                 for k, v in out.items() if not k.startswith("paper")}}))


if __name__ == "__main__":
    main()
