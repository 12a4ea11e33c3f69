"""The ``locodesign`` command line.

Exit status: 0 done; 1 done, but a design was infeasible or failed (its
status is in the output); 2 bad input, with one line on stderr starting
``error:`` that names the file, the key and what is wrong.  Output
directories are checked before any work and written completely or not at
all (:mod:`locodesign.cli.output`).  Numerical warnings are not printed: what
they mean (a nan, an overflow) ends up in a design's status and message.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings

from .. import limits
from ..errors import ProblemError, clip
from .output import publish

EXIT_OK, EXIT_DESIGN_FAILED, EXIT_BAD_INPUT = 0, 1, 2
EXIT_INTERNAL = 70   # a bug (BSD's EX_SOFTWARE): one line too, but never mistaken for bad input


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors are bad input too: one line, status 2
        raise ProblemError(message, key=self.prog.split()[-1])


def _digits(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 17:
        raise argparse.ArgumentTypeError(f"must be 1 to 17 significant digits, got {value}")
    return value


def _positive_finite(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and 0 < value <= limits.MAX_MAGNITUDE):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 and at most {limits.MAX_MAGNITUDE:g}, "
                                         f"got {clip(text, 40)}")
    return value


def _workers(text: str) -> int:
    value = int(text)
    if not 1 <= value <= limits.MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"must be 1 to {limits.MAX_WORKERS}, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (its errors are bad input: one line, exit 2)."""
    parser = _Parser(prog="locodesign", description="Design and compare controllers for a locomotive and its train.")
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"locodesign {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("eig", help="print the modal table (eigenvalue, damping, frequency) of each design")
    p.add_argument("problem")
    p.add_argument("--design", action="append", help="only this design (repeatable)")
    p.add_argument("--json", action="store_true", help="print results.json-style objects instead of tables")
    p.add_argument("--digits", type=_digits, default=3, help="significant digits, 1 to 17 (default 3, as the paper)")

    p = sub.add_parser("compare", help="design, evaluate and report every design of a problem")
    p.add_argument("problem")
    p.add_argument("--out", required=True, help="directory for results.json, report.md, report.html, figures")
    p.add_argument("--design", action="append", help="only this design (repeatable)")

    p = sub.add_parser("mpc", help="run an MPC design in closed loop")
    p.add_argument("problem")
    p.add_argument("--design", help="the MPC design (default: the first)")
    p.add_argument("--json", dest="json_file", help="write the closed-loop run to this file")
    p.add_argument("--mu", type=_positive_finite, help="simulate on a plant with this mu (model mismatch)")
    p.add_argument("--k", type=_positive_finite, help="simulate on a plant with this k (model mismatch)")

    p = sub.add_parser("sweep", help="robustness sweep of every design over the [sweep] grid of mu and k")
    p.add_argument("problem")
    p.add_argument("--out", required=True)
    p.add_argument("--design", action="append")
    p.add_argument("--workers", type=_workers, default=None, help="local worker processes (default: the cores)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler, tcp://host:port")

    p = sub.add_parser("report", help="write report.md and report.html again from DIR/results.json (no designing)")
    p.add_argument("directory", metavar="DIR", help="an --out directory of `locodesign compare`")
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, ``kill``, a CI runner): unwound like Ctrl-C, so that the output
    directory's staging area is removed and DIR stays as it was."""


def _raise_terminated(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status (see the module doc)."""
    import signal

    import numpy as np

    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:   # not the main thread (a library caller): leave signals alone
        previous = None
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            args = build_parser().parse_args(argv)
            return _COMMANDS[args.command](args)
    except ProblemError as e:
        print(f"error: {e.one_line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Terminated:
        print("error: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`locodesign eig --json | head`): what it read is what it wanted.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except Exception as e:  # noqa: BLE001 - a bug still gets one line, not a traceback
        print(f"error: internal error, please report it: {clip(f'{type(e).__name__}: {e}', limits.MAX_ERROR_CHARS)}",
              file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _load(path: str):
    from ..problem import load_problem

    try:
        return load_problem(path)
    except ProblemError as e:
        raise e if e.file else e.in_file(path)


def _console():
    from rich.console import Console

    console = Console(highlight=False)
    if not console.is_terminal:   # piped or captured (a log): long lines rather than squeezed tables
        console = Console(highlight=False, width=240)
    return console


def cmd_eig(args) -> int:
    """``locodesign eig``: the modal tables (or their JSON) of every design; the exit status."""
    from ..report.results import dumps, results_dict
    from ..runner import run_problem

    problem = _load(args.problem)
    result = run_problem(problem, args.design, detail=False)
    if args.json:
        print(dumps(results_dict(result.open_loop, list(result.evaluations), with_metrics=False)))
    else:
        from ..report.terminal import print_modal_tables

        print_modal_tables(_console(), result, args.digits)
    return EXIT_OK if result.all_ok else EXIT_DESIGN_FAILED


def cmd_compare(args) -> int:
    """``locodesign compare``: design, evaluate, write the report into ``--out``; the exit status."""
    from ..report.terminal import print_comparison
    from ..report.text import console_text
    from ..runner import run_problem
    from ..report.write import write_compare

    console = _console()
    with publish(args.out) as tmp:   # --out is checked here, before any work
        problem = _load(args.problem)
        if args.design:
            for name in args.design:
                problem.design_spec(name)
        from .progress import Progress

        n_designs = len(args.design) if args.design else len(problem.designs)
        with Progress("compare", total=2 * n_designs + (problem.sweep is not None) + 1) as progress:
            result = run_problem(problem, args.design, on_design=progress.phase, on_steps=progress.within)
            robustness = []
            if problem.sweep is not None:
                from ..sweep import robustness_summary

                progress.phase("robustness over the [sweep] grid")
                robustness = robustness_summary(problem, result.evaluations)
            progress.phase("writing the report and its figures")
            written = write_compare(result, tmp, robustness=robustness)
    print_comparison(console, result)
    console.print(f"wrote {', '.join(written)} to {console_text(args.out)}")
    if not any(ev.status == "ok" for ev in result.evaluations):
        console.print("no design is ok: the report shows the open loop and every design's status and reason")
        return EXIT_DESIGN_FAILED
    return EXIT_OK if result.all_ok else EXIT_DESIGN_FAILED


def cmd_mpc(args) -> int:
    """``locodesign mpc``: one MPC design in closed loop (:mod:`.mpc`); the exit status."""
    from .mpc import run_mpc_command

    return run_mpc_command(args, _load(args.problem), _console())


def cmd_sweep(args) -> int:
    """``locodesign sweep``: the robustness sweep (:mod:`.sweep`); the exit status."""
    from .output import check_out
    from .sweep import run_sweep_command

    check_out(args.out)   # before any work; run_sweep_command publishes into it
    return run_sweep_command(args, _load(args.problem), _console())


def cmd_report(args) -> int:
    """``locodesign report DIR``: the report again from results.json (:mod:`.report`); the exit status."""
    from .report import run_report_command

    return run_report_command(args, _console())


_COMMANDS = {"eig": cmd_eig, "compare": cmd_compare, "mpc": cmd_mpc, "sweep": cmd_sweep, "report": cmd_report}


if __name__ == "__main__":
    sys.exit(main())
