"""Run every design of a problem and evaluate it: the path problem -> Design -> Evaluation.

A design that raises (a solver crash, a NaN) does not stop the run: it comes
back as status ``"failed"`` with the error's words, and the others complete.
Bad input (:class:`~locodesign.errors.ProblemError`) does propagate: it is
the user's to fix, with exit status 2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from .design import Design
from .designs import run_design
from .designs.pole import open_loop
from .errors import ProblemError, numerical_errors
from .evaluate import Evaluation
from .notebook import dataframe, html_table
from .problem import Problem


@dataclass(frozen=True)
class RunResult:
    """The open loop and every design of one problem, evaluated."""

    problem: Problem
    open_loop: Evaluation
    evaluations: tuple[Evaluation, ...]

    @property
    def all_ok(self) -> bool:
        return all(ev.status == "ok" for ev in self.evaluations)

    def _comparison(self) -> tuple[list[str], list[list]]:
        """The report's comparison: one row per metric (in the report's order), one column per design."""
        from .report.tables import METRIC_LABELS

        present = [m for m in METRIC_LABELS if any(m in ev.metrics for ev in self.evaluations)]
        header = ["metric"] + [ev.name for ev in self.evaluations]
        rows = [["status"] + [ev.status for ev in self.evaluations],
                ["measures"] + [ev.design.measures if ev.design is not None else "-" for ev in self.evaluations]]
        for m in present:
            label, unit = METRIC_LABELS[m]
            rows.append([label + (f" ({unit})" if unit else "")] + [ev.metrics.get(m) for ev in self.evaluations])
        return header, rows

    def __repr__(self) -> str:
        name = getattr(self.problem, "path", None) or "problem"
        lines = [f"RunResult({str(name)!r}, {len(self.evaluations)} designs)"]
        lines += [f"  {ev!r}" for ev in self.evaluations]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        header, rows = self._comparison()
        return html_table(header, rows, "comparison (response metrics: docs/metrics.md)")

    def to_dataframe(self):
        """The comparison: index the metric keys of docs/metrics.md, one column per design (NaN where
        a design has no such metric); needs pandas."""
        keys = list(dict.fromkeys(m for ev in self.evaluations for m in ev.metrics))
        return dataframe({ev.name: [float(ev.metrics.get(m, float("nan"))) for m in keys] for ev in self.evaluations},
                         index=keys)


def design_all(problem: Problem, names: list[str] | None = None,
               on_design: Callable[[str], None] | None = None) -> list[Design]:
    """Run the named designs (default all), failures captured as status."""
    specs = [problem.design_spec(n) for n in names] if names else list(problem.designs)
    designs = []
    for spec in specs:
        if on_design:
            on_design(spec.name)
        designs.append(safe_design(spec, problem))
    return designs


def safe_design(spec, problem: Problem) -> Design:
    """One design; any crash other than bad input becomes status ``"failed"``."""
    index = problem.designs.index(spec)
    try:
        return run_design(problem.plant, spec, problem.box)
    except ProblemError as e:
        raise ProblemError(e.message, key=f"design[{index}]" + (f".{e.key}" if e.key else ""),
                           file=problem.path) from None
    except numerical_errors() as e:   # a solver that cannot compute this design: its status, not the end
        return Design(name=spec.name, method=spec.method, plant=problem.plant, status="failed",
                      message=f"{type(e).__name__}: {e}")


def run_problem(problem: Problem, names: list[str] | None = None, detail: bool = True,
                on_design: Callable[[str], None] | None = None,
                on_steps: Callable[[int, int], None] | None = None) -> RunResult:
    """Design and evaluate; ``detail=False`` skips responses (for ``eig``).

    ``on_design(text)`` is told what is being done ("designing NAME", "evaluating NAME");
    ``on_steps(done, total)`` counts the closed-loop steps of an MPC design's evaluation.
    """
    designs = design_all(problem, names, (lambda n: on_design(f"designing {n}")) if on_design else None)
    sim = problem.simulation
    kwargs = dict(x0=problem.x0, t_final=sim.t_final, band=sim.settling_band, dt=sim.dt, grade=sim.grade,
                  box=problem.box, train=getattr(problem, "train", None))
    ol = open_loop(problem.plant)
    if detail:
        from .evaluate import evaluate

        evaluations = []
        for d in designs:
            if on_design:
                on_design(f"evaluating {d.name}" + (" (closed-loop runs)" if d.controller is not None else ""))
            evaluations.append(_safe_evaluate(d, dict(kwargs, progress=on_steps)))
        evaluations = tuple(evaluations)
        return RunResult(problem, evaluate(ol, **dict(kwargs, box=None, progress=None, train=None)), evaluations)
    light = lambda d: Evaluation(name=d.name, method=d.method, status=d.status, K=d.K, modal=d.modal_table(), design=d)
    return RunResult(problem, light(ol), tuple(light(d) for d in designs))


def _safe_evaluate(design: Design, kwargs) -> Evaluation:
    from .evaluate import evaluate

    try:
        return evaluate(design, **kwargs)
    except numerical_errors() as e:   # a run that cannot be computed: the design's status
        reason = f"evaluation failed: {type(e).__name__}: {e}"
        # A design whose evaluation failed is not certified, whatever its own check said:
        # the certificate is kept as a record, marked failed with the reason.
        cert = design.certificate
        if cert is not None:
            cert = replace(cert, passed=False, notes=f"{reason}. {cert.notes}".strip())
        failed = replace(design, status="failed", certificate=cert, message=reason)
        return Evaluation(name=design.name, method=design.method, status="failed", K=design.K, modal=None,
                          design=failed)
