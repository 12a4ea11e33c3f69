"""Pole regions: a half-plane, a disk and a conic sector, and their intersection.

``Re s <= -alpha``; ``|s + disk_center| <= max_frequency``; damping
``-cos(angle s) >= min_damping`` (the sector ``|Im s| <= -Re s tan(theta)``,
``cos(theta) = min_damping``).  Any of them may be absent.  The same region
drives the LMI designs (Chilali & Gahinet 1996), robust-place and sweeps, and
:meth:`Region.margin` checks poles against it in numpy, independently of any solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ProblemError

REGION_TOL = 1e-9   # 1/s: how far outside its region a computed pole may sit and still count as inside (roundoff)


@dataclass(frozen=True)
class Region:
    """An LMI region; ``None`` fields are absent."""

    alpha: float | None = None
    min_damping: float | None = None
    max_frequency: float | None = None
    disk_center: float = 0.0

    @classmethod
    def from_spec(cls, spec) -> "Region":
        region = cls(getattr(spec, "alpha", None), getattr(spec, "min_damping", None),
                     getattr(spec, "max_frequency", None), getattr(spec, "disk_center", 0.0) or 0.0)
        region.check_not_empty()
        return region

    @property
    def empty_spec(self) -> bool:
        return self.alpha is None and self.min_damping is None and self.max_frequency is None

    def check_not_empty(self) -> None:
        """Refuse a region that has no point: the disk's leftmost point is
        ``-(disk_center + max_frequency)``, which must reach ``Re s <= -alpha``."""
        if self.max_frequency is not None and self.alpha is not None:
            if self.alpha >= self.disk_center + self.max_frequency:
                raise ProblemError(f"empty region: alpha = {self.alpha:g} (Re s <= -alpha) misses the disk |s + {self.disk_center:g}| "
                                   f"<= {self.max_frequency:g}", key="alpha")

    def margin(self, poles) -> np.ndarray:
        """Per pole, the largest violation of any constraint (<= 0 means inside).

        Each is a signed distance in 1/s to the constraint's boundary: the
        half-plane ``Re s + alpha``, the disk ``|s + q| - r`` and the sector's
        edge ``|Im s| cos(theta) + Re s sin(theta)``.
        """
        s = np.asarray(poles, dtype=complex)
        parts = [s.real] if self.empty_spec else []   # no keys: the open left half-plane
        if self.alpha is not None:
            parts.append(s.real + self.alpha)
        if self.max_frequency is not None:
            parts.append(np.abs(s + self.disk_center) - self.max_frequency)
        if self.min_damping is not None:
            theta = np.arccos(self.min_damping)
            parts.append(np.cos(theta) * np.abs(s.imag) + np.sin(theta) * s.real)
        return np.max(np.stack(parts), axis=0)

    def describe(self) -> str:
        parts = []
        if self.alpha is not None:
            parts.append(f"Re s <= -{self.alpha:g}")
        if self.min_damping is not None:
            parts.append(f"damping >= {self.min_damping:g}")
        if self.max_frequency is not None:
            parts.append(f"|s + {self.disk_center:g}| <= {self.max_frequency:g}" if self.disk_center
                         else f"|s| <= {self.max_frequency:g}")
        return ", ".join(parts) or "open left half-plane"
