"""Dispatching given zone orders: how an ordering (a solver's, say) plays out in the process."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from agv_rl.dispatch import Decision, DispatchProcess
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
            return rank
    if not decision.can_wait:
        raise OrdersInfeasible(
            f"AGV {wanted} cannot pass zone {decision.zone} next: the candidates are "
            f"{[c.agv for c in decision.candidates]} and waiting is not allowed"
        )
    return None


def follow_orders(instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]]) -> DispatchProcess:
    """Run the process to the end following ``zone_orders``; returns the finished process."""
    process = DispatchProcess(instance)
    while not process.done:
        rank = choice_for_orders(process, zone_orders)
        if rank is None:
            process.wait()
        else:
            process.dispatch(rank)
    return process


def _decision(process: DispatchProcess) -> Decision:
    if process.decision is None:
        raise OrdersInfeasible("the process is finished: nothing is left to decide")
    return process.decision
