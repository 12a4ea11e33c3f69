"""One closed-loop run's controller: the QP solved each step, checked, and recovered when it fails.

Recovery follows industrial MPC practice.  Each step tries the backend's
solvers in turn -- the primary one, a cold retry where the primary keeps a
warm start, then Clarabel -- and takes the first answer that passes the
independent check (:func:`locodesign.mpc.backends.check`).  A *hard*
deflection limit that no move can meet any more (a model that was wrong
about the coupler) is then relaxed for this step: the same QP with the limit
soft (its exact penalty), so the controller keeps pulling the coupler back
instead of giving up; such steps are counted as softened (at the start the
hard limit is the user's: a start that cannot meet it stops the run).  Coupler
force limits go the other way: soft in the QP, and a step whose answer uses a
coupler slack solves the QP again with them hard, taking that answer where it
is feasible (counted as hardened), so the soft limit is exactly the hard one
whenever the hard one can be met.  If no solver finds
a move, the step applies the *shifted plan*: the next move of the last
accepted move sequence, clipped to the force and rate limits, for at most the
horizon.  Only a start with no plan to fall back on, or a plan used up, stops
the run, and then with every solver's words.

The controller is mutable run state (warm starts, the disturbance estimate,
the plan); the frozen design holds the :class:`~locodesign.mpc.policy.MpcPolicy`
that makes a fresh one for every run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .backends import check

SHIFTED_PLAN = "shifted plan"
SOFTENED = "softened limit"
HARDENED = "coupler limits hard"
SLACK_ACTIVE = 1e-9   # a coupler slack above this (scaled: 1 is the largest coupler force scale) tries the hard QP


@dataclass(frozen=True)
class StepResult:
    """One sample: the applied move (N, one per powered unit; None if the run stops here),
    the words of what produced it, which solver (or the shifted plan) it came from, the
    iterations and seconds spent in solvers, and the checked violation of the QP's rows."""

    F: np.ndarray | None
    status: str
    source: str
    iterations: int
    solve_time: float
    violation: float
    recovered: bool = False
    softened: bool = False
    hardened: bool = False

    @property
    def ok(self) -> bool:
        return self.F is not None

    @property
    def fallback(self) -> bool:
        return self.source == SHIFTED_PLAN


class MpcController:
    """The MPC of a policy for one run (see the module doc).

    Parameters
    ----------
    policy : MpcPolicy
    solvers : list, optional
        The attempts in order (default: the policy's backend chain); tests pass
        a failing solver here to exercise the recovery.
    """

    def __init__(self, policy, solvers=None):
        self.policy = policy
        self.qp = policy.qp
        self.solvers = list(solvers) if solvers is not None else policy.solver_chain()
        self._softened_solvers = policy.softened_chain()
        self._hardened_solvers = policy.hardened_chain()
        for solver in self.solvers + self._softened_solvers + self._hardened_solvers:
            solver.reset()
        self.observer = policy.new_observer()
        self.F_prev = np.zeros(self.qp.n_inputs)
        self._plan = None
        self._plan_age = 0

    def step(self, x) -> StepResult:
        qp = self.qp
        d = None
        if self.observer is not None:   # with sensors, x becomes the estimate
            x, d = self.observer.update(x)
        theta = qp.theta(x, self.F_prev, d)
        g = qp.G @ theta
        lba, uba = qp.bounds(theta)
        words, seconds, iterations, infeasible = [], 0.0, 0, False
        for i, solver in enumerate(self.solvers):
            attempt = solver.solve(theta, g, lba, uba)
            seconds += attempt.seconds
            iterations += attempt.iterations
            infeasible = infeasible or attempt.infeasible
            checked = check(qp, attempt, theta)
            if checked.ok:
                status = checked.words if i == 0 else f"{checked.words} (after {'; '.join(words)})"
                result = StepResult(checked.F, status, solver.label, iterations, seconds, checked.violation,
                                    recovered=i > 0)
                used = qp
                if qp.coupler_slack(checked.w) > SLACK_ACTIVE:
                    used, checked, result = self._hardened(theta, lba, uba, checked, result)
                self._plan, self._plan_age = used.plan @ checked.w, 0
                return self._apply(result)
            words.append(checked.words)
        if infeasible and self.policy.softened is not None and self._plan is not None:
            softened = self._softened(x, d)
            seconds += softened[1]
            if softened[0] is not None:
                return self._apply(replace(softened[0], status=f"{softened[0].status} (after {'; '.join(words)})",
                                           solve_time=seconds, iterations=iterations + softened[0].iterations))
        if self._plan is None:
            reason = "no admissible move (infeasible)" if infeasible else "no solver found a move"
            return StepResult(None, f"{reason}: {'; '.join(words)}", "", iterations, seconds, float("inf"))
        if self._plan_age + 1 >= len(self._plan) // self.qp.n_inputs:
            return StepResult(None, f"the shifted plan is used up after {self._plan_age} steps: {'; '.join(words)}", "",
                              iterations, seconds, float("inf"))
        return self._apply(StepResult(self._shifted_plan(), f"{SHIFTED_PLAN} ({'; '.join(words)})", SHIFTED_PLAN,
                                      iterations, seconds, 0.0))

    def _hardened(self, theta, lba, uba, checked, result):
        """A soft answer that used a coupler slack, against the same QP with the coupler limits hard:
        where that is feasible its answer is taken (the exact penalty's, whatever the multipliers:
        close to infeasibility they outgrow any fixed penalty); where not, the soft answer stays.
        Returns the QP whose answer is used, the checked answer and the step."""
        qp = self.policy.hardened
        g = qp.G @ theta
        for solver in self._hardened_solvers:
            attempt = solver.solve(theta, g, lba, uba)
            result = replace(result, solve_time=result.solve_time + attempt.seconds,
                             iterations=result.iterations + attempt.iterations)
            hard = check(qp, attempt, theta)
            if hard.ok:
                return qp, hard, replace(result, F=hard.F, status=f"{HARDENED}: {hard.words}",
                                         violation=hard.violation, hardened=True)
        return self.qp, checked, result

    def _softened(self, x, d):
        """This step's QP with the hard deflection limit made soft: ``(StepResult or None, seconds)``."""
        qp = self.policy.softened
        theta = qp.theta(x, self.F_prev, d)
        g = qp.G @ theta
        lba, uba = qp.bounds(theta)
        seconds = 0.0
        for solver in self._softened_solvers:
            attempt = solver.solve(theta, g, lba, uba)
            seconds += attempt.seconds
            checked = check(qp, attempt, theta)
            if checked.ok:
                self._plan, self._plan_age = qp.plan @ checked.w, 0
                return StepResult(checked.F, f"{SOFTENED}: {checked.words}", SOFTENED, attempt.iterations, seconds,
                                  checked.violation, softened=True), seconds
        return None, seconds

    def _shifted_plan(self) -> np.ndarray:
        """The next move of the last accepted sequence, inside the force and rate limits."""
        m = self.qp.n_inputs
        moves = self._plan.reshape(-1, m)
        self._plan_age += 1
        F = moves[min(self._plan_age, len(moves) - 1)]
        s = self.policy.settings
        if s.dF_max is not None:
            F = np.clip(F, self.F_prev - s.dF_max, self.F_prev + s.dF_max)
        return np.clip(F, s.F_min, s.F_max)

    def _apply(self, result: StepResult) -> StepResult:
        self.F_prev = np.asarray(result.F, dtype=float)
        if self.observer is not None:
            self.observer.applied(self.F_prev)
        return result


class ClippedLqrController:
    """The baseline: the discrete LQR gain of the same model and weights, clipped to the force limits.

    ``F = clip(F_ss - K (z - z_ss), F_min, F_max)``, with the same task
    coordinates, sample time, weights and disturbance observer (so the same
    offset-free target) as the MPC it is compared with.
    """

    def __init__(self, policy):
        self.policy = policy
        self.observer = policy.new_observer()

    def step(self, x) -> StepResult:
        p = self.policy
        task = p.task
        start = time.perf_counter()
        d = None
        if self.observer is not None:
            x, ds = self.observer.update(x)
            d = None if ds is None else ds[0]
        e = task.T @ np.asarray(x, dtype=float) - task.z_ss(d)
        F = np.clip(task.F_ss(d) - p.K_task @ e, p.settings.F_min, p.settings.F_max)
        elapsed = time.perf_counter() - start
        if not np.all(np.isfinite(F)):
            return StepResult(None, "NaN", "", 0, elapsed, float("inf"))
        if self.observer is not None:
            self.observer.applied(F)
        return StepResult(F, "clipped", "clipped lqr", 0, elapsed, 0.0)
