"""Design families, one module each; every design function is
``(plant, spec, box) -> Design`` and never prints, plots or reads files.

:func:`run_design` dispatches on ``spec.method`` and imports the family's
module only when it is needed, so that ``locodesign eig`` on the paper's
designs never imports cvxpy or casadi.
"""

from __future__ import annotations

from importlib import import_module

from ..design import Design
from ..model.plant import Plant
from ..model.uncertainty import Box

_FAMILY = {
    "open-loop": ("pole", "open_loop"),
    "output-feedback": ("pole", "output_feedback"),
    "place": ("pole", "place"),
    "robust-place": ("robust_place", "robust_place"),
    "lqr": ("lqr", "lqr"),
    "lmi-region": ("lmi", "lmi_region"),
    "h2": ("lmi", "h2"),
    "hinf": ("lmi", "hinf"),
    "mpc": ("mpc", "mpc"),
}


def run_design(spec, plant: Plant, box: Box | None = None) -> Design:
    """Run the design ``spec`` (a validated spec from :mod:`locodesign.problem`)."""
    module, function = _FAMILY[spec.method]
    return getattr(import_module(f"{__name__}.{module}"), function)(plant, spec, box)
