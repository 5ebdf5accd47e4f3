"""The earliest timetable of :mod:`agv_rl.timetable`, compiled with numba when it is installed.

Why. Large-neighbourhood search takes the earliest timetable of every sub-solution it keeps (and
of every merge it tries), and at 200 AGVs the plain version, dictionaries of nodes and edges
built afresh each time, took 11 to 65 ms of the search's one Python thread each time, CPU the
CP-SAT workers beside it could have had (issue 11). The same longest paths over arrays,
compiled, take 1.5 to 2.6 ms there, turning the orders into arrays and the times back into a
timetable included (benchmarks/timetable_speed.py).

What it computes. Exactly :func:`agv_rl.timetable.earliest_timetable`'s times: the same
difference constraints (zone time, lane lengths, the zone orders, headways and their no-overtaking
check, single tracks) and the longest paths from the same release bounds, all in integers.
Whenever the kernel finds the orders infeasible, the plain function is run instead, so every
error is the reference's own, word for word; ``tests/test_fast_paths.py`` compares the two on
feasible and infeasible orders. Orders with a frozen past (``lower_bounds``) always take the
plain path.

How the instance maps onto arrays (:class:`VisitTables`, built once per instance): a *visit* is
one (AGV, zone of its route), numbered AGV by AGV along the routes; its enter time is node
``2 v`` and its leave time node ``2 v + 1``. The orders become, per zone, its visits in order.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.instance import AgvId, Instance
from agv_rl.jit import NUMBA, compiled

FEASIBLE, INFEASIBLE = 0, 1


@dataclass(frozen=True)
class VisitTables:
    """The static part of an instance's difference constraints, as arrays."""

    keys: tuple[tuple[AgvId, str], ...]  # visit -> (AGV id, zone)
    visit_of: Mapping[tuple[AgvId, str], int]
    zones: tuple[str, ...]  # zone index -> name (the instance's zones)
    zone_time: int
    low: np.ndarray  # (visits,) earliest enter
    latest_enter: np.ndarray  # (visits,) enter window end
    latest_leave: np.ndarray
    next_visit: np.ndarray  # (visits,) the same AGV's next visit, -1 at its last zone
    length_out: np.ndarray  # (visits,) length of the lane to the next visit (0 at the last)
    headway_out: np.ndarray  # (visits,) headway of that lane
    zone_out: np.ndarray  # (visits,) zone index of the next visit, -1 at the last
    # head-on pairs on single tracks: the first travels from -> to; their four visits
    track_first_from: np.ndarray
    track_first_to: np.ndarray
    track_second_from: np.ndarray
    track_second_to: np.ndarray

    @classmethod
    def of(cls, instance: Instance) -> VisitTables:
        keys = tuple((agv.id, zone) for agv in instance.agvs for zone in agv.route)
        visit_of = {key: v for v, key in enumerate(keys)}
        zone_index = {zone: z for z, zone in enumerate(instance.zones)}
        count = len(keys)
        low = np.empty(count, dtype=np.int64)
        latest_enter = np.empty(count, dtype=np.int64)
        latest_leave = np.empty(count, dtype=np.int64)
        next_visit = np.full(count, -1, dtype=np.int64)
        length_out = np.zeros(count, dtype=np.int64)
        headway_out = np.zeros(count, dtype=np.int64)
        zone_out = np.full(count, -1, dtype=np.int64)
        for agv in instance.agvs:
            for position, zone in enumerate(agv.route):
                v = visit_of[(agv.id, zone)]
                low[v], latest_enter[v] = instance.enter_bounds(agv, zone)
                latest_leave[v] = instance.leave_bounds(agv, zone)[1]
                if position + 1 < len(agv.route):
                    after = agv.route[position + 1]
                    lane = instance.lane(zone, after)
                    next_visit[v] = v + 1
                    length_out[v], headway_out[v], zone_out[v] = lane.length, lane.headway, zone_index[after]
        pairs = [
            (
                visit_of[(first.id, from_zone)],
                visit_of[(first.id, to_zone)],
                visit_of[(second.id, from_zone)],
                visit_of[(second.id, to_zone)],
            )
            for first, second, from_zone, to_zone in instance.opposite_single_track_pairs()
        ]
        track = np.array(pairs, dtype=np.int64).reshape(-1, 4)
        return cls(
            keys,
            visit_of,
            instance.zones,
            instance.zone_time,
            low,
            latest_enter,
            latest_leave,
            next_visit,
            length_out,
            headway_out,
            zone_out,
            np.ascontiguousarray(track[:, 0]),
            np.ascontiguousarray(track[:, 1]),
            np.ascontiguousarray(track[:, 2]),
            np.ascontiguousarray(track[:, 3]),
        )

    def kernel_arguments(self) -> tuple[Any, ...]:
        """The static arrays :func:`_earliest` takes after the orders, in its order."""
        return (
            self.low,
            self.latest_enter,
            self.latest_leave,
            self.next_visit,
            self.length_out,
            self.headway_out,
            self.zone_out,
            self.track_first_from,
            self.track_first_to,
            self.track_second_from,
            self.track_second_to,
            self.zone_time,
        )

    def ordered_visits(self, zone_orders: Mapping[str, Sequence[AgvId]]) -> tuple[np.ndarray, np.ndarray]:
        """Every zone's visits in order, as offsets (one per zone, and the end) and visits."""
        visit_of = self.visit_of
        offsets = [0]
        visits: list[int] = []
        for zone in self.zones:
            visits.extend(visit_of[(agv_id, zone)] for agv_id in zone_orders.get(zone, ()))
            offsets.append(len(visits))
        return np.array(offsets, dtype=np.int64), np.array(visits, dtype=np.int64)


# instance -> its tables; an instance is immutable, and the weak reference lets it go
_TABLES: dict[int, tuple[weakref.ref[Instance], VisitTables]] = {}


def tables_of(instance: Instance) -> VisitTables:
    """The instance's :class:`VisitTables`, built at its first use."""
    found = _TABLES.get(id(instance))
    if found is not None and found[0]() is instance:
        return found[1]
    tables = VisitTables.of(instance)
    key = id(instance)
    _TABLES[key] = (weakref.ref(instance), tables)
    weakref.finalize(instance, _TABLES.pop, key, None)
    return tables


def kernel() -> Any:
    """The compiled longest paths, or None when numba is not installed or ``AGV_RL_NO_JIT`` is set."""
    return None if NUMBA is None else _earliest


def earliest_times(
    tables: VisitTables, zone_orders: Mapping[str, Sequence[AgvId]], check_windows: bool
) -> tuple[dict[tuple[AgvId, str], int], dict[tuple[AgvId, str], int]] | None:
    """Enter and leave times of the earliest timetable keeping ``zone_orders`` (which must list
    each AGV passing a zone exactly once), or None when the orders are infeasible."""
    offsets, visits = tables.ordered_visits(zone_orders)
    status, times = _earliest(offsets, visits, *tables.kernel_arguments(), check_windows)
    if status != FEASIBLE:
        return None
    found = times.tolist()
    return dict(zip(tables.keys, found[0::2], strict=True)), dict(zip(tables.keys, found[1::2], strict=True))


@compiled
def _earliest(
    offsets,
    visits,
    low,
    latest_enter,
    latest_leave,
    next_visit,
    length_out,
    headway_out,
    zone_out,
    first_from,
    first_to,
    second_from,
    second_to,
    zone_time,
    check_windows,
):  # type: ignore[no-untyped-def]
    count = low.shape[0]
    zones = offsets.shape[0] - 1
    nodes = 2 * count
    rank = np.empty(count, dtype=np.int64)
    for z in range(zones):
        for k in range(offsets[z], offsets[z + 1]):
            rank[visits[k]] = k - offsets[z]
    # edges (source node, target node, weight): t_target >= t_source + weight
    capacity = 4 * count + first_from.shape[0]
    source = np.empty(capacity, dtype=np.int64)
    target = np.empty(capacity, dtype=np.int64)
    weight = np.empty(capacity, dtype=np.int64)
    edges = 0
    for v in range(count):
        source[edges], target[edges], weight[edges] = 2 * v, 2 * v + 1, zone_time
        edges += 1
        if next_visit[v] >= 0:
            source[edges], target[edges], weight[edges] = 2 * v + 1, 2 * next_visit[v], length_out[v]
            edges += 1
    last_into = np.full(zones, -1, dtype=np.int64)  # per next zone: the last traveller towards it
    for z in range(zones):
        for k in range(offsets[z] + 1, offsets[z + 1]):
            source[edges], target[edges], weight[edges] = 2 * visits[k - 1] + 1, 2 * visits[k], 0
            edges += 1
        for k in range(offsets[z], offsets[z + 1]):
            v = visits[k]
            towards = zone_out[v]
            if towards < 0:
                continue
            before = last_into[towards]
            if before >= 0:
                if rank[next_visit[before]] > rank[next_visit[v]]:
                    return INFEASIBLE, low  # overtaking on the lane
                source[edges], target[edges], weight[edges] = 2 * before + 1, 2 * v + 1, headway_out[v]
                edges += 1
            last_into[towards] = v
        for k in range(offsets[z], offsets[z + 1]):
            towards = zone_out[visits[k]]
            if towards >= 0:
                last_into[towards] = -1
    for p in range(first_from.shape[0]):
        first_leads_from = rank[first_from[p]] < rank[second_from[p]]
        first_leads_to = rank[first_to[p]] < rank[second_to[p]]
        if first_leads_from != first_leads_to:
            return INFEASIBLE, low  # head-on on the single track
        if first_leads_from:  # the second gets on at `to` once the first came off there
            source[edges], target[edges], weight[edges] = 2 * first_to[p], 2 * second_to[p] + 1, 0
        else:
            source[edges], target[edges], weight[edges] = 2 * second_from[p], 2 * first_from[p] + 1, 0
        edges += 1
    # adjacency by source (counting sort), then Kahn's order over non-negative weights
    start = np.zeros(nodes + 1, dtype=np.int64)
    indegree = np.zeros(nodes, dtype=np.int64)
    for e in range(edges):
        start[source[e] + 1] += 1
        indegree[target[e]] += 1
    for n in range(nodes):
        start[n + 1] += start[n]
    fill = start[:-1].copy()
    out_target = np.empty(edges, dtype=np.int64)
    out_weight = np.empty(edges, dtype=np.int64)
    for e in range(edges):
        slot = fill[source[e]]
        out_target[slot], out_weight[slot] = target[e], weight[e]
        fill[source[e]] += 1
    times = np.empty(nodes, dtype=np.int64)
    for v in range(count):
        times[2 * v], times[2 * v + 1] = low[v], low[v] + zone_time
    queue = np.empty(nodes, dtype=np.int64)
    tail = 0
    for n in range(nodes):
        if indegree[n] == 0:
            queue[tail] = n
            tail += 1
    head = 0
    while head < tail:
        n = queue[head]
        head += 1
        for slot in range(start[n], start[n + 1]):
            m = out_target[slot]
            if times[n] + out_weight[slot] > times[m]:
                times[m] = times[n] + out_weight[slot]
            indegree[m] -= 1
            if indegree[m] == 0:
                queue[tail] = m
                tail += 1
    if tail < nodes:
        return INFEASIBLE, low  # a waiting cycle
    if check_windows:
        for v in range(count):
            if times[2 * v + 1] > latest_leave[v] or times[2 * v] > latest_enter[v]:
                return INFEASIBLE, low
    return FEASIBLE, times
