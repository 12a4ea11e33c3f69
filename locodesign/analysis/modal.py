"""The modal table: eigenvalue, damping, frequency, as MATLAB's ``damp``.

Conventions (MATLAB ``damp``): natural frequency ``wn = |s|``, damping
``zeta = -cos(angle(s))`` (so an unstable real pole has -1, a stable real
pole +1), a discrete pole ``z`` is mapped through ``s = log(z)/dt``, rows are
sorted by frequency and a conjugate pair lists ``+imag`` first.

A rigid-body (integrator) mode -- the train's position -- is an exact zero
eigenvalue that roundoff turns into a tiny number.  It is labelled
``"rigid-body"``, shown as exactly 0 and has no damping (``nan``, ``null`` in
JSON), rather than the meaningless damping 1 of a roundoff-sized real
number.  A pole is rigid-body only when both hold: ``|s|`` is below
:func:`rigid_tolerance`, and it is among the :func:`rigid_modes` smallest,
the number of exact zeros the matrix has by its structure (its generalised
null space, from singular values relative to its norm).  So a huge gain,
which makes the tolerance large, cannot relabel a slow genuine mode (the car
swinging at 0.45 rad/s behind a pinned engine) as rigid-body.  The table's
data and its printed form come from the same arrays, so they cannot disagree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..notebook import dataframe, html_table, number_text

RIGID_BODY = "rigid-body"
REAL = "real"
OSCILLATORY = "oscillatory"


def rigid_tolerance(A: np.ndarray) -> float:
    """|s| below which a continuous pole of ``A`` counts as rigid-body.

    A defective zero eigenvalue (a double integrator, as the train without
    friction) is computed as about ``sqrt(eps) |A|`` ~ 1e-8 |A|, so the
    tolerance sits above that; a real mode of 1e-7 1/s (a time constant of
    four months) is rigid for every purpose here.
    """
    return 1e-7 * max(1.0, float(np.linalg.norm(A, 1)))


RIGID_RANK_TOL = 1e-12   # singular values below this times ||M||_2 are exact zeros blurred by roundoff


def rigid_modes(M: np.ndarray) -> int:
    """How many zero eigenvalues ``M`` has by its structure (algebraic multiplicity).

    The generalised null space is grown one Jordan level at a time --
    ``null(M^(j+1)) = {x : M x in null(M^j)}``, the null space of ``P M`` with
    ``P`` the projector off ``null(M^j)`` -- each level from the singular
    values of a matrix of M's own scale, so no power of M is formed.

    Examples
    --------
    >>> from locodesign import Plant
    >>> rigid_modes(Plant.paper().A), rigid_modes(Plant.paper().with_parameters(mu=0.0).A)
    (1, 2)
    """
    M = np.asarray(M, dtype=float)
    n = len(M)
    if not np.all(np.isfinite(M)):
        return 0
    scale = np.linalg.norm(M, 2)
    if scale == 0:
        return n
    basis = np.zeros((n, 0))
    while basis.shape[1] < n:
        _, sv, vt = np.linalg.svd((np.eye(n) - basis @ basis.T) @ M)
        null = vt[sv <= RIGID_RANK_TOL * scale].T
        if null.shape[1] <= basis.shape[1]:
            break
        basis = null
    return basis.shape[1]


@dataclass(frozen=True)
class ModalTable:
    """Poles with their damping, frequency and kind, sorted by frequency.

    Attributes
    ----------
    poles : ndarray of complex
        Continuous-time poles ``s`` (rad/s); rigid-body modes are exactly 0.
    damping : ndarray
        ``-cos(angle(s))``; ``nan`` for rigid-body modes.
    frequency : ndarray
        ``|s|`` in rad/s.
    kind : tuple of str
        ``"rigid-body"``, ``"real"`` or ``"oscillatory"`` per row.
    z : ndarray of complex or None
        The discrete poles the table came from, when ``dt`` was given.
    dt : float or None
    origin : tuple of str or None
        With a dynamic controller: ``"plant"`` or ``"controller"`` per row, where the
        mode's eigenvector mostly lives.
    """

    poles: np.ndarray
    damping: np.ndarray
    frequency: np.ndarray
    kind: tuple[str, ...]
    z: np.ndarray | None = None
    dt: float | None = None
    origin: tuple[str, ...] | None = None

    def __post_init__(self):
        for name in ("poles", "damping", "frequency", "z"):
            value = getattr(self, name)
            if value is not None:
                value = np.array(value)
                value.setflags(write=False)
                object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.poles)

    @property
    def moving(self) -> np.ndarray:
        """Mask of the modes that are not rigid-body."""
        return np.array([k != RIGID_BODY for k in self.kind], dtype=bool)

    @property
    def rigid_body_modes(self) -> int:
        return int(np.sum(~self.moving))

    @property
    def spectral_abscissa(self) -> float:
        """Largest real part over the non-rigid modes (``nan`` if there are none)."""
        moving = self.poles[self.moving]
        return float(moving.real.max()) if len(moving) else float("nan")

    @property
    def min_damping(self) -> float:
        """Smallest damping over the non-rigid modes."""
        moving = self.damping[self.moving]
        return float(moving.min()) if len(moving) else float("nan")

    def _text_rows(self) -> tuple[list[str], list[list]]:
        header = ["eigenvalue", "damping", "frequency (rad/s)", "mode"] + (["origin"] if self.origin else [])
        rows = []
        for i, (s, d, w, k) in enumerate(zip(self.poles, self.damping, self.frequency, self.kind)):
            s = complex(s)
            text = number_text(s.real) if s.imag == 0 else \
                f"{number_text(s.real)} {'+' if s.imag > 0 else '-'} {number_text(abs(s.imag))}i"
            rows.append([text, "-" if k == RIGID_BODY else number_text(float(d)), number_text(float(w)), k]
                        + ([self.origin[i]] if self.origin else []))
        return header, rows

    def __repr__(self) -> str:
        header, rows = self._text_rows()
        widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
        line = lambda cells: "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))
        return "\n".join(["ModalTable(" + (f"dt={self.dt:g}" if self.dt else "continuous") + ")", line(header)]
                         + [line(r) for r in rows])

    def _repr_html_(self) -> str:
        header, rows = self._text_rows()
        return html_table(header, rows, "modal table" + (f" (sampled, dt = {self.dt:g} s)" if self.dt else ""))

    def to_dataframe(self):
        """One row per mode: ``eigenvalue`` (complex), ``damping``, ``frequency``, ``kind``
        (and ``origin``); needs pandas."""
        data = {"eigenvalue": np.asarray(self.poles, dtype=complex), "damping": np.asarray(self.damping),
                "frequency": np.asarray(self.frequency), "kind": list(self.kind)}
        if self.origin:
            data["origin"] = list(self.origin)
        return dataframe(data)

    def rows(self) -> list[dict]:
        """One dict per row: ``real, imag, damping, frequency, kind`` (and ``origin`` with a
        dynamic controller), JSON-ready."""
        rows = [
            {"real": float(s.real), "imag": float(s.imag),
             "damping": None if np.isnan(d) else float(d), "frequency": float(w), "kind": k}
            for s, d, w, k in zip(self.poles, self.damping, self.frequency, self.kind)
        ]
        for row, origin in zip(rows, self.origin or ()):
            row["origin"] = origin
        return rows


def matrix_modal_table(A: np.ndarray) -> ModalTable:
    """The table of a continuous state matrix: its eigenvalues, with rigid-body
    modes judged by :func:`rigid_tolerance` and :func:`rigid_modes` of ``A``."""
    return modal_table(np.linalg.eigvals(A), tol=rigid_tolerance(A), rigid=rigid_modes(A))


def modal_table(poles, dt: float | None = None, tol: float | None = None, rigid: int | None = None) -> ModalTable:
    """The MATLAB-``damp`` table of a set of poles.

    Parameters
    ----------
    poles : array_like of complex
        Eigenvalues (continuous, or discrete when ``dt`` is given).
    dt : float, optional
        Sample time in s; discrete poles are mapped by ``s = log(z)/dt``.
    tol : float, optional
        ``|s|`` below which a mode is rigid-body (default 1e-7, see :func:`rigid_tolerance`).
    rigid : int, optional
        At most this many poles (the smallest ``|s|``) are rigid-body: the
        structural count of :func:`rigid_modes` (default: no limit).

    Returns
    -------
    ModalTable

    Examples
    --------
    >>> t = modal_table([-1.0, 0.5, -0.1 + 1j, -0.1 - 1j])
    >>> t.damping.round(4).tolist(), t.kind
    ([-1.0, 1.0, 0.0995, 0.0995], ('real', 'real', 'oscillatory', 'oscillatory'))
    """
    z = None
    poles = np.asarray(poles, dtype=complex).ravel()
    if dt is not None:
        z = poles
        poles = np.log(poles.astype(complex)) / dt
    tol = 1e-7 if tol is None else tol
    frequency = np.abs(poles)
    count = rigid
    rigid = frequency < tol
    if count is not None:
        smallest = np.zeros(len(poles), dtype=bool)
        smallest[np.argsort(frequency, kind="stable")[:max(0, count)]] = True
        rigid = rigid & smallest
    # Clean roundoff: a real pole carries a zero imaginary part exactly.
    s = np.where(np.abs(poles.imag) <= 1e-12 * np.maximum(frequency, 1e-300), poles.real + 0j, poles)
    s = np.where(rigid, 0j, s)
    frequency = np.where(rigid, 0.0, frequency)
    with np.errstate(invalid="ignore"):
        damping = np.where(rigid, np.nan, -np.cos(np.angle(s)))
    kind = np.where(rigid, RIGID_BODY, np.where(s.imag != 0, OSCILLATORY, REAL))
    # Sort by frequency, then +imag before -imag within a pair (as the paper prints).
    order = np.lexsort((-s.imag, np.round(frequency, 12)))
    return ModalTable(s[order], damping[order], frequency[order], tuple(kind[order].tolist()),
                      None if z is None else z[order], dt)
