"""What a locomotive measures: the sensors, their noise, and the coordinates they can see.

A locomotive measures its own speed (``v1``) and at best the force in its
draft gear (``coupler_force1``); odometry gives a position (``x1``).  Speeds
and coupler forces cannot see the train's absolute position -- the rigid-body
mode ``A r = 0`` -- so (A, C) is not detectable from them and no observer of
the full state exists.  Controllers built on such sensors work in the
coordinates the sensors do see, ``z = T x = [deflections, velocities]``
(:attr:`~locodesign.model.plant.Plant.relative_coordinates`), which have a
closed model ``z' = A_z z + B_z u``; this requires their state feedback not to
use the position either (``K r = 0``).

Noise model (continuous white noise, intensities as spectral densities):
``process_noise`` ``q`` (N^2 s) is a force on every unit, ``w = E n``; each
sensor ``i`` has ``sensor_noise[i]`` (unit^2 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ProblemError

SEES_TOL = 1e-12    # relative: a row with |C r| below this does not see the position


@dataclass(frozen=True)
class Sensors:
    """The measured outputs and their noise.

    Attributes
    ----------
    measured : tuple of str
        Output names (:meth:`~locodesign.model.plant.Plant.output_matrix`): ``v<i>``, ``x<i>``,
        ``deflection<j>``, ``coupler_force<j>``.
    sensor_noise : tuple of float
        White-noise intensity of each measured output, unit^2 s (> 0; default 1e-4 each).
    process_noise : float
        White-noise intensity of the force on every unit, N^2 s.
    """

    measured: tuple[str, ...]
    sensor_noise: tuple[float, ...] | None = None
    process_noise: float = 1.0

    def __post_init__(self):
        measured = tuple(self.measured)
        noise = np.full(len(measured), 1e-4) if self.sensor_noise is None else np.asarray(self.sensor_noise, float)
        if not measured:
            raise ProblemError("at least one measured output", key="sensors.measured")
        if noise.shape != (len(measured),):
            raise ProblemError(f"has {noise.size} entries, expected {len(measured)} (one per measured output)",
                               key="sensors.sensor_noise")
        if not np.all(noise > 0):
            raise ProblemError("every sensor needs a positive noise intensity (a Kalman filter divides by it)",
                               key="sensors.sensor_noise")
        if not self.process_noise > 0:
            raise ProblemError("must be > 0", key="sensors.process_noise")
        object.__setattr__(self, "measured", measured)
        object.__setattr__(self, "sensor_noise", tuple(float(v) for v in noise))
        object.__setattr__(self, "process_noise", float(self.process_noise))

    def C(self, plant) -> np.ndarray:
        """``y = C x`` on ``plant`` (a coupler force depends on the plant's k)."""
        return plant.sensor_matrix(self.measured)

    @property
    def V(self) -> np.ndarray:
        """Sensor-noise intensity matrix (diagonal)."""
        return np.diag(np.asarray(self.sensor_noise))

    def W(self, plant) -> np.ndarray:
        """Process-noise intensity on the state: ``E (q I) E'``."""
        E = plant.force_input
        return self.process_noise * E @ E.T

    def sees_position(self, plant) -> bool:
        """Whether some sensor sees the train's absolute position (the rigid-body mode)."""
        C = self.C(plant)
        return bool(np.abs(C @ plant.rigid_direction).max() > SEES_TOL * max(1.0, np.abs(C).max()))


def uses_position(plant, K: np.ndarray) -> bool:
    """Whether a state feedback ``u = -K x`` acts on the train's absolute position (``K r != 0``)."""
    K = np.atleast_2d(K)
    return bool(np.abs(K @ plant.rigid_direction).max() > SEES_TOL * max(1.0, np.abs(K).max()))


@dataclass(frozen=True)
class Coordinates:
    """The coordinates an output-feedback controller works in: the full state, or ``z = T x``."""

    T: np.ndarray          # z = T x
    T_pinv: np.ndarray     # x = T^+ z (up to the rigid-body position)
    relative: bool

    @classmethod
    def for_sensors(cls, plant, sensors: Sensors) -> "Coordinates":
        """Full state where a sensor sees the position, relative coordinates where none does."""
        if sensors.sees_position(plant) or plant.n_units == 1:
            n = plant.n_states
            return cls(np.eye(n), np.eye(n), False)
        T = np.asarray(plant.relative_coordinates)
        return cls(T, np.linalg.pinv(T), True)

    def model(self, plant, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A_z, B_z, C_z, E_z)``: the plant, its sensors and its force input in these coordinates."""
        A = self.T @ plant.A @ self.T_pinv
        return A, self.T @ plant.B, C @ self.T_pinv, self.T @ plant.force_input


class RelativePlant:
    """The plant in the coordinates its position-blind sensors see, ``z = T x = [deflections, velocities]``.

    It offers what the design functions use of a :class:`~locodesign.model.plant.Plant`
    (``A``, ``B``, ``A_at``, ``affine_split``, ``output_matrix``, ``force_input``, sizes and
    names), so that any state-feedback design runs on it unchanged; its gain ``K_z`` is
    the gain ``K = K_z T`` of the full plant, which leaves the train's position free
    (``K r = 0``): the rigid-body mode stays at 0 and nothing needs to measure it.
    """

    def __init__(self, plant):
        self.full = plant
        self.T = np.asarray(plant.relative_coordinates)
        self.T_pinv = np.linalg.pinv(self.T)

    def _z(self, M):
        return self.T @ np.asarray(M) @ self.T_pinv

    def __getattr__(self, name):   # masses, powered, mu, g, k, stiffness, sensors, n_units, n_inputs, ...
        return getattr(self.full, name)

    @property
    def A(self) -> np.ndarray:
        return self._z(self.full.A)

    @property
    def B(self) -> np.ndarray:
        return self.T @ self.full.B

    @property
    def n_states(self) -> int:
        return self.T.shape[0]

    @property
    def state_names(self) -> tuple[str, ...]:
        n = self.full.n_units
        return tuple(f"d{j + 1}" for j in range(n - 1)) + tuple(f"v{i + 1}" for i in range(n))

    @property
    def force_input(self) -> np.ndarray:
        return self.T @ self.full.force_input

    @property
    def deflection_matrix(self) -> np.ndarray:
        return np.eye(self.n_states)[: self.full.n_units - 1]

    @property
    def C(self) -> np.ndarray:
        return self.output_matrix("v1")

    def A_at(self, mu, k) -> np.ndarray:
        return np.einsum("ij,...jk,kl->...il", self.T, self.full.A_at(mu, k), self.T_pinv)

    def affine_split(self):
        return tuple(self._z(M) for M in self.full.affine_split())

    def output_matrix(self, output: str) -> np.ndarray:
        from ..errors import ProblemError

        C = np.asarray(self.full.output_matrix(output))
        if np.abs(C @ self.full.rigid_direction).max() > SEES_TOL * max(1.0, np.abs(C).max()):
            raise ProblemError(f"{output!r} sees the train's absolute position, which these sensors do not")
        return C @ self.T_pinv

    def with_parameters(self, mu=None, k=None) -> "RelativePlant":
        return RelativePlant(self.full.with_parameters(mu=mu, k=k))

    def lift(self, K_z: np.ndarray) -> np.ndarray:
        """The full plant's gain ``K = K_z T`` of a gain on z."""
        return np.asarray(K_z) @ self.T
