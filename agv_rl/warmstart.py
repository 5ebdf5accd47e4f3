"""Warm starts: a proposed ordering (from a rule or a policy) helps CP-SAT.

* ``hint`` mode: the proposal's earliest timetable becomes a complete hint (every variable,
  times and orders). Times past a window are clipped into it, so the hint is an honest
  starting point that CP-SAT repairs rather than one it silently ignores.
* ``lns`` mode: large-neighbourhood search from the proposal's timetable, re-optimising a few
  AGVs at a time with the rest fixed (:mod:`agv_rl.lns`); for large fleets, where the whole
  model is slow to build and to search.
* ``fix`` mode: the order pairs the proposer is most confident about (a fraction of them)
  are fixed and CP-SAT searches the rest for part of the time; then the fixings are released
  and the search goes on from the best timetable so far, so the final answer is the best
  valid timetable of the whole search, never one that only the fixings made look optimal.

An ordering that breaks the time windows is never returned: the solver's timetable is, and it
passes our validator like every other.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Any

from agv_rl.errors import InputError, OrdersInfeasible
from agv_rl.formulations.tight import dominance_relabelling, in_dominance_order
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.solvers.cpsat import solve_cpsat
from agv_rl.timetable import earliest_timetable

MODES = ("hint", "fix", "lns")


@dataclass(frozen=True)
class Proposal:
    """Zone orders proposed by a rule or policy, with optional confidence per order pair."""

    source: str
    zone_orders: Mapping[str, Sequence[AgvId]]
    confidence: Mapping[OrderPair, float] = field(default_factory=dict)
    seconds: float = 0.0  # how long proposing took (the fallback's time included)
    # a quicker proposal made first (rule:fcfs), ready after its own ``seconds``: the LNS starts
    # from it when it is better, and a large fleet has a timetable before the proposal is ready
    fallback: Proposal | None = None
    # the decisions the proposer made before its time budget ran out (the rest first come,
    # first served: agv_rl.proposers.propose); None when it made them all
    cut_after: int | None = None


@dataclass(frozen=True)
class Evaluated:
    """A proposal's earliest timetable: within the windows, or how far it breaks them."""

    schedule: Schedule
    window_violations: int

    @property
    def objective(self) -> float | None:
        """The proposal's own objective, if its timetable is feasible."""
        return self.schedule.objective if self.window_violations == 0 else None


def evaluate_proposal(instance: Instance, proposal: Proposal) -> Evaluated:
    """The earliest timetable of the proposed orders (windows not enforced) and its violations."""
    schedule = earliest_timetable(instance, proposal.zone_orders, check_windows=False)
    problems = schedule.violations()
    if any(p.family != "window" for p in problems):  # orders-to-timetable keeps all but windows
        raise OrdersInfeasible(f"proposal from {proposal.source} breaks {problems[0]}")
    return Evaluated(schedule, len(problems))


def clipped_to_windows(schedule: Schedule) -> Schedule:
    """The same timetable with every time moved into its window (a hint CP-SAT can repair)."""
    instance = schedule.instance
    enter, leave = {}, {}
    for agv in instance.agvs:
        for zone in agv.route:
            low, high = instance.enter_bounds(agv, zone)
            enter[(agv.id, zone)] = min(max(schedule.enter[(agv.id, zone)], low), high)
            low, high = instance.leave_bounds(agv, zone)
            leave[(agv.id, zone)] = min(max(schedule.leave[(agv.id, zone)], low), high)
    return Schedule(instance, enter, leave, "unknown")


def confident_pairs(proposal: Proposal, fraction: float) -> list[OrderPair]:
    """The ``fraction`` of the proposal's order pairs with the highest confidence.

    Pairs without a stated confidence count as 0.5; ties keep the zone order, earliest first.
    """
    pairs = [
        (first, second, zone)
        for zone, order in proposal.zone_orders.items()
        for first, second in combinations(order, 2)
    ]
    ranked = sorted(pairs, key=lambda pair: -proposal.confidence.get(pair, 0.5))
    return ranked[: round(fraction * len(pairs))]


def solve_warm(
    instance: Instance,
    proposal: Proposal,
    *,
    mode: str = "hint",
    fix_fraction: float = 0.5,
    fix_share_of_time: float = 0.5,
    time_limit: float = 10.0,
    workers: int = 2,
    seed: int = 0,
    formulation: str = "tight",
    log: bool = False,
    deterministic_time: float | None = None,
) -> Result:
    """CP-SAT warm-started by ``proposal``; ``info["warm_start"]`` says what it contributed.

    ``deterministic_time`` bounds CP-SAT's work units as in :func:`solve_cpsat` (in fix mode
    split between the phases like the time); with one worker the hint and fix modes are then
    reproducible whatever the machine's load. The LNS mode has a wall-clock budget only. The
    result has passed our validator, like every phase's.
    """
    if mode not in MODES:
        raise InputError("mode", mode, f"must be one of {', '.join(MODES)}")
    if not 0 <= fix_fraction <= 1:
        raise InputError("fix_fraction", fix_fraction, "must lie between 0 and 1")
    if mode == "lns":
        from agv_rl.lns import solve_lns

        if deterministic_time is not None:
            raise InputError(
                "deterministic_time", deterministic_time, "the lns mode takes a wall-clock limit only"
            )
        return solve_lns(
            instance,
            proposal,
            time_limit=time_limit,
            workers=workers,
            seed=seed,
            formulation=formulation,
            log=log,
        )
    start = time.perf_counter()
    common = {"workers": workers, "seed": seed, "formulation": formulation, "log": log}
    try:
        evaluated = evaluate_proposal(instance, proposal)
    except OrdersInfeasible as reason:  # unusable orders: say so and search cold
        cold = solve_cpsat(instance, time_limit=time_limit, **common)
        return cold.with_info(warm_start={"source": proposal.source, "mode": mode, "unusable": str(reason)})
    if formulation == "tight":
        proposal, evaluated = _in_dominance_order(proposal, evaluated)
    hint = clipped_to_windows(evaluated.schedule)
    if mode == "hint":
        work = {} if deterministic_time is None else {"deterministic_time": deterministic_time}
        phases = [solve_cpsat(instance, time_limit=time_limit, hint=hint, **common, **work)]
        fixed: list[OrderPair] = []
    else:
        fixed = confident_pairs(proposal, fix_fraction)
        phases = _fix_then_release(
            instance, hint, fixed, time_limit, fix_share_of_time, common, deterministic_time
        )
    return _combined(instance, proposal, evaluated, phases, mode, fixed, start)


def _in_dominance_order(proposal: Proposal, evaluated: Evaluated) -> tuple[Proposal, Evaluated]:
    """Identical AGVs' trajectories in release order, as the tight model's dominance fixing
    wants them; the pair confidences follow the trajectories they were stated for."""
    relabel = dominance_relabelling(evaluated.schedule)
    if all(old == new for old, new in relabel.items()):
        return proposal, evaluated
    schedule = in_dominance_order(evaluated.schedule)
    confidence = {
        (relabel.get(a, a), relabel.get(b, b), zone): value
        for (a, b, zone), value in proposal.confidence.items()
    }
    moved = replace(proposal, zone_orders=schedule.zone_orders, confidence=confidence)
    # a feasible timetable stays feasible; an infeasible one may break its windows differently
    return moved, Evaluated(schedule, len(schedule.violations()))


def _fix_then_release(
    instance: Instance,
    hint: Schedule,
    fixed: list[OrderPair],
    time_limit: float,
    share: float,
    common: dict[str, Any],
    deterministic_time: float | None = None,
) -> list[Result]:
    began = time.perf_counter()
    fixed_work, free_work = {}, {}
    if deterministic_time is not None:
        fixed_work = {"deterministic_time": max(1e-3, share * deterministic_time)}
        free_work = {"deterministic_time": max(1e-3, (1 - share) * deterministic_time)}
    fixed_run = solve_cpsat(
        instance,
        time_limit=max(0.05, share * time_limit),
        hint=hint,
        fixed_pairs=fixed,
        **common,
        **fixed_work,
    )
    left = time_limit - (time.perf_counter() - began)
    if left <= 0.05:
        return [fixed_run]
    # Released: the best timetable under the fixings (if any) is the new hint.
    release_hint = fixed_run.schedule if fixed_run.schedule is not None else hint
    return [fixed_run, solve_cpsat(instance, time_limit=left, hint=release_hint, **common, **free_work)]


def _combined(
    instance: Instance,
    proposal: Proposal,
    evaluated: Evaluated,
    phases: list[Result],
    mode: str,
    fixed: list[OrderPair],
    start: float,
) -> Result:
    """One result over all phases: the best valid timetable, and the history in one clock.

    The history starts with the proposal's own timetable when it keeps every window (a valid
    timetable was in hand when the proposal was ready); ``first_*`` in the warm-start info stay
    the solver's own first solution."""
    points: list[tuple[float, float]] = []
    offset = proposal.seconds
    for phase in phases:
        points += [(offset + seconds, objective) for seconds, objective in phase.history]
        offset += phase.runtime
    solver_history = _improving(points)
    proposed = [] if evaluated.objective is None else [(proposal.seconds, evaluated.objective)]
    history = _improving(proposed + solver_history)
    candidates = [p for p in phases if p.schedule is not None]
    best = min(candidates, key=lambda p: p.objective or float("inf")) if candidates else phases[-1]
    last = phases[-1]
    status = last.status
    bound = best.objective if status == "optimal" else last.bound
    if mode == "fix" and len(phases) == 1:  # never released: status and bound hold under fixings only
        status = "feasible" if best.schedule is not None else "unknown"
        bound = None
    warm = {
        "source": proposal.source,
        "mode": mode,
        "objective": evaluated.objective,
        "window_violations": evaluated.window_violations,
        "propose_s": proposal.seconds,
        "propose_cut_after": proposal.cut_after,
        "fixed_pairs": len(fixed),
        "phases": [{"status": p.status, "objective": p.objective, "runtime_s": p.runtime} for p in phases],
        "first_objective": solver_history[0][1] if solver_history else None,
        "first_s": solver_history[0][0] if solver_history else None,
        "final_objective": best.objective,
        "final_s": solver_history[-1][0] if solver_history else None,
    }
    schedule = best.schedule.with_status(status) if best.schedule is not None else None
    result = Result(
        status=status if schedule is not None or status == "infeasible" else "unknown",
        solver=f"cpsat/{last.info.get('formulation', 'tight')}+{proposal.source}:{mode}",
        runtime=proposal.seconds + (time.perf_counter() - start),
        objective=best.objective,
        bound=bound,
        schedule=schedule,
        history=tuple(history),
        info={"warm_start": warm},
    )
    if evaluated.objective is not None and (schedule is None or evaluated.objective < best.objective - 1e-12):
        result = _proposal_answer(result, evaluated, schedule is None)
    return result.checked()


def _improving(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The (seconds, objective) points, in order, that improve on every point before them."""
    kept: list[tuple[float, float]] = []
    for seconds, objective in points:
        if not kept or objective < kept[-1][1] - 1e-12:
            kept.append((seconds, objective))
    return kept


def _proposal_answer(result: Result, evaluated: Evaluated, solver_found_none: bool) -> Result:
    """The proposal keeps every window and the solver found nothing better in its time: none at
    all (on large fleets CP-SAT may not even reach a complete hint's), or a worse timetable (a
    hint it could not complete). The proposal's timetable is then the answer; its status is
    "feasible" (a solver that proved optimality has found a timetable at least as good)."""
    schedule = evaluated.schedule.with_status("feasible", solver=result.solver)
    why = "the solver found none" if solver_found_none else "the solver found only worse ones"
    warm = {**result.info["warm_start"], "answer": f"the proposal's timetable ({why})"}
    return replace(
        result,
        status="feasible",
        objective=schedule.objective,
        schedule=schedule,
        info={**result.info, "warm_start": warm},
    )
