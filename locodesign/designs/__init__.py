"""Design families, one module (or package) each; every design function is
``(plant, spec, box) -> Design`` and never prints, plots, reads files or imports pydantic.

:func:`run_design` dispatches through the spec's class: its ``design_function``
(see :mod:`locodesign.problem.specs`, the one registry of methods) names the
function, imported only when it runs, so that ``locodesign eig`` on the paper's
designs never imports cvxpy or casadi.
"""

from __future__ import annotations

from importlib import import_module

from ..design import Design
from ..model.plant import Plant
from ..model.uncertainty import Box
from ..threads import one_blas_thread


def design_function(spec):
    """The function that runs ``spec``: its class's ``design_function``, a callable or
    ``"module:function"`` relative to this package."""
    target = type(spec).design_function
    if getattr(spec, "method", None) == "mpc" and getattr(spec, "model", "linear") == "nonlinear":
        target = "nmpc:nmpc"   # issue 14: the nonlinear MPC, its own module
    if callable(target):
        return target
    if not isinstance(target, str) or ":" not in target:
        raise TypeError(f"{type(spec).__name__} names no design function")
    module, function = target.split(":")
    return getattr(import_module(f"{__name__}.{module}"), function)


@one_blas_thread
def run_design(plant: Plant, spec, box: Box | None = None) -> Design:
    """Run the design ``spec`` (a validated spec from :mod:`locodesign.problem`) on ``plant``.

    The arguments come in the order of every design function, ``(plant, spec, box)``.  A spec with
    an ``observer`` (a state-feedback design on the plant's sensors) gets its observer here
    (:func:`locodesign.designs.observers.with_observer`).

    Parameters
    ----------
    plant : Plant
        The model to design for.
    spec : DesignSpec
        The design's keys; its class says which function runs it.
    box : Box, optional
        The ``[uncertainty]`` box, for robust designs.

    Returns
    -------
    Design
    """
    observer = getattr(spec, "observer", None)
    if observer is None:
        return design_function(spec)(plant, spec, box)
    from dataclasses import replace

    from .observers import with_observer

    if plant.sensors is not None and not plant.sensors.sees_position(plant) and plant.n_units > 1:
        # Sensors blind to the position: design in the coordinates they see, lift K = K_z T.
        from ..model.sensors import RelativePlant

        relative = RelativePlant(plant)
        design = design_function(spec)(relative, spec, box)
        design = replace(design, plant=plant, K=None if design.K is None else relative.lift(design.K),
                         details=dict(design.details, designed_in="deflections and velocities"))
    else:
        design = design_function(spec)(plant, spec, box)
    return with_observer(design, observer)
