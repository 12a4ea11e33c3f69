"""The ``locodesign`` command line.

Exit status: 0 done; 1 done, but a design was infeasible or failed (its
status is in the output); 2 bad input, with one line on stderr starting
``error:`` that names the file, the key and what is wrong.  Output
directories are written completely or not at all: files go to a temporary
directory first and are moved into place at the end.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .errors import ProblemError

EXIT_OK, EXIT_DESIGN_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors are bad input too: one line, status 2
        raise ProblemError(message, key=self.prog.split()[-1])


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="locodesign", description="Design and compare controllers for a locomotive and its train.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("eig", help="print the modal table (eigenvalue, damping, frequency) of each design")
    p.add_argument("problem")
    p.add_argument("--design", action="append", help="only this design (repeatable)")
    p.add_argument("--json", action="store_true", help="print results.json-style objects instead of tables")
    p.add_argument("--digits", type=int, default=3, help="significant digits (default 3, as the paper)")

    p = sub.add_parser("compare", help="design, evaluate and report every design of a problem")
    p.add_argument("problem")
    p.add_argument("--out", required=True, help="directory for results.json, report.md, report.html, figures")
    p.add_argument("--design", action="append", help="only this design (repeatable)")

    p = sub.add_parser("mpc", help="run an MPC design in closed loop")
    p.add_argument("problem")
    p.add_argument("--design", help="the MPC design (default: the first)")
    p.add_argument("--json", dest="json_file", help="write the closed-loop run to this file")
    p.add_argument("--mu", type=float, help="simulate on a plant with this mu (model mismatch)")
    p.add_argument("--k", type=float, help="simulate on a plant with this k (model mismatch)")

    p = sub.add_parser("sweep", help="robustness sweep of every design over the [sweep] grid of mu and k")
    p.add_argument("problem")
    p.add_argument("--out", required=True)
    p.add_argument("--design", action="append")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the cores)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler")
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return _COMMANDS[args.command](args)
    except ProblemError as e:
        print(f"error: {e.one_line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def _load(path: str):
    from .problem import load_problem

    try:
        return load_problem(path)
    except ProblemError as e:
        raise e if e.file else e.in_file(path)


def _console():
    from rich.console import Console

    console = Console(highlight=False)
    if not console.is_terminal:   # piped or captured: do not squeeze tables into 80 columns
        console = Console(highlight=False, width=160)
    return console


def cmd_eig(args) -> int:
    from .report.results import dumps, results_dict
    from .runner import run_problem

    problem = _load(args.problem)
    result = run_problem(problem, args.design, detail=False)
    if args.json:
        print(dumps(results_dict(result.open_loop, list(result.evaluations), with_metrics=False)))
    else:
        from .report.terminal import print_modal_tables

        print_modal_tables(_console(), result, args.digits)
    return EXIT_OK if result.all_ok else EXIT_DESIGN_FAILED


def cmd_compare(args) -> int:
    from .report.terminal import print_comparison
    from .runner import run_problem
    from .report.write import write_compare

    problem = _load(args.problem)
    console = _console()
    with console.status("designing") as status:
        result = run_problem(problem, args.design, on_design=status.update)
        robustness = []
        if problem.sweep is not None:
            from .sweep import robustness_summary

            status.update("robustness over the [sweep] grid")
            robustness = robustness_summary(problem, result.evaluations)
    with publish(args.out) as tmp:
        written = write_compare(result, tmp, robustness=robustness)
    print_comparison(console, result)
    console.print(f"wrote {', '.join(written)} to {args.out}")
    return EXIT_OK if result.all_ok else EXIT_DESIGN_FAILED


def cmd_mpc(args) -> int:
    from .mpc_cli import run_mpc_command

    return run_mpc_command(args, _load(args.problem), _console())


def cmd_sweep(args) -> int:
    from .sweep_cli import run_sweep_command

    return run_sweep_command(args, _load(args.problem), _console())


_COMMANDS = {"eig": cmd_eig, "compare": cmd_compare, "mpc": cmd_mpc, "sweep": cmd_sweep}


class publish:
    """Context manager: a temporary directory whose files move into ``out`` on success only."""

    def __init__(self, out: str):
        self.out = Path(out)

    def __enter__(self) -> Path:
        if self.out.exists() and not self.out.is_dir():
            raise ProblemError("exists and is not a directory", key="--out", file=str(self.out))
        parent = self.out.resolve().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", dir=parent))
        except OSError as e:
            raise ProblemError(f"cannot write there: {e.strerror}", key="--out", file=str(self.out)) from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.out.mkdir(exist_ok=True)
            for f in sorted(self.tmp.iterdir()):
                os.replace(f, self.out / f.name)
        shutil.rmtree(self.tmp, ignore_errors=True)
        return False


if __name__ == "__main__":
    sys.exit(main())
