"""Nonlinear MPC of the speed task as a :class:`~locodesign.design.Design` (``mpc`` with ``model = "nonlinear"``).

The design is the linear speed-task MPC of the same keys (:func:`locodesign.designs.mpc.mpc`,
backend daqp: its gain K is what the modal table shows, its certificate its check) with
the controller replaced by :class:`locodesign.mpc.nmpc.NmpcPolicy`, which predicts with the
nonlinear train (over a route: its grade, limits, Davis law and slack couplers).
"""

from __future__ import annotations

import time
from dataclasses import replace

from ..design import SolverInfo
from ..errors import ProblemError
from ..model.plant import Plant


def nmpc(plant: Plant, spec, box=None):
    """Build the nonlinear MPC of ``spec`` (the speed task; full state measured; not robust)."""
    from ..mpc.nmpc import NmpcPolicy
    from .mpc import mpc

    if spec.v_ref is None:
        raise ProblemError('model = "nonlinear" drives the speed task: give v_ref', key="v_ref")
    if spec.robust:
        raise ProblemError('model = "nonlinear" has no scenarios: robust = true needs the linear model', key="robust")
    if plant.sensors is not None:
        raise ProblemError('model = "nonlinear" needs the full state: it has no estimator for [sensors]', key="model")
    start = time.perf_counter()
    linear = mpc(plant, spec.model_copy(update={"model": "linear", "backend": "daqp"}), box)
    if not linear.ok:
        return linear
    policy = NmpcPolicy(linear.controller, plant, spec.velocity_weight, spec.deflection_weight)
    policy.solver()   # the NLP of the plant's own train; a route run builds its route's on first use
    solver = SolverInfo("CasADi nlpsol + IPOPT (multiple shooting, RK4 per sample), warm-started", "built", None,
                        None, time.perf_counter() - start)
    details = dict(linear.details, model="nonlinear")
    return replace(linear, controller=policy, solver=solver, details=details)
