"""The disturbance observer of offset-free MPC.

The speed task's model carries an unknown constant force ``d`` on every unit
(:func:`locodesign.mpc.qp.speed_task`).  With the task state measured, each
sample gives a direct reading of it: the part of the one-step prediction
error that the disturbance directions explain (least squares),

    r_k = Ed^+ (z_k - Ad z_{k-1} - Bd F_{k-1}),

and the estimate follows that reading through a first-order filter with time
constant ``tau``: ``d_k = d_{k-1} + a (r_k - d_{k-1})``, ``a = 1 - exp(-dt/tau)``.
In steady state the reading is exact for every scenario model (a constant
state is explained by the disturbance alone, whatever mu and k the model
has), so each scenario's target, and with it the MPC, becomes offset-free.
The filter keeps the transient mismatch of a wrong model from reaching the
target at full strength.
"""

from __future__ import annotations

import numpy as np


class DisturbanceObserver:
    """One filtered least-squares disturbance estimate per scenario model (mutable run state).

    Parameters
    ----------
    models : list of (Ad, Bd, Ed)
        The discrete task model of every scenario (:func:`locodesign.mpc.qp.task_model`).
    T : ndarray
        Task coordinates ``z = T x``.
    dt, tau : float
        Sample time and filter time constant, s.
    """

    def __init__(self, models, T: np.ndarray, dt: float, tau: float):
        self.models = [(Ad, Bd, np.linalg.pinv(Ed)) for Ad, Bd, Ed in models]
        self.T = T
        self.gain = 1.0 - np.exp(-dt / tau)
        self.n = models[0][2].shape[1]
        self.reset()

    def reset(self) -> None:
        self.estimate = np.zeros((len(self.models), self.n))
        self._last = None      # (z, F) of the previous sample, once a force was applied there
        self._z = None

    def update(self, x) -> np.ndarray:
        """Take the state measured now; returns the estimates, one row per scenario (N each)."""
        z = self.T @ np.asarray(x, dtype=float)
        if self._last is not None:
            z_prev, F_prev = self._last
            for j, (Ad, Bd, Ed_pinv) in enumerate(self.models):
                reading = Ed_pinv @ (z - Ad @ z_prev - Bd @ F_prev)
                self.estimate[j] += self.gain * (reading - self.estimate[j])
        self._z = z
        return self.estimate

    def applied(self, F) -> None:
        """The force applied from the sample of the last :meth:`update` to the next one."""
        self._last = (self._z, np.asarray(F, dtype=float))
