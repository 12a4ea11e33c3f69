"""The exceptions locodesign raises.

Bad input is a :class:`ProblemError` (a ``ValueError``) that carries the file
and the key path, so the command line can print one line naming both.  A
design that cannot run at all raises :class:`DesignError`; a design that runs
and finds its specification infeasible is *not* an exception but a status on
the returned :class:`~locodesign.design.Design`.
"""

from __future__ import annotations


class LocodesignError(Exception):
    """Base class of every error locodesign raises on purpose."""


class ProblemError(LocodesignError, ValueError):
    """A problem file (or a spec built in Python) is malformed or non-physical.

    Parameters
    ----------
    message : str
        What is wrong and what was expected.
    key : str, optional
        Dotted key path inside the problem, e.g. ``"design[2].R"``.
    file : str, optional
        The problem file's path, when the spec came from a file.
    """

    def __init__(self, message: str, key: str | None = None, file: str | None = None):
        self.message = message
        self.key = key
        self.file = file
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """The message as ``file: key: what is wrong`` on one line of bounded length.

        Every part may come from the user (a path, a TOML key, a value echoed in
        the message), so each is put on one line and clipped.
        """
        from .limits import MAX_ERROR_CHARS

        limits = ((self.file, 200), (self.key, 120), (self.message, MAX_ERROR_CHARS))
        return ": ".join(clip(part, n) for part, n in limits if part)

    def in_file(self, file: str) -> "ProblemError":
        """The same error, attributed to ``file``."""
        return ProblemError(self.message, key=self.key, file=file)


def clip(text, n: int) -> str:
    """``text`` on one line (runs of whitespace become one space), at most ``n`` characters.

    Examples
    --------
    >>> clip("a\\nb  c", 10), clip("x" * 20, 8)
    ('a b c', 'xxxxx...')
    """
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: max(0, n - 3)] + "..."


class DesignError(LocodesignError):
    """A design cannot be run (not merely infeasible): e.g. a missing box."""


def numerical_errors() -> tuple[type[BaseException], ...]:
    """What a solver or a numerical routine raises when a design or a run cannot be computed:
    :class:`DesignError`, ``ValueError`` (numpy's ``LinAlgError`` among them), ``ArithmeticError``,
    ``RuntimeError`` (CasADi's), and the solver errors of CVXPY when CVXPY is loaded.  A design or
    a sweep point that raises one of these ends with status "failed" and the error's words;
    anything else is a bug, and reaches the command line's internal-error line.
    """
    import sys

    errors: tuple[type[BaseException], ...] = (DesignError, ValueError, ArithmeticError, RuntimeError)
    cvxpy = sys.modules.get("cvxpy")
    if cvxpy is not None:
        errors += (cvxpy.error.SolverError, cvxpy.error.DCPError)
    return errors
