"""Output directories and files: checked before any work, written whole or not at all.

``--out DIR`` is refused up front (exit 2) when it is empty, the filesystem
root or the home directory, an existing file, a place that cannot be written
(the check creates and removes a probe file there, which is what a read-only
mount or a missing permission refuses), or when an entry with one of the
names locodesign writes is in the way and is not a file.

The files are assembled in a temporary directory (inside DIR when it exists,
so the final moves stay on one filesystem; beside it otherwise) and moved in
when the run succeeds.  Files of an earlier run of ours (the names in
:data:`OWN_FILES`) are removed then, so DIR never mixes two runs.  On any
failure, Ctrl-C included, the temporary directory is removed and DIR is
untouched.
"""

from __future__ import annotations

import fnmatch
import os
import shutil
import tempfile
from pathlib import Path

from ..errors import ProblemError

# Everything `compare` and `sweep` write; a later run replaces all of it.
OWN_FILES = ("results.json", "report.md", "report.html", "timings.json", "impulse.png", "initial.png", "step.png",
             "each_design.png", "coupler_forces.png", "bode.png", "root_locus.png", "poles.png", "route.png",
             "route_each.png", "sweep.json", "sweep.npz", "sweep.md", "sweep.html", "sweep_*.png")


def is_own_file(name: str) -> bool:
    """Whether ``name`` is one of the files locodesign writes into an output directory."""
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in OWN_FILES)


def _refuse(what: str, out: str) -> ProblemError:
    return ProblemError(what, key="--out", file=out or None)


def _probe(directory: Path, out: str, key: str = "--out") -> None:
    """Create and remove a file in ``directory``: the one honest test that it can be written."""
    try:
        fd, name = tempfile.mkstemp(prefix=".locodesign-probe-", dir=directory)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise ProblemError(f"cannot write in {directory}: {e.strerror}", key=key, file=out) from None


def check_out(out: str) -> Path:
    """Refuse an output directory that cannot (or must not) receive a run's files.

    Parameters
    ----------
    out : str
        The ``--out`` argument as given (it need not exist yet).

    Returns
    -------
    Path
        The directory as given.

    Raises
    ------
    ProblemError
        Naming ``--out`` and what is wrong.
    """
    if not out or not out.strip():
        raise _refuse("is empty; name a directory for the outputs", out)
    path = Path(out)
    resolved = path.resolve()
    if resolved == Path(resolved.anchor):
        raise _refuse("is the filesystem root; name a directory of its own for the outputs", out)
    if resolved == Path.home().resolve():
        raise _refuse("is the home directory; name a directory of its own for the outputs", out)
    if path.exists() and not path.is_dir():
        raise _refuse("exists and is not a directory", out)
    if path.is_dir():
        for entry in os.scandir(path):
            if is_own_file(entry.name) and not (entry.is_file() or entry.is_symlink()):
                raise _refuse(f"{entry.name} is in the way: a directory where locodesign writes a file", out)
        _probe(path, out)
    else:
        ancestor = _existing_ancestor(resolved)
        if not ancestor.is_dir():
            raise _refuse(f"{ancestor} is not a directory", out)
        _probe(ancestor, out)
    return path


def _existing_ancestor(path: Path) -> Path:
    ancestor = path.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    return ancestor


def check_file_target(target: str, key: str) -> Path:
    """Refuse, before any work, a file target that cannot be written (``mpc --json FILE``).

    Parameters
    ----------
    target : str
        The file to be written (it need not exist yet).
    key : str
        The option that named it, for the error line.

    Returns
    -------
    Path

    Raises
    ------
    ProblemError
        When ``target`` is empty, a directory, not a regular file, or in a
        directory that is missing or cannot be written.
    """
    path = Path(target)
    if not target or path.is_dir():
        raise ProblemError("is a directory, expected a file name" if target else "is empty", key=key,
                           file=target or None)
    if path.exists() and not path.is_file():
        raise ProblemError("exists and is not a regular file", key=key, file=target)
    if not path.resolve().parent.is_dir():
        raise ProblemError("is not a file in an existing directory", key=key, file=target)
    _probe(path.resolve().parent, target, key)
    return path


def write_file(target: str, text: str, key: str) -> None:
    """Write ``text`` to ``target`` whole: a temporary file beside it, then one rename.

    Raises
    ------
    ProblemError
        Naming ``key`` and the system's words, when the file cannot be written.
    """
    path = Path(target)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.resolve().parent)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        raise ProblemError(f"cannot write: {e.strerror}", key=key, file=target) from None
    finally:
        if tmp is not None:
            os.unlink(tmp)


class publish:
    """Context manager: a temporary directory whose files move into ``out`` on success only.

    ``out`` is checked on entry (:func:`check_out`), so enter it before any work.
    """

    def __init__(self, out: str):
        self.out_text = out
        self.out = Path(out)

    def __enter__(self) -> Path:
        check_out(self.out_text)
        self.existed = self.out.is_dir()
        # Missing parents are made only on success: a failed run leaves no empty directories.
        where = self.out if self.existed else _existing_ancestor(self.out.resolve())
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name or 'out'}.", dir=where))
        except OSError as e:
            raise _refuse(f"cannot write there: {e.strerror}", self.out_text) from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._move_in()
        finally:
            if self.tmp is not None:
                shutil.rmtree(self.tmp, ignore_errors=True)
        return False

    def _move_in(self) -> None:
        try:
            if not self.existed and not self.out.exists():
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(self.tmp, 0o777 & ~umask)   # mkdtemp's 0700 is for the temporary directory only
                self.out.parent.mkdir(parents=True, exist_ok=True)
                os.rename(self.tmp, self.out)         # one step: the directory appears complete
                self.tmp = None
                return
            for entry in os.scandir(self.out):
                if is_own_file(entry.name) and (entry.is_file() or entry.is_symlink()):
                    os.unlink(entry.path)
            for f in sorted(self.tmp.iterdir()):
                os.replace(f, self.out / f.name)
        except OSError as e:
            raise _refuse(f"cannot move the outputs in: {e.strerror}", self.out_text) from None
