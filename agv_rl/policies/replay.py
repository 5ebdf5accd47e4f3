"""Dispatching given zone orders: how an ordering (a solver's, say) plays out in the process."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from agv_rl.dispatch import Candidate, Decision, DispatchProcess
from agv_rl.errors import OrdersInfeasible
from agv_rl.instance import AgvId, Instance


def choice_for_orders(process: DispatchProcess, zone_orders: Mapping[str, Sequence[AgvId]]) -> int | None:
    """The candidate rank that follows ``zone_orders`` at the current decision; None: wait.

    Raises :class:`OrdersInfeasible` when the orders cannot be followed: the AGV they put next
    is not a candidate and waiting for it is not allowed.
    """
    decision = _decision(process)
    passed = len(process.orders[decision.zone])
    order = list(zone_orders.get(decision.zone, ()))
    if passed >= len(order):
        raise OrdersInfeasible(f"the orders list only {len(order)} AGVs at zone {decision.zone}")
    wanted = order[passed]
    for rank, candidate in enumerate(decision.candidates):
        if candidate.agv == wanted:
            if decision.can_wait and _claims_too_early(process, candidate, zone_orders):
                return None
            return rank
    if not decision.can_wait:
        raise OrdersInfeasible(
            f"AGV {wanted} cannot pass zone {decision.zone} next: the candidates are "
            f"{[c.agv for c in decision.candidates]} and waiting is not allowed"
        )
    return None


def follow_orders(instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]]) -> DispatchProcess:
    """Run the process to the end following ``zone_orders``; returns the finished process.

    Raises :class:`OrdersInfeasible` if the process cannot produce exactly these orders. For
    conflict-free orders that only happens with corridors of two or more single tracks (see
    :mod:`agv_rl.dispatch`): a passage without a rival may then go automatically against them.
    """
    process = DispatchProcess(instance)
    while not process.done:
        rank = choice_for_orders(process, zone_orders)
        if rank is None:
            process.wait()
        else:
            process.dispatch(rank)
    for zone, order in process.zone_orders().items():
        if order != list(zone_orders.get(zone, ())):
            raise OrdersInfeasible(
                f"the dispatch process could not follow the order at zone {zone}: it gave "
                f"{order} instead of {list(zone_orders.get(zone, ()))}"
            )
    return process


def _claims_too_early(
    process: DispatchProcess, candidate: Candidate, zone_orders: Mapping[str, Sequence[AgvId]]
) -> bool:
    """Whether going now would claim a track that the orders give to an AGV from the other end.

    A corridor is claimed whole on entry, so an AGV the orders let through a later track of it
    first (in the other direction) must get there before this one enters.
    """
    plan = process.plan
    for track, direction in candidate.claims:
        order = list(zone_orders.get(track[0], ()))
        for rival in plan.rivals.get((track, -direction), ()):
            rival_id = plan.agvs[rival.index].id
            not_yet_in = process.position[rival.index] <= rival.at
            if not_yet_in and order.index(rival_id) < order.index(candidate.agv):
                return True
    return False


def _decision(process: DispatchProcess) -> Decision:
    if process.decision is None:
        raise OrdersInfeasible("the process is finished: nothing is left to decide")
    return process.decision
