"""Boxes of uncertain parameters (mu, k), and uncertain loads: vertices, grids and samples.

Because ``A(mu, k)`` is affine in mu and k (see :meth:`Plant.affine_split`),
an LMI imposed at the four vertex matrices with one Lyapunov matrix holds on
the whole box.  ``A`` is not affine in the masses (they divide), so uncertain
loads (:class:`LoadRange`) are never covered by vertices: they are sampled, and
what holds for them is a sampled, probabilistic statement (:func:`clopper_pearson_lower`).  Grids and samples put the nominal point first, as do-mpc's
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
class LoadRange:
    """The mass of units ``first .. last`` (inclusive, from 0) anywhere in ``[low, high]`` kg:
    each unit its own mass (``each``, wagons loaded independently), or one mass for the block."""

    first: int
    last: int
    low: float
    high: float
    each: bool = True

    def __post_init__(self):
        if not 0 <= self.first <= self.last:
            raise ProblemError(f"units [{self.first}, {self.last}] is not a range of unit indices")
        if not 0 < self.low <= self.high:
            raise ProblemError(f"range [{self.low}, {self.high}] is not 0 < low <= high (kg)")


def sample_masses(nominal, loads, n: int, seed=0) -> np.ndarray:
    """``n`` trains' masses ``(n, N)``: the nominal masses, with every :class:`LoadRange` drawn
    uniformly from a seeded generator (a block's units alike unless ``each``).

    Examples
    --------
    >>> m = sample_masses([100.0, 25.0, 25.0], [LoadRange(1, 2, 20.0, 80.0, each=False)], 3, seed=1)
    >>> m.shape, bool(np.all(m[:, 0] == 100.0)), bool(np.all(m[:, 1] == m[:, 2]))
    ((3, 3), True, True)
    """
    rng = np.random.default_rng(seed)
    masses = np.tile(np.asarray(nominal, dtype=float), (n, 1))
    for load in loads:
        width = load.last - load.first + 1 if load.each else 1
        draw = rng.uniform(load.low, load.high, (n, width))
        masses[:, load.first:load.last + 1] = draw if load.each else np.repeat(draw, load.last - load.first + 1, 1)
    return masses


def clopper_pearson_lower(successes: int, trials: int, confidence: float = 0.95) -> float:
    """The one-sided Clopper-Pearson lower confidence bound of a success probability: with
    probability ``confidence`` over the sample, the true fraction is at least this.

    Examples
    --------
    >>> round(clopper_pearson_lower(100, 100), 4)   # all 100 met: at least 97.0 % with 95 % confidence
    0.9705
    >>> clopper_pearson_lower(0, 10)
    0.0
    """
    from scipy.stats import beta

    if trials <= 0 or successes <= 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, successes, trials - successes + 1))


def samples_for(epsilon: float, delta: float) -> int:
    """Samples that certify ``P(violation) <= epsilon`` with confidence ``1 - delta`` when none of
    them violates (Tempo, Calafiore and Dabbene, *Randomized Algorithms for Analysis and Control of
    Uncertain Systems*, the Chernoff-free bound ``n >= ln(1/delta) / ln(1/(1 - epsilon))``).

    Examples
    --------
    >>> samples_for(0.01, 0.05)
    299
    """
    return int(np.ceil(np.log(1.0 / delta) / np.log(1.0 / (1.0 - epsilon))))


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
    loads: tuple[LoadRange, ...] = ()

    @classmethod
    def from_bounds(cls, mu: tuple[float, float], k: tuple[float, float]) -> "Box":
        return cls(Interval(*map(float, mu)), Interval(*map(float, k)))

    def vertices(self) -> np.ndarray:
        """The 4 corners as rows ``(mu, k)``."""
        return np.array(list(product((self.mu.low, self.mu.high), (self.k.low, self.k.high))))

    def load_scenarios(self, nominal) -> list[np.ndarray]:
        """The trains robust designs are made for besides the nominal one: every load range at its
        low end (empty), and every one at its high end (loaded); none without loads.

        These are scenarios, not vertices: ``A`` is not affine in the masses, so what a robust
        design guarantees holds for these trains (over the whole (mu, k) box where its LMIs are
        affine there); every other load is sampled (``[sweep] trains``).
        """
        out = []
        for end in ("low", "high"):
            masses = np.array(nominal, dtype=float)
            for load in self.loads:
                masses[load.first:load.last + 1] = getattr(load, end)
            out.append(masses)
        return out if self.loads else []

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
