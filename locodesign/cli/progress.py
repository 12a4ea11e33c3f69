"""Progress of long work, on stderr: a bar in a terminal, plain lines in a log.

In a terminal (stderr is a TTY) a rich bar shows what is being done, the
count and an estimate of the time left, and disappears when the work ends.
Anywhere else (CI, a pipe, a log file) every phase is one line with the time
since the start, and counts within a phase are printed at most once per
``interval`` seconds (and always the last), so a log shows where a long run
spends its time without drowning in lines::

    [   0.0 s] designing mpc-casadi (1/16)
    [  12.4 s] sweep: 12/40 chunks
"""

from __future__ import annotations

import sys
import time


class Progress:
    """Report phases and counts of one command's work.

    Parameters
    ----------
    title : str
        What the whole command does, shown before the counts ("compare", "sweep").
    total : int, optional
        Number of units of work (phases or chunks), if known.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    interactive : bool, optional
        Force the terminal bar (True) or log lines (False); default: whether ``stream`` is a TTY.
    interval : float
        Least seconds between two count lines in log mode.
    """

    def __init__(self, title: str, total: int | None = None, stream=None, interactive: bool | None = None,
                 unit: str = "", interval: float = 1.0):
        self.title, self.total, self.unit, self.interval = title, total, unit, interval
        self.stream = stream or sys.stderr
        self.interactive = self.stream.isatty() if interactive is None else interactive
        self.start = time.monotonic()
        self._last_line = -float("inf")
        self._done = 0
        self._bar = self._task = None
        self._phase = ""

    def __enter__(self) -> "Progress":
        if self.interactive:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TimeRemainingColumn(),
                                     console=Console(file=self.stream), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.title, total=self.total)
        return self

    def __exit__(self, *exc) -> bool:
        if self._bar is not None:
            self._bar.__exit__(*exc)
        return False

    def _line(self, text: str) -> None:
        self.stream.write(f"[{time.monotonic() - self.start:8.1f} s] {text}\n")
        self.stream.flush()
        self._last_line = time.monotonic()

    def phase(self, text: str, advance: bool = True) -> None:
        """A new phase of the work ("designing NAME"); counts one unit of ``total`` when ``advance``."""
        count = f" ({self._done + 1}/{self.total})" if self.total and advance else ""
        self._phase = text
        if self._bar is not None:
            from ..report.text import console_text

            self._bar.update(self._task, description=f"{self.title}: {console_text(text)}",
                             completed=self._done)
        else:
            self._line(f"{text}{count}")
        if advance:
            self._done += 1

    def update(self, done: int, total: int | None = None) -> None:
        """``done`` of ``total`` units within the work (chunks, steps)."""
        if total is not None:
            self.total = total
        self._done = done
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=self.total)
        elif done == self.total or time.monotonic() - self._last_line >= self.interval:
            of = f"/{self.total}" if self.total else ""
            self._line(f"{self.title}: {done}{of}{' ' + self.unit if self.unit else ''}")

    def within(self, done: int, total: int, unit: str = "steps") -> None:
        """Counts inside the current phase (the closed-loop steps of an evaluation): in a log at most
        one line per ``interval``, and the last; in a terminal, in the bar's description."""
        if self._bar is not None:
            from ..report.text import console_text

            self._bar.update(self._task, description=f"{self.title}: {console_text(self._phase)} "
                                                     f"{done}/{total} {unit}")
        elif done == total or time.monotonic() - self._last_line >= self.interval:
            self._line(f"  {self._phase}: {done}/{total} {unit}")
