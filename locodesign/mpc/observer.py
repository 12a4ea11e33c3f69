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

    def update(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Take the state measured now; returns it with the estimates, one row per scenario (N each)."""
        z = self.T @ np.asarray(x, dtype=float)
        if self._last is not None:
            z_prev, F_prev = self._last
            for j, (Ad, Bd, Ed_pinv) in enumerate(self.models):
                reading = Ed_pinv @ (z - Ad @ z_prev - Bd @ F_prev)
                self.estimate[j] += self.gain * (reading - self.estimate[j])
        self._z = z
        return np.asarray(x, dtype=float), self.estimate

    def applied(self, F) -> None:
        """The force applied from the sample of the last :meth:`update` to the next one."""
        self._last = (self._z, np.asarray(F, dtype=float))


class KalmanEstimator:
    """The state (and the disturbance) of MPC from the plant's sensors: a steady-state Kalman filter
    per scenario model (mutable run state).

    The filter runs on the task coordinates ``z = T x`` augmented with the disturbance of
    offset-free tracking, ``xi = [z; d]``, ``xi+ = [[Ad, Ed D], [0, I]] xi + [Bd; 0] F``,
    ``y = C_y T^+ z + noise``.  With sensors, the disturbance has one component per measured
    output (Pannocchia & Rawlings 2003: as many as the measurements keeps the model detectable
    and the measured outputs offset-free): the first is a uniform pull on the train (a force on
    every unit in proportion to its mass, N in all: a grade, a wrong mu), the next ones a force
    on the engine, on the second unit, ...  Noise: the process noise ``q`` on every unit, a random
    walk of the disturbance (``q`` per second), the sensor noise ``V``, sampled at ``dt``.
    The estimate starts at zero (the controller does not know where the plant starts).
    """

    def __init__(self, policy, sensors):
        from scipy.linalg import solve_discrete_are

        plant = policy.model_plant
        dt = policy.dt
        task = policy.task
        self.T_pinv = np.linalg.pinv(task.T)
        C_y = sensors.C(plant)
        Cz = C_y @ self.T_pinv
        n_z, p = task.T.shape[0], C_y.shape[0]
        offset_free = policy.observer_time_constant is not None and task.n_disturbances > 0
        self.basis = disturbance_basis(plant, p) if offset_free else np.zeros((plant.n_units, 0))
        nd = self.basis.shape[1]
        self.filters = []
        for pc in policy.pieces:
            Ed = pc.Ed @ self.basis if nd else np.zeros((n_z, 0))
            Phi = np.block([[pc.Ad, Ed], [np.zeros((nd, n_z)), np.eye(nd)]])
            Gamma = np.vstack([pc.Bd, np.zeros((nd, pc.Bd.shape[1]))])
            Ca = np.hstack([Cz, np.zeros((p, nd))])
            E_z = task.T @ plant.force_input
            W = dt * sensors.process_noise * np.block([[E_z @ E_z.T, np.zeros((n_z, nd))],
                                                       [np.zeros((nd, n_z)), np.eye(nd)]])
            V = sensors.V / dt
            P = solve_discrete_are(Phi.T, Ca.T, W + 1e-12 * np.eye(len(W)), V)
            L = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + V)
            self.filters.append((Phi, Gamma, Ca, L))
        self.C_y = C_y
        self.n_z, self.nd = n_z, nd
        self.reset()

    def reset(self) -> None:
        self.predicted = [np.zeros(self.n_z + self.nd) for _ in self.filters]
        self._current = None

    def update(self, x) -> tuple[np.ndarray, np.ndarray | None]:
        """Take the sensors' reading of the plant now; returns the state estimate (nominal model, as a
        full state) and each scenario's disturbance estimate (one force per unit)."""
        y = self.C_y @ np.asarray(x, dtype=float)
        self._current = []
        for (Phi, Gamma, Ca, L), xi in zip(self.filters, self.predicted):
            self._current.append(xi + L @ (y - Ca @ xi))
        z = self._current[0][: self.n_z]
        d = np.array([self.basis @ xi[self.n_z:] for xi in self._current]) if self.nd else None
        return self.T_pinv @ z, d

    def applied(self, F) -> None:
        """The force applied from now to the next sample: predict every filter one step."""
        F = np.asarray(F, dtype=float)
        self.predicted = [Phi @ xi + Gamma @ F for (Phi, Gamma, _, _), xi in zip(self.filters, self._current)]


def disturbance_basis(plant, count: int) -> np.ndarray:
    """``count`` disturbance directions (columns: a force on each unit, N): a pull on the whole train in
    proportion to the masses, then a force on the engine, on the second unit, ... (see KalmanEstimator)."""
    masses = np.asarray(plant.masses)
    columns = [masses / masses.sum()]
    for i in range(min(count, plant.n_units + 1) - 1):
        e = np.zeros(plant.n_units)
        e[i] = 1.0
        columns.append(e)
    return np.column_stack(columns[:count])
