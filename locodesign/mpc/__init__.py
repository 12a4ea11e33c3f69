"""Model predictive control with traction / braking force limits.

- :mod:`.qp` builds the condensed QP in numpy, once: every backend solves the
  same ``min 1/2 w'Hw + (G theta)'w`` s.t. ``lbx <= w <= ubx``,
  ``lba(theta) <= A w <= uba(theta)``, with ``theta = [x, F_prev, 1, d]``;
- :mod:`.observer` estimates the unknown constant forces of offset-free tracking;
- :mod:`.backends` solves the QP (DAQP's workspace, CasADi ``conic`` + DAQP,
  CVXPY, Clarabel) and checks every answer;
- :mod:`.controller` is one run's controller: solve, check, recover;
- :mod:`.policy` is the frozen built MPC that makes a controller per run;
- :mod:`.closed_loop` runs a controller on the continuous plant.
"""
