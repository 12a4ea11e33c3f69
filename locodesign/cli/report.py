"""``locodesign report DIR``: write report.md and report.html again from DIR/results.json.

No design is solved again: the report is rendered from what ``compare`` wrote
(results.json, timings.json if it is there, and the figures in DIR), through the
same code as ``compare`` (:func:`~locodesign.report.write.render_report`).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from ..errors import ProblemError

REQUIRED = ("open_loop", "designs", "problem")


def read_results(directory: Path) -> tuple[dict, dict | None]:
    """results.json (and timings.json, if present and readable) of ``directory``; bad input is a
    :class:`ProblemError` naming the file and what is wrong."""
    path = directory / "results.json"
    if not directory.is_dir():
        raise ProblemError("not a directory (give the --out directory of `locodesign compare`)", key="DIR",
                           file=str(directory))
    try:
        results = json.loads(path.read_text())
    except FileNotFoundError:
        raise ProblemError("no results.json here: write one with `locodesign compare PROBLEM --out DIR`",
                           key="results.json", file=str(directory)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ProblemError(f"cannot be read: {e}", key="results.json", file=str(path)) from None
    except json.JSONDecodeError as e:
        raise ProblemError(f"not JSON: {e.msg} at line {e.lineno}, column {e.colno}", key="results.json",
                           file=str(path)) from None
    if not isinstance(results, dict):
        raise ProblemError("expected a JSON object", key="results.json", file=str(path))
    for key in REQUIRED:
        if key not in results:
            hint = " (written by an older locodesign: run compare again)" if key == "problem" else ""
            raise ProblemError(f"missing{hint}", key=key, file=str(path))
    timings = None
    try:
        timings = json.loads((directory / "timings.json").read_text())
    except (OSError, ValueError):
        pass   # the solve times are optional in the report
    return results, timings if isinstance(timings, dict) else None


def run_report_command(args, console) -> int:
    """Render the report of ``args.directory`` again; both files are replaced or neither."""
    from ..report.text import console_text
    from ..report.write import render_report

    directory = Path(args.directory)
    results, timings = read_results(directory)
    with tempfile.TemporaryDirectory(prefix=".locodesign-report-", dir=directory) as tmp:
        staging = Path(tmp)
        for name in _figures(directory):   # the figures stay in DIR; the staging copy only links them
            (staging / name).symlink_to(directory.resolve() / name)
        try:
            written = render_report(staging, results, timings)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
            raise ProblemError(f"not a locodesign results file: {type(e).__name__}: {e}", key="results.json",
                               file=str(directory / "results.json")) from None
        for name in written:
            os.replace(staging / name, directory / name)
    console.print(f"wrote {', '.join(written)} to {console_text(str(directory))} (from results.json; "
                  "nothing designed again)")
    return 0


def _figures(directory: Path) -> list[str]:
    from ..report.write import FIGURES

    return [name for name in FIGURES if (directory / name).is_file()]
