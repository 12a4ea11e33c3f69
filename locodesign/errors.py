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
        """The message as ``file: key: what is wrong`` on one line."""
        parts = [p for p in (self.file, self.key) if p]
        text = " ".join(self.message.split())
        return ": ".join(parts + [text])

    def in_file(self, file: str) -> "ProblemError":
        """The same error, attributed to ``file``."""
        return ProblemError(self.message, key=self.key, file=file)


class DesignError(LocodesignError):
    """A design cannot be run (not merely infeasible): e.g. a missing box."""
