"""Boxes of uncertain parameters (mu, k): vertices, grids and samples.

Because ``A(mu, k)`` is affine in mu and k (see :meth:`Plant.affine_split`),
an LMI imposed at the four vertex matrices with one Lyapunov matrix holds on
the whole box.  Grids and samples put the nominal point first, as do-mpc's
scenario trees do, so index 0 is always the model the design was made for.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from ..errors import ProblemError


@dataclass(frozen=True)
class Interval:
    """A closed interval ``[low, high]`` of one parameter."""

    low: float
    high: float

    def __post_init__(self):
        if not self.low <= self.high:
            raise ProblemError(f"lower bound {self.low} exceeds upper bound {self.high}")

    @property
    def center(self) -> float:
        return 0.5 * (self.low + self.high)



@dataclass(frozen=True)
class Box:
    """The box ``mu in [mu.low, mu.high]``, ``k in [k.low, k.high]``.

    Examples
    --------
    >>> Box(Interval(0.001, 0.01), Interval(2.5, 10.0)).vertices().tolist()
    [[0.001, 2.5], [0.001, 10.0], [0.01, 2.5], [0.01, 10.0]]
    """

    mu: Interval
    k: Interval

    @classmethod
    def from_bounds(cls, mu: tuple[float, float], k: tuple[float, float]) -> "Box":
        return cls(Interval(*map(float, mu)), Interval(*map(float, k)))

    def vertices(self) -> np.ndarray:
        """The 4 corners as rows ``(mu, k)``."""
        return np.array(list(product((self.mu.low, self.mu.high), (self.k.low, self.k.high))))

    def grid(self, n_mu: int, n_k: int) -> tuple[np.ndarray, np.ndarray]:
        """Axis values of a uniform ``n_mu x n_k`` grid (endpoints included)."""
        return np.linspace(self.mu.low, self.mu.high, n_mu), np.linspace(self.k.low, self.k.high, n_k)

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` uniform random points ``(mu, k)`` from a seeded generator."""
        rng = np.random.default_rng(seed)
        return np.column_stack([rng.uniform(self.mu.low, self.mu.high, n), rng.uniform(self.k.low, self.k.high, n)])

    def dense_points(self, n_side: int = 21, n_random: int = 0, seed: int = 0) -> np.ndarray:
        """Grid points plus random points: the independent check of a robust design."""
        mus, ks = self.grid(n_side, n_side)
        pts = np.array(list(product(mus, ks)))
        if n_random:
            pts = np.vstack([pts, self.sample(n_random, seed)])
        return pts
