"""locodesign: design, compare and stress-test controllers for a locomotive and its train.

The feedback convention is ``u = -K x``; the state is ``[x1, v1, x2, v2, ...]``.

>>> import locodesign as ld
>>> ld.Plant.paper().A.shape
(4, 4)
"""

from .design import Certificate, Design, SolverInfo
from .designs import run_design
from .errors import DesignError, ProblemError
from .evaluate import Evaluation, evaluate
from .analysis.modal import ModalTable, modal_table
from .model.plant import Plant
from .problem import Problem, load_problem
from .model.uncertainty import Box, Interval

__version__ = "0.1.0"


__all__ = ["Box", "Certificate", "Design", "DesignError", "Evaluation", "Interval", "ModalTable", "Plant", "Problem",
           "ProblemError", "SolverInfo", "evaluate", "load_problem", "modal_table", "run_design"]
