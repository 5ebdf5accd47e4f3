"""Warm starts for the quantum path: zone orders from any source, fixed in the model.

The order variables are the hard part of the model (MODEL.md): with all of them fixed, the times
follow from difference constraints. A warm start therefore (1) takes zone orders from a source
(a dispatching rule, a previous Result or Schedule, CP-SAT, or orders given directly), (2) fixes
the order variables of a chosen share of AGV pairs, shrinking the model to its timing part (all
pairs) or to the unfixed orders, and (3) supplies the earliest timetable of those orders as a
complete sample of the model, from which the annealers start.
"""

from __future__ import annotations

import random
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from agv_rl.errors import InputError, OrdersInfeasible
from agv_rl.formulations.paper import before_var, build_paper_model, paper_values, track_var
from agv_rl.instance import AgvId, Instance
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.timetable import earliest_timetable

ZoneOrders = Mapping[str, Sequence[AgvId]]
# a solver name ("rule:fcfs", "cpsat"), a Result, a Schedule (or anything with zone_orders,
# such as agv_rl.warmstart.Proposal), or zone orders themselves
WarmSource = str | Result | Schedule | ZoneOrders | Any


@dataclass(frozen=True)
class WarmStart:
    """The orders, their earliest timetable, the whole model sample, and the fixed part of it."""

    source: str
    orders: dict[str, list[AgvId]]
    schedule: Schedule
    values: dict[str, int]  # every variable of the paper model
    fixed: dict[str, int]  # the order variables to fix (a subset of ``values``)
    cut_by_big_m: tuple[str, ...] = ()  # paper-model rows this valid timetable breaks
    seconds: float = 0.0  # to resolve the source (run a rule, a solver) and build the timetable

    def describe(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "objective": self.schedule.objective,
            "fixed_order_variables": len(self.fixed),
            # a valid timetable that breaks big-M rows is outside the paper model (M too small)
            "rows_cut_by_big_m": len(self.cut_by_big_m),
            "prepare_s": round(self.seconds, 4),
        }


def resolve_orders(instance: Instance, source: WarmSource) -> tuple[str, dict[str, list[AgvId]]]:
    """Zone orders from ``source`` and a short description of where they came from."""
    if isinstance(source, str):
        return source, _orders_from_solver(instance, source)
    if isinstance(source, Result):
        if source.schedule is None:
            raise InputError("warm_start", source.solver, "this result has no timetable to start from")
        return f"result of {source.solver}", dict(source.schedule.zone_orders)
    if hasattr(source, "zone_orders"):  # a Schedule, or a CP-SAT warm-start Proposal
        return getattr(source, "source", "schedule"), dict(source.zone_orders)
    if isinstance(source, Mapping):
        return "zone orders", {zone: list(order) for zone, order in source.items()}
    raise InputError(
        "warm_start", source, "must be a solver name (e.g. 'rule:fcfs'), a Result, a Schedule or zone orders"
    )


def _orders_from_solver(instance: Instance, solver: str) -> dict[str, list[AgvId]]:
    # resolved lazily so that rules, CP-SAT or a PPO policy are only imported when asked for
    from agv_rl.proposers import is_proposer, rollout_result
    from agv_rl.solvers import solve

    # a proposer (ppo, rule:NAME@guard, ...) is rolled out; any other name is a solver
    result = rollout_result(instance, solver).checked() if is_proposer(solver) else solve(instance, solver)
    if result.schedule is None:
        raise InputError("warm_start", solver, "this solver found no timetable to start from")
    return dict(result.schedule.zone_orders)


Pair = tuple[AgvId, AgvId]


def pair_labels(instance: Instance) -> dict[Pair, list[str]]:
    """For each AGV pair sharing a zone (in instance order), the labels of its order variables:
    ``before[j,j',s]`` both ways at every shared zone, and its ``track_first[...]`` if any."""
    labels: dict[Pair, list[str]] = {}
    for zone, ids in instance.agvs_at.items():
        for i, first in enumerate(ids):
            for second in ids[i + 1 :]:
                pair = labels.setdefault((first, second), [])
                pair += [before_var(first, second, zone), before_var(second, first, zone)]
    for forward, backward, from_zone, to_zone in instance.opposite_single_track_pairs():
        a, b = forward.id, backward.id
        labels[(a, b)] += [track_var(a, b, from_zone, to_zone), track_var(b, a, to_zone, from_zone)]
    return labels


def choose_fixed(
    instance: Instance, values: Mapping[str, int], fix_share: float, seed: int | None
) -> dict[str, int]:
    """The order variables of a random ``fix_share`` of the AGV pairs (all of a pair's variables
    or none, so that the no-overtaking and single-track equalities stay consistent)."""
    if not 0.0 <= fix_share <= 1.0:
        raise InputError("fix_share", fix_share, "must lie between 0 and 1")
    by_pair = pair_labels(instance)
    pairs = list(by_pair)
    count = round(fix_share * len(pairs))
    chosen = pairs if count == len(pairs) else random.Random(seed).sample(pairs, count)
    return {label: values[label] for pair in chosen for label in by_pair[pair]}


def prepare_warm_start(
    instance: Instance, source: WarmSource, fix_share: float = 1.0, seed: int | None = None
) -> WarmStart:
    """Resolve ``source`` into orders, their earliest timetable, and the variables to fix.

    Raises :class:`OrdersInfeasible` when the orders admit no timetable within the windows.
    """
    started = time.perf_counter()
    description, orders = resolve_orders(instance, source)
    try:
        schedule = earliest_timetable(instance, orders)
    except OrdersInfeasible as error:
        raise OrdersInfeasible(f"the warm start's orders ({description}) are infeasible: {error}") from None
    orders = {zone: list(order) for zone, order in schedule.zone_orders.items()}
    values = paper_values(instance, schedule)
    fixed = choose_fixed(instance, values, fix_share, seed)
    cut = tuple(row.name for row in build_paper_model(instance).violated(values))
    return WarmStart(description, orders, schedule, values, fixed, cut, time.perf_counter() - started)
