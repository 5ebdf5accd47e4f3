"""Zone orders in, earliest timetable out.

With every zone order fixed, the model's constraints become difference constraints
``t_b >= t_a + w`` with non-negative ``w`` (MODEL.md, "What is known"). The earliest times are
then the longest paths from the release bounds through that graph, and since the objective
only grows with the times, they are also the optimal timetable for those orders. A cycle in
the graph, or an earliest time past its window, proves the orders infeasible.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Mapping, Sequence

from agv_rl.errors import OrdersInfeasible
from agv_rl.instance import AgvId, Instance
from agv_rl.schedule import Key, Schedule

# A node is (AGV id, zone, is_leave); an edge (target, weight) means t_target >= t_source + w.
Node = tuple[AgvId, str, bool]


def earliest_timetable(
    instance: Instance,
    zone_orders: Mapping[str, Sequence[AgvId]],
    *,
    check_windows: bool = True,
    status: str = "feasible",
    lower_bounds: Mapping[Node, int] | None = None,
) -> Schedule:
    """The earliest timetable that keeps ``zone_orders``.

    Raises :class:`OrdersInfeasible` with the reason when the orders are inconsistent (not a
    permutation of the AGVs at a zone, overtaking, head-on on a single track, a cycle) or, with
    ``check_windows``, when an earliest time lies past its window. ``lower_bounds`` raises the
    start of chosen times above their window's lower bound (a frozen past, "not before now").
    """
    _check_orders_cover_zones(instance, zone_orders)
    if lower_bounds is None:
        fast = _compiled_times(instance, zone_orders, check_windows)
        if fast is not None:
            return Schedule(instance, *fast, status)
    edges = _difference_edges(instance, zone_orders)
    times = _longest_paths(instance, edges, lower_bounds or {})
    enter = {(a, z): t for (a, z, is_leave), t in times.items() if not is_leave}
    leave = {(a, z): t for (a, z, is_leave), t in times.items() if is_leave}
    if check_windows:
        _check_windows(instance, enter, leave)
    return Schedule(instance, enter, leave, status)


# Compiling the kernel (or loading it from numba's cache) takes about a second once per process,
# more than every timetable of a small instance costs: a process loads it for its first instance
# of at least this many visits (AGV, zone) and uses it for every size after
COMPILED_FROM_VISITS = 400  # lowered to 0 once the kernel has run in this process
USE_COMPILED = True  # the tests switch it off to run the reference


def _compiled_times(
    instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]], check_windows: bool
) -> tuple[dict[Key, int], dict[Key, int]] | None:
    """The earliest enter and leave times by :mod:`agv_rl.timetable_jit`, or None: no kernel, a
    small instance before it is loaded, or orders it finds infeasible (the plain path then says
    why, in its own words)."""
    global COMPILED_FROM_VISITS
    if not USE_COMPILED:
        return None
    from agv_rl import timetable_jit

    if timetable_jit.kernel() is None:
        return None
    if COMPILED_FROM_VISITS and _visits(instance) < COMPILED_FROM_VISITS:
        return None  # not loaded yet, and not worth loading for this instance
    found = timetable_jit.earliest_times(timetable_jit.tables_of(instance), zone_orders, check_windows)
    COMPILED_FROM_VISITS = 0
    return found


def _visits(instance: Instance) -> int:
    return sum(len(agv.route) for agv in instance.agvs)


def _check_orders_cover_zones(instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]]) -> None:
    for zone, expected in instance.agvs_at.items():
        if not expected:
            continue
        given = list(zone_orders.get(zone, ()))
        if set(given) != set(expected) or len(given) != len(expected):
            raise OrdersInfeasible(
                f"the order at zone {zone} must list each AGV passing it exactly once: "
                f"expected {sorted(expected, key=str)}, got {given}"
            )
    unknown = set(zone_orders) - set(instance.zones)
    if unknown:
        raise OrdersInfeasible(f"orders given for unknown zones {sorted(unknown)}")


def _difference_edges(
    instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]]
) -> dict[Node, list[tuple[Node, int]]]:
    edges: dict[Node, list[tuple[Node, int]]] = {}

    def add(source: Node, target: Node, weight: int) -> None:
        edges.setdefault(source, []).append((target, weight))

    rank = {zone: {a: i for i, a in enumerate(order)} for zone, order in zone_orders.items()}
    for agv in instance.agvs:
        for zone in agv.route:
            add((agv.id, zone, False), (agv.id, zone, True), instance.zone_time)
        for from_zone, to_zone in agv.legs:
            length = instance.lane(from_zone, to_zone).length
            add((agv.id, from_zone, True), (agv.id, to_zone, False), length)
    for zone, order in zone_orders.items():
        for first, second in itertools.pairwise(order):
            add((first, zone, True), (second, zone, False), 0)
    _add_headway_edges(instance, zone_orders, rank, add)
    _add_single_track_edges(instance, rank, add)
    return edges


def _add_headway_edges(instance, zone_orders, rank, add) -> None:  # type: ignore[no-untyped-def]
    """Consecutive AGVs on the same lane and direction keep the headway, and their order."""
    for lane in instance.lanes:
        for from_zone, to_zone in ((lane.from_zone, lane.to_zone), (lane.to_zone, lane.from_zone)):
            travellers = [
                a
                for a in zone_orders.get(from_zone, ())
                if (from_zone, to_zone) in instance.agv_by_id[a].legs
            ]
            arrivals = sorted(travellers, key=lambda a: rank[to_zone][a])
            if arrivals != travellers:
                raise OrdersInfeasible(
                    f"overtaking on lane {from_zone}->{to_zone}: AGVs leave {from_zone} in order "
                    f"{travellers} but reach {to_zone} in order {arrivals}"
                )
            for first, second in itertools.pairwise(travellers):
                add((first, from_zone, True), (second, from_zone, True), lane.headway)


def _add_single_track_edges(instance, rank, add) -> None:  # type: ignore[no-untyped-def]
    """Head-on pairs on one track: the second may only enter once the first came off."""
    for forward, backward, from_zone, to_zone in instance.opposite_single_track_pairs():
        a, b = forward.id, backward.id
        a_first_at_from = rank[from_zone][a] < rank[from_zone][b]
        a_first_at_to = rank[to_zone][a] < rank[to_zone][b]
        if a_first_at_from != a_first_at_to:
            raise OrdersInfeasible(
                f"AGVs {a} and {b} would meet head-on on the single track {from_zone}-{to_zone}: "
                f"the orders at {from_zone} and {to_zone} disagree about who goes first"
            )
        if a_first_at_from:
            add((a, to_zone, False), (b, to_zone, True), 0)
        else:
            add((b, from_zone, False), (a, from_zone, True), 0)


def _longest_paths(
    instance: Instance, edges: Mapping[Node, list[tuple[Node, int]]], lower_bounds: Mapping[Node, int]
) -> dict[Node, int]:
    """Kahn's topological order; every edge carries a non-negative weight."""
    times: dict[Node, int] = {}
    indegree: dict[Node, int] = {}
    for agv in instance.agvs:
        for zone in agv.route:
            low = instance.earliest_enter[(agv.id, zone)]
            enter, leave = (agv.id, zone, False), (agv.id, zone, True)
            times[enter] = max(low, lower_bounds.get(enter, low))
            times[leave] = max(low + instance.zone_time, lower_bounds.get(leave, 0))
            indegree.setdefault((agv.id, zone, False), 0)
            indegree.setdefault((agv.id, zone, True), 0)
    for targets in edges.values():
        for target, _ in targets:
            indegree[target] += 1
    ready = deque(node for node, degree in indegree.items() if degree == 0)
    done = 0
    while ready:
        node = ready.popleft()
        done += 1
        for target, weight in edges.get(node, ()):
            times[target] = max(times[target], times[node] + weight)
            indegree[target] -= 1
            if indegree[target] == 0:
                ready.append(target)
    if done < len(indegree):
        stuck = sorted({(a, z) for (a, z, _), d in indegree.items() if d > 0}, key=str)[:4]
        raise OrdersInfeasible(f"the zone orders contradict each other (a waiting cycle through {stuck})")
    return times


def _check_windows(instance: Instance, enter: Mapping[Key, int], leave: Mapping[Key, int]) -> None:
    for agv in instance.agvs:
        for zone in agv.route:
            _, latest = instance.leave_bounds(agv, zone)
            if leave[(agv.id, zone)] > latest:
                raise OrdersInfeasible(
                    f"AGV {agv.id} cannot leave {zone} before {leave[(agv.id, zone)]}, "
                    f"past the end of its window {latest}"
                )
            _, latest = instance.enter_bounds(agv, zone)
            if enter[(agv.id, zone)] > latest:
                raise OrdersInfeasible(
                    f"AGV {agv.id} cannot enter {zone} before {enter[(agv.id, zone)]}, "
                    f"past the end of its window {latest}"
                )
