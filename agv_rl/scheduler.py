"""The Python API: ``Scheduler(...).schedule(instance)`` and ``.reschedule(result, now, changes)``.

A :class:`Scheduler` bundles the choices a caller makes once (solver, time limit, workers, a
policy and how it warm-starts the solver) and applies them to every plan and re-plan:

* ``schedule(instance)``: a solve, warm-started by the policy's zone orders when there is a
  policy (``warm_start="hint"`` or ``"fix"``, see :mod:`agv_rl.warmstart`); ``solver=None``
  with a policy returns the policy's own earliest timetable, no solver involved.
* ``reschedule(result, now=T, changes=[...])``: the past before ``T`` is frozen, the changes
  applied and the previous timetable, repaired, warm-starts the solve (see :mod:`agv_rl.replan`).
  With a policy (the Scheduler's or ``policy=`` for one call), the policy also orders the
  future behind the frozen past (:func:`agv_rl.replan.proposed_hint`), and the better valid of
  the two plans is the hint; ``info["warm_start"]`` says which.

Every timetable returned has passed our validator, and a re-plan also :meth:`Replan.check`.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from agv_rl.catalog import load_instance
from agv_rl.changes import Change
from agv_rl.errors import AgvRlError, InputError, OrdersInfeasible
from agv_rl.instance import AgvId, Instance
from agv_rl.replan import Replan, build_replan
from agv_rl.result import InvalidSolverOutput, Result
from agv_rl.schedule import Schedule
from agv_rl.solvers import resolve_solver, solve
from agv_rl.solvers.cpsat import pairs_of_orders
from agv_rl.timetable import earliest_timetable

SAME_POLICY: Any = object()  # reschedule(policy=...) not given: the Scheduler's own policy
WARM_STARTS = ("hint", "fix", "lns", None)  # lns: agv_rl.lns for plans; re-plans take it as hint


class PolicyUnavailable(AgvRlError):
    """A policy named by ``"bundled"`` or a path that cannot be loaded (yet)."""


@runtime_checkable
class Policy(Protocol):
    """Anything that proposes zone orders for an instance (a rule, a trained PPO policy)."""

    def zone_orders(self, instance: Instance) -> Mapping[str, Sequence[AgvId]]: ...


@dataclass(frozen=True)
class ProposerPolicy:
    """A proposer of :mod:`agv_rl.proposers` (``ppo``, ``ppo:PATH``, ``rule:NAME``) as a policy.

    Besides ``zone_orders`` it offers the whole :class:`Proposal`, whose pair confidences tell
    ``warm_start="fix"`` which orders to fix first.
    """

    spec: str
    samples: int = 1

    @property
    def name(self) -> str:
        return self.spec

    def proposal(self, instance: Instance) -> Any:
        from agv_rl.proposers import propose

        return propose(self.spec, instance, samples=self.samples)

    def zone_orders(self, instance: Instance) -> Mapping[str, Sequence[AgvId]]:
        return self.proposal(instance).zone_orders


def resolve_policy(spec: Any) -> Policy | None:
    """``None``, a policy object, or a name: ``"bundled"``, a bundle path, ``ppo:PATH``, ``rule:NAME``.

    A name is resolved by :func:`agv_rl.proposers.resolve` here, so a missing or incompatible
    bundle fails when the Scheduler is built, not at its first plan.
    """
    if spec is None or isinstance(spec, Policy):
        return spec
    if not isinstance(spec, str | Path):
        raise InputError("policy", spec, "must be None, 'bundled', a path, or an object with zone_orders()")
    from agv_rl.proposers import resolve

    text = str(spec)
    proposer = _proposer_spec(text)
    try:
        resolve(proposer)
    except InputError as error:
        if text == "bundled":
            raise PolicyUnavailable(f"the bundled policy cannot be loaded ({error})") from None
        raise
    return ProposerPolicy(proposer)


def _proposer_spec(text: str) -> str:
    if text == "bundled":
        return "ppo"
    from agv_rl.proposers import is_proposer

    if is_proposer(text):
        return text
    return f"ppo:{text}"  # a path to a bundle


class Scheduler:
    """Plans and re-plans with one configuration; see the module docstring."""

    def __init__(
        self,
        policy: Any = None,
        solver: str | None = "cpsat",
        time_limit: float = 10.0,
        workers: int = 2,
        warm_start: str | None = "hint",
        elastic_windows: bool = False,
        **solver_options: Any,
    ) -> None:
        if warm_start not in WARM_STARTS:
            raise InputError("warm_start", warm_start, "must be 'hint', 'fix', 'lns' or None")
        if isinstance(time_limit, bool) or not isinstance(time_limit, int | float) or not time_limit > 0:
            raise InputError("time_limit", time_limit, "must be a positive number of seconds")
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError("workers", workers, "must be an integer >= 1")
        self.policy = resolve_policy(policy)
        if solver is None and self.policy is None:
            raise InputError("solver", None, "without a solver a policy must propose the timetable")
        if solver is not None:
            _loadable(solver)  # an unknown solver fails here, not at the first request
        self.solver = solver
        self.time_limit = float(time_limit)
        self.workers = workers
        self.warm_start = warm_start
        # re-plans only: let windows grow as far as the repaired old plan needs (see agv_rl.replan)
        self.elastic_windows = bool(elastic_windows)
        self.solver_options = dict(solver_options)

    def __repr__(self) -> str:
        policy = type(self.policy).__name__ if self.policy is not None else None
        return (
            f"Scheduler(policy={policy}, solver={self.solver!r}, time_limit={self.time_limit}, "
            f"workers={self.workers}, warm_start={self.warm_start!r})"
        )

    # ----- planning --------------------------------------------------------------------
    def schedule(self, instance: Instance | str | Path) -> Result:
        """A validated timetable for ``instance`` (an Instance, bundled name or path)."""
        data = load_instance(instance)
        if self.policy is None:
            return self._solve(data)
        proposal = self._proposal(data)
        if self.solver is None:
            return _policy_result(data, proposal.zone_orders, proposal.source, proposal.seconds)
        if self.warm_start is None:
            return self._solve(data)
        return self._solve_warm(data, proposal)

    def _solve(self, instance: Instance, time_limit: float | None = None, **extra: Any) -> Result:
        options = {**self.solver_options, **extra}
        limit = self.time_limit if time_limit is None else time_limit
        return solve(instance, self.solver, time_limit=limit, workers=self.workers, **options)

    def _proposal(self, instance: Instance) -> Any:
        """The policy's proposal: its own (with pair confidences) or built from its zone orders;
        for the LNS made after a ``rule:fcfs`` fallback (:func:`agv_rl.proposers.with_fallback`)."""
        if self.warm_start == "lns" and self.solver == "cpsat":
            from agv_rl.proposers import with_fallback

            return with_fallback(lambda: _proposal_of(self.policy, instance), instance)
        return _proposal_of(self.policy, instance)

    def _solve_warm(self, instance: Instance, proposal: Any) -> Result:
        if self.solver != "cpsat":
            raise InputError("warm_start", self.warm_start, "policy warm starts need solver='cpsat'")
        from agv_rl.warmstart import solve_warm

        return solve_warm(
            instance,
            proposal,
            mode=self.warm_start or "hint",
            time_limit=self.time_limit,
            workers=self.workers,
            **self.solver_options,
        ).checked()

    def _policy_name(self) -> str:
        return str(getattr(self.policy, "name", type(self.policy).__name__))

    # ----- re-planning -----------------------------------------------------------------
    def reschedule(
        self,
        result: Result | Schedule,
        now: int,
        changes: Sequence[Change] = (),
        *,
        policy: Any = SAME_POLICY,
    ) -> Result:
        """Re-plan from ``result`` at time ``now`` after ``changes``; the past is kept as it was.

        With a policy (the Scheduler's, or ``policy=`` for this call only; None for none), the
        policy's orders for the future, behind the frozen past's, are a second candidate hint;
        the better of it and the repaired previous plan warm-starts the solve (``info["warm_start"]``).
        """
        began = time.perf_counter()
        previous = result.schedule if isinstance(result, Result) else result
        if not isinstance(previous, Schedule):
            raise InputError("result", getattr(result, "status", result), "has no timetable to re-plan from")
        self._check_replan_solver()
        proposer = self.policy if policy is SAME_POLICY else resolve_policy(policy)
        replan = build_replan(previous, now, changes, elastic_windows=self.elastic_windows)
        warm = None
        if self.warm_start is not None and proposer is not None:
            warm = self._replan_warm_start(replan, proposer)
        prepared = time.perf_counter() - began
        # time_limit bounds the whole re-plan: the solve gets what the preparation left
        hint = warm.hint if warm is not None else _ReplanHint.repaired(replan)
        solved = self._solve_replan(replan, hint, max(0.05, self.time_limit - prepared))
        use_hint = self.warm_start is not None  # warm_start=None: the solver's answer alone
        total = time.perf_counter() - began
        answer = _replanned(replan, hint, solved, prepared, total, use_hint)
        if warm is not None:
            answer = answer.with_info(warm_start=warm.info(answer, self.warm_start))
        return answer.checked()

    def _replan_warm_start(self, replan: Replan, proposer: Policy) -> _ReplanWarmStart:
        """The proposer's plan for the future, and which hint, it or the repaired plan, is better."""
        from agv_rl.replan import proposed_hint

        began = time.perf_counter()
        name = str(getattr(proposer, "name", type(proposer).__name__))
        try:
            proposal = _proposal_of(proposer, replan.instance)
        except InputError as error:  # e.g. a policy made for fewer AGVs: the repaired plan alone
            seconds = time.perf_counter() - began
            return _ReplanWarmStart(name, seconds, None, _ReplanHint.repaired(replan), error.problem)
        proposed = proposed_hint(replan, proposal.zone_orders)
        seconds = time.perf_counter() - began
        repaired = _ReplanHint.repaired(replan)
        mine = _ReplanHint(proposed.schedule, proposed.feasible, "proposer")
        return _ReplanWarmStart(name, seconds, proposed.objective, _better(mine, repaired), proposed.unusable)

    def _check_replan_solver(self) -> None:
        if self.solver is None:
            raise InputError("solver", None, "re-planning needs a solver that keeps the past fixed")
        function = _loadable(self.solver)
        parameters = inspect.signature(function).parameters
        if "fixed_times" not in parameters:
            raise InputError(
                "solver", self.solver, "cannot re-plan: it takes no fixed_times to keep the past (use cpsat)"
            )

    def _solve_replan(self, replan: Replan, hint: _ReplanHint, budget: float) -> Result:
        fixed = replan.fixed_times
        if self.warm_start is None or hint.schedule is None:
            return self._solve(replan.instance, budget, fixed_times=fixed)
        if self.warm_start in ("hint", "lns"):  # the LNS keeps no frozen past: re-plans hint
            return self._solve(replan.instance, budget, fixed_times=fixed, hint=hint.schedule)
        return self._fix_then_release(replan, hint.schedule, budget)

    def _fix_then_release(self, replan: Replan, start: Schedule, budget: float) -> Result:
        """Half the time with the untouched AGVs' orders of the hint fixed, then all free again."""
        began = time.perf_counter()
        kept = [
            pair
            for pair in pairs_of_orders(start.zone_orders)
            if pair[0] not in replan.changed and pair[1] not in replan.changed
        ]
        half = max(0.05, budget / 2)
        first = solve(
            replan.instance,
            self.solver,
            time_limit=half,
            workers=self.workers,
            fixed_times=replan.fixed_times,
            hint=start,
            fixed_pairs=kept,
            **self.solver_options,
        )
        left = budget - (time.perf_counter() - began)
        if left <= 0.05:
            return first.with_info(fixed_pairs=len(kept), released=False)
        hint = first.schedule if first.schedule is not None else start
        second = solve(
            replan.instance,
            self.solver,
            time_limit=left,
            workers=self.workers,
            fixed_times=replan.fixed_times,
            hint=hint,
            **self.solver_options,
        )
        best = second if second.schedule is not None or first.schedule is None else first
        history = first.history + tuple((first.runtime + s, v) for s, v in second.history)
        released = {**best.info, "fixed_pairs": len(kept), "released": True}
        return replace(best, history=history, info=released).checked()


def _proposal_of(policy: Policy, instance: Instance) -> Any:
    """The policy's proposal: its own (with pair confidences) or built from its zone orders."""
    from agv_rl.warmstart import Proposal

    if callable(getattr(policy, "proposal", None)):
        return policy.proposal(instance)  # type: ignore[attr-defined]
    began = time.perf_counter()
    orders = policy.zone_orders(instance)
    name = str(getattr(policy, "name", type(policy).__name__))
    return Proposal(name, orders, seconds=time.perf_counter() - began)


@dataclass(frozen=True)
class _ReplanHint:
    """A re-plan's warm start: a complete timetable, whether it is valid, and where it is from."""

    schedule: Schedule | None
    feasible: bool
    source: str  # "proposer" or "repaired-previous"

    @classmethod
    def repaired(cls, replan: Replan) -> _ReplanHint:
        return cls(replan.hint, replan.hint_feasible and replan.hint is not None, "repaired-previous")

    @property
    def objective(self) -> float | None:
        return self.schedule.objective if self.feasible and self.schedule is not None else None


def _better(proposed: _ReplanHint, repaired: _ReplanHint) -> _ReplanHint:
    """The valid hint with the lower objective (the repaired plan on a tie); else any hint at all."""
    if proposed.objective is not None and (
        repaired.objective is None or proposed.objective < repaired.objective - 1e-9
    ):
        return proposed
    if repaired.schedule is None and proposed.schedule is not None:
        return proposed  # neither is valid: a clipped hint is still better than none
    return repaired


@dataclass(frozen=True)
class _ReplanWarmStart:
    """What a policy contributed to a re-plan, for ``info["warm_start"]``."""

    source: str
    propose_s: float
    objective: float | None  # of the proposer's plan merged with the past, if valid
    hint: _ReplanHint
    unusable: str | None

    def info(self, answer: Result, mode: str | None) -> dict[str, Any]:
        history = answer.history
        return {
            "source": self.source,
            "mode": mode,
            "objective": self.objective,
            "propose_s": round(self.propose_s, 4),
            "used_as_hint": self.hint.source == "proposer",
            "hint": self.hint.source,
            **({"unusable": self.unusable} if self.unusable else {}),
            "first_objective": history[0][1] if history else None,
            "first_s": history[0][0] if history else None,
            "final_objective": answer.objective,
            "final_s": history[-1][0] if history else None,
        }


def _loadable(solver: str) -> Any:
    """The solver's function; a backend that cannot be imported is the caller's input error."""
    try:
        function, _ = resolve_solver(solver)
    except ImportError as error:
        raise InputError("solver", solver, f"its backend cannot be loaded ({error})") from None
    return function


def _policy_result(
    instance: Instance, orders: Mapping[str, Sequence[AgvId]], source: str, seconds: float
) -> Result:
    """The policy's orders as a timetable, or ``infeasible`` when they break the windows."""
    try:
        schedule = earliest_timetable(instance, orders)
    except OrdersInfeasible as reason:
        return Result("unknown", f"policy:{source}", seconds, info={"policy_infeasible": str(reason)})
    schedule = schedule.with_status("feasible", solver=f"policy:{source}")
    history = ((seconds, schedule.objective),)
    return Result(
        "feasible", f"policy:{source}", seconds, schedule.objective, None, schedule, history
    ).checked()


def _replanned(
    replan: Replan, start: _ReplanHint, solved: Result, prepared: float, total: float, use_hint: bool
) -> Result:
    """The solve's result, or the hint if it is valid and better, with re-plan figures."""
    result = solved
    if (
        use_hint
        and start.objective is not None
        and start.schedule is not None
        and (solved.objective is None or start.objective < solved.objective - 1e-9)
    ):
        # The hint (the repaired old plan or the policy's) is valid and better than what the
        # solver found in its time (or it found nothing): it is the answer, the bound still applies.
        solver = "replan-hint" if start.source == "repaired-previous" else "replan-policy-hint"
        hint = start.schedule.with_status("feasible", solver=solver)
        status = "feasible" if solved.status != "infeasible" else "unknown"
        result = replace(solved, status=status, objective=hint.objective, schedule=hint)
    if result.schedule is not None:
        problems = replan.check(result.schedule)
        if problems:
            raise InvalidSolverOutput(f"re-plan broke its frozen past: {'; '.join(problems[:3])}")
    history = tuple((prepared + seconds, value) for seconds, value in result.history)
    first_valid = (
        prepared if use_hint and start.objective is not None else (history[0][0] if history else None)
    )
    timings = {
        "prepare_s": round(prepared, 4),
        "first_valid_s": None if first_valid is None else round(first_valid, 4),
        "total_s": round(total, 4),
    }
    info = {**result.info, "replan": replan.summary(), "timings": timings}
    return replace(result, runtime=total, history=history, info=info)
