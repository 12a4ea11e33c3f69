"""The one dense check of a design over the [uncertainty] box: closed-loop eigenvalues in numpy.

Robust designs claim something for every (mu, k) of the box; their
certificates check it independently of the solver on the same point set: the
four vertices, a ``DENSE_SIDE x DENSE_SIDE`` grid and ``DENSE_RANDOM`` seeded
random points.  The certificate's notes say which (:attr:`BoxCheck.described`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ProblemError

DENSE_SIDE = 41
DENSE_RANDOM = 2000
DENSE_SEED = 1


@dataclass(frozen=True)
class BoxCheck:
    """The worst score over the checked points, where it is, and what was checked."""

    worst: float
    mu: float
    k: float
    points: int
    n_side: int
    n_random: int
    seed: int

    @property
    def described(self) -> str:
        return (f"the 4 vertices, a {self.n_side}x{self.n_side} grid and {self.n_random} random points "
                f"(seed {self.seed}) of the box")

    def as_dict(self, metric: str) -> dict:
        """The worst case as the ``worst_case`` detail of every robust design:
        ``{metric, value, mu, k, points}`` (docs/metrics.md)."""
        return {"metric": metric, "value": self.worst, "mu": self.mu, "k": self.k, "points": self.points}


def dense_box_check(plant, K: np.ndarray | None, box, score: Callable[[np.ndarray], np.ndarray],
                    n_side: int = DENSE_SIDE, n_random: int = DENSE_RANDOM, seed: int = DENSE_SEED,
                    closed_loop: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> BoxCheck:
    """``score(eigenvalues) -> (points,)`` (larger is worse) of ``A(mu, k) - B K`` over the box.

    Parameters
    ----------
    plant : Plant
    K : ndarray or None
        The gain, ``u = -K x`` (None with ``closed_loop``).
    box : Box
    score : callable
        From the eigenvalues, shape (points, n), one number per point: e.g. the spectral
        abscissa, or the worst region margin (:meth:`locodesign.model.region.Region.margin`).
    closed_loop : callable, optional
        ``(mu, k) -> (points, n, n)`` closed-loop state matrices, for a loop that one fixed
        ``A - B K`` does not describe (a static gain on a coupler-force sensor, whose row
        ``C_y(k)`` moves with k); replaces ``A(mu, k) - B K``.
    """
    pts = np.vstack([box.vertices(), box.dense_points(n_side, n_random, seed)])
    if closed_loop is None:
        A_cl = plant.A_at(pts[:, 0], pts[:, 1]) - (plant.B @ K)[None]
    else:
        A_cl = closed_loop(pts[:, 0], pts[:, 1])
    eig = np.linalg.eigvals(A_cl)
    values = np.asarray(score(eig), dtype=float)
    i = int(np.argmax(values))
    return BoxCheck(float(values[i]), float(pts[i, 0]), float(pts[i, 1]), len(pts), n_side, n_random, seed)


def load_plants(plant, box) -> list:
    """The nominal train and its load scenarios; a load on a powered unit would change B, which
    the LMIs take as fixed, so it is refused."""
    powered = set(plant.powered)
    for load in box.loads:
        if powered & set(range(load.first, load.last + 1)):
            raise ProblemError(f"units [{load.first}, {load.last}] include a powered unit: LMI designs take "
                               "uncertain loads on unpowered units only (B is fixed)", key="uncertainty.mass")
    return [plant] + [plant.with_parameters(masses=m) for m in box.load_scenarios(plant.masses)]
