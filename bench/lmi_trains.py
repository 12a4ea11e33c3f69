"""LMI designs on trains of N = 5, 10 and 20 units (issue 13): the robust region design over the
(mu, k) box, nominal and robust, H2 and H-infinity -- the whole design, numpy certificate included,
median of 3, with one BLAS thread (locodesign/threads.py).

The train is the one of tests/test_lmi_trains.py: a 100 kg engine at the head and one at the tail,
cars of 25, 60 and 40 kg in turn, couplers of 5 N/m (+-10 %: k in [4.5, 5.5]) with 1 N s/m of
draft-gear damping, mu in [0.001, 0.01]; region Re s <= -0.003, damping >= 0.05.  The baseline in
the same process is the LQR design (scipy / SLICOT Riccati + certificate) of the same train, so the
ratios say how many Riccati designs one LMI design costs on this machine at this moment.

Run:  python bench/lmi_trains.py
"""

from __future__ import annotations

import json
import statistics
import time

import locodesign as ld
from locodesign.designs.lmi import h2, hinf, lmi_region
from locodesign.problem import H2Spec, HinfSpec, LmiRegionSpec, LqrSpec
from locodesign.threads import one_blas_thread

BOX = ld.Box.from_bounds((0.001, 0.01), (4.5, 5.5))
ALPHA, MIN_DAMPING = 0.003, 0.05


def train(n_units: int) -> ld.Plant:
    masses = [100.0] + [(25.0, 60.0, 40.0)[i % 3] for i in range(n_units - 1)]
    return ld.Plant(tuple(masses), (5.0,), 0.002, 9.8, (1.0,), (0, n_units - 1))


def _specs(robust: bool) -> dict:
    return {
        "region": (lmi_region, LmiRegionSpec(name="r", method="lmi-region", robust=robust, alpha=ALPHA,
                                             min_damping=MIN_DAMPING)),
        "h2": (h2, H2Spec(name="h2", method="h2", R=0.01, robust=robust)),
        "hinf": (hinf, HinfSpec(name="hinf", method="hinf", R=0.01, robust=robust)),
    }


@one_blas_thread
def _time(design, plant, spec, repeat: int):
    times, statuses = [], set()
    for _ in range(repeat):
        start = time.perf_counter()
        d = design(plant, spec, BOX)
        times.append(time.perf_counter() - start)
        passed = d.certificate.passed if d.certificate is not None else None
        statuses.add(f"{d.status}/{d.solver.status if d.solver else '-'}/{passed}")
    return statistics.median(times), ",".join(sorted(statuses)), d


def _lqr_baseline(plant, repeat: int = 5) -> float:
    spec = LqrSpec(name="lqr", method="lqr", R=0.01)
    return _time(lambda p, s, box: ld.run_design(p, s, box), plant, spec, repeat)[0]


def lmi_robust_N20(repeat: int = 3) -> dict:
    """The N = 20 figures (40 states), median of ``repeat`` runs each: robust and nominal region,
    nominal H2 and H-infinity; ``*_status`` is ``design status / solver status / certificate``."""
    for design, spec in _specs(True).values():     # warm up: imports, the first Clarabel / scipy calls
        _time(design, train(5), spec, 1)
    plant = train(20)
    out = {}
    for key, robust, kind in (("lmi_robust_N20", True, "region"), ("lmi_nominal_N20", False, "region"),
                              ("h2_N20", False, "h2"), ("hinf_N20", False, "hinf")):
        design, spec = _specs(robust)[kind]
        seconds, status, _ = _time(design, plant, spec, repeat)
        out[f"{key}_s"] = round(seconds, 3)
        out[f"{key}_status"] = status
    out["lqr_N20_s"] = round(_lqr_baseline(plant), 5)
    out["ratio_robust_region_vs_lqr_N20"] = round(out["lmi_robust_N20_s"] / out["lqr_N20_s"], 1)
    return out


def main() -> None:
    out = {}
    print("LMI designs on trains (whole design with its numpy certificate, median of 3, one BLAS thread):")
    for n in (5, 10):
        plant = train(n)
        for robust in (False, True):
            for kind, (design, spec) in _specs(robust).items():
                seconds, status, d = _time(design, plant, spec, 3)
                label = f"{kind}_{'robust' if robust else 'nominal'}_N{n}"
                print(f"  N = {n:2d} ({plant.n_states:2d} states) {kind:>6} {'robust' if robust else 'nominal':>7}: "
                      f"{seconds:7.3f} s, {status}, {d.solver.iterations if d.solver else '-'} iterations")
                out[f"{label}_s"] = round(seconds, 3)
                out[f"{label}_status"] = status
    n20 = lmi_robust_N20()
    for key, value in n20.items():
        print(f"  {key}: {value}")
    out.update(n20)
    print(json.dumps(n20 | {"trains": out}))


if __name__ == "__main__":
    main()
