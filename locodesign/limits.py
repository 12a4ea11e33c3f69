"""Caps on every size a problem file or the command line can make large.

Each cap bounds memory or time before any work starts: input beyond it is
refused as bad input (exit 2) with the key and the cap named.  Sizes that
locodesign chooses itself (the sample grids of responses and metrics) are
bounded by the caps at the end of this module whatever the poles are.  The
caps are listed in docs/usage.md ("Limits"); change them here only.
"""

from __future__ import annotations

# -- the problem file -----------------------------------------------------------------
MAX_FILE_BYTES = 1 << 20          # a problem file (the largest shipped one has 4 KB)
MAX_LIST_LENGTH = 1000            # entries of any array in a problem file
MAX_TEXT_LENGTH = 500             # characters of any string (design names, outputs, poles)
MAX_DESIGNS = 100                 # [[design]] entries
MAX_UNITS = 100                   # units of a train (200 states; bench/designs.py goes that far)
MAX_POLE_MAGNITUDE = 1e6          # |s| of a requested pole, 1/s
MAX_MAGNITUDE = 1e12              # |x| of any number (but seeds): beyond it float64 cannot resolve the slow modes

# -- runs ---------------------------------------------------------------------------------
MAX_RESPONSE_SAMPLES = 20_000     # plotted samples of a response; t_final / [simulation] dt
MAX_CLOSED_LOOP_STEPS = 10_000    # t_final / dt of an MPC design's closed-loop run
MAX_HORIZON = 300                 # MPC prediction horizon, samples
MAX_ROUTE_SECONDS = 1000.0        # [route] t_max: a continuous run's 0.05-s samples stay within MAX_RESPONSE_SAMPLES
# One dense QP per step, its cost growing with the square of its size (horizon x scenarios):
# steps x (horizon x scenarios)^2 of one closed-loop run.  Measured 0.1-0.3 us per unit, so at
# most about a minute; the costliest shipped design (speed-mpc-robust) is 1.2e8, 18 s.
MAX_MPC_WORK = 2e8

# -- sweeps -------------------------------------------------------------------------------
MAX_SWEEP_POINTS = 1_000_000      # grid + samples (modal metrics: about 1 s per 10^6 points and design)
MAX_RESPONSE_SWEEP_POINTS = 50_000   # points x linear designs with responses = true (about 1.5 ms each)
MAX_CLOSED_LOOP_SWEEP_POINTS = 1_000  # points x MPC designs (three closed-loop runs each, about 0.25 s)
MAX_CLOSED_LOOP_SWEEP_WORK = 1.5e9    # points x MAX_MPC_WORK units of each MPC design (bench's 8 x 8: 9.6e7)
MAX_WORKERS = 64                  # --workers: local worker processes

# -- sizes locodesign picks itself -----------------------------------------------------------
MAX_METRIC_SAMPLES = 400_000      # samples of the metric horizon (fewer for large trains, below)
METRIC_SAMPLE_VALUES = 20_000_000  # samples x states of the metric grid (160 MB of float64)
MAX_ERROR_CHARS = 300             # characters of the message of one ``error:`` line


def metric_samples(n_states: int) -> int:
    """Samples of the metric grid for a model with ``n_states`` states (bounded in memory)."""
    return max(1000, min(MAX_METRIC_SAMPLES, METRIC_SAMPLE_VALUES // max(1, n_states)))
