"""problems/heavy-haul.toml: 50 units, three locomotives, coupler force limits (issue 13).

The closed-loop runs come from `locodesign mpc --json` (the task from rest to v_ref on the
nominal train); the forces are checked here against the file's limits, and every coupler's
force is written here from the train's parameters, k (x_j - x_j+1) + c (v_j - v_j+1).
"""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from locodesign.cli import main

FILE = Path(__file__).parents[1] / "problems" / "heavy-haul.toml"
SPEC = tomllib.loads(FILE.read_text())
K_COUPLER, C_COUPLER = SPEC["plant"]["k"], SPEC["plant"]["coupler_damping"]
TENSION, COMPRESSION = 2.5e5, -2e5                       # the MPC's coupler_force_max / _min


def run(tmp_path, design):
    out = tmp_path / f"{design}.json"
    assert main(["mpc", str(FILE), "--design", design, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    x = np.asarray(data["x"])
    forces = K_COUPLER * (x[:, 0:-2:2] - x[:, 2::2]) + C_COUPLER * (x[:, 1:-2:2] - x[:, 3::2])
    return data, np.asarray(data["F"], dtype=float), forces


@pytest.mark.slow
def test_robust_mpc_holds_the_force_and_coupler_limits_where_clipped_lqr_exceeds_them(tmp_path):
    mpc, F, couplers = run(tmp_path, "speed-mpc-robust")
    assert mpc["failed_step"] is None and mpc["coupler_excess"] <= 1e-6 and couplers.shape[1] == 49
    assert np.all(F <= 3e5 + 1e-6) and np.all(F >= -2e5 - 1e-6)                 # every step, every locomotive
    assert couplers.max() <= TENSION + 1e-6 and couplers.min() >= COMPRESSION + -1e-6
    assert abs(np.asarray(mpc["x"])[-1, 1] - 2.0) < 0.02 * 2.0                  # and it reached v_ref
    _, F_clip, clipped = run(tmp_path, "speed-lqr-clipped")
    assert np.all(np.abs(F_clip) <= 3e5 + 1e-6)
    # Clipped LQR has no coupler limit: its compression passes 200 kN by more than 50 kN.
    assert clipped.min() < COMPRESSION - 5e4 and clipped.max() > TENSION
