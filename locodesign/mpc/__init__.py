"""Model predictive control with traction / braking force limits.

- :mod:`.qp` builds the condensed QP in numpy, once: every backend solves the
  same ``min 1/2 w'Hw + (G theta)'w`` s.t. ``lbx <= w <= ubx``,
  ``lba(theta) <= A w <= uba(theta)``, with ``theta = [x, F_prev, 1]``;
- :mod:`.backends` solves it with CasADi (``conic`` + DAQP) or CVXPY (DPP
  parameters + Clarabel), and checks every solution;
- :mod:`.closed_loop` runs a controller on the continuous plant.
"""
