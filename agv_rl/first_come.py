"""First come, first served finished over flat arrays: the first-come guard's look-ahead.

:meth:`agv_rl.dispatch.DispatchProcess.finish_first_come` finishes a process FCFS through the
process's own machinery (candidates as objects, ready sets by zone, a log), and the guard runs
one such completion for every choice it vets: at 200 to 500 AGVs that was nearly all of a
guarded rollout's time. :func:`finish` computes the same completion (the same orders, times,
window excess and objective, to the last bit) from a snapshot of the process, over lists indexed
by AGV, zone and lane, without touching the process and without building any candidate.

Why it is the same completion. FCFS from any state repeatedly takes the zone whose ready
passages could enter earliest (ties by zone rank, zones kept waiting skipped as the process skips
them) and lets its earliest arrival pass (ties by instance order). A zone's ready passages are
the heads of the lane queues into it and the AGVs starting there whose corridor is not held the
other way, and of the starters only the first in ``starting_order`` can be the earliest arrival.
Which passages are ready changes only at the zone passed, at the moving AGV's next zone and at
the zones where AGVs wait to claim a track the passage claimed or came off (as
``DispatchProcess._mark_stale`` argues), so only those zones are looked at again.

Giving up early. A completion is abandoned as soon as it can no longer be kept: a lower bound
on its window excess passes ``excess_above``, or that bound has reached ``excess_floor`` and a
lower bound on its objective passes ``objective_above``.

* The excess bound sums, per AGV, the larger of its overrun so far and the overrun it is already
  sure to have: an AGV cannot enter a zone before it arrives there, nor before the last AGV
  through the zone has left it, so once either passes its latest enter there, it overruns by at
  least the difference (later zones give the same, its undisturbed trip having no slack). Each
  term is computed as its overrun would be, so the bound never exceeds the final excess, to the
  last bit; and it is checked whenever an overrun grows, so it gives up no later than the process.
* The objective bound is what the finished AGVs cost plus, for every other AGV, its cost times
  its arrival at its next zone plus its undisturbed time from there to the end. It is summed
  incrementally, so it is compared with a margin far above its rounding error
  (:data:`BOUND_MARGIN`).

Measured (factory, 200 AGVs, the shipped policy guarded): the bounds give up late, saving only
a few percent of the passages; the flat arrays are what makes the look-ahead cheap.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

TOLERANCE = 1e-9  # as the first-come guard compares window excess
# relative margin of the objective bound: its incremental sum drifts by a few thousand roundings
# at most (about 1e-13 relative), far below this
BOUND_MARGIN = 1e-8
USE_COMPILED = True  # finish() runs the compiled kernel when numba is there (see compiled_kernel)
# The kernel is faster at any size (0.09 against 0.23 ms at 35 passages, 0.18 against 1.3 ms at
# 280), but loading numba and the kernel takes about 1 s once per process, more than all the
# look-aheads of a small instance (the paper instances have 6 to 84 passages): a process loads
# it for its first instance of at least this many passages, and uses it for every size after
COMPILED_FROM_PASSAGES = 200  # lowered to 0 once the kernel has run in this process


@dataclass(frozen=True)
class Tables:
    """The static part, flattened (built once per dispatch plan). Zones are numbered by rank,
    lanes (in travel direction) and single tracks in order of first use."""

    zone_time: int
    zone_ids: Mapping[str, int]
    lane_ids: Mapping[tuple[str, str], int]
    track_ids: Mapping[tuple[str, str], int]
    route: tuple[tuple[int, ...], ...]  # per AGV: zone ids
    lane_into: tuple[tuple[int, ...], ...]  # per AGV and position: lane id into it (-1 at the first)
    lane_out: tuple[tuple[int, ...], ...]  # per AGV and position: lane id out (-1 at the last)
    lane_in: tuple[tuple[int, ...], ...]  # per AGV and position: length of the lane into it
    headway_out: tuple[tuple[int, ...], ...]
    claims: tuple[tuple[tuple[tuple[int, int], ...], ...], ...]  # per AGV and position: (track, dir)
    releases: tuple[tuple[int, ...], ...]  # per AGV and position: track come off (-1: none)
    latest_enter: tuple[tuple[int, ...], ...]  # per AGV and position: enter_low + window
    remaining: tuple[tuple[int, ...], ...]
    window: tuple[int, ...]
    cost: tuple[float, ...]
    lanes_into_zone: tuple[tuple[int, ...], ...]  # per zone: the lane ids into it
    starting_order: tuple[tuple[int, ...], ...]  # per zone: AGVs starting there, by release
    rivals: Mapping[tuple[int, int], tuple[tuple[int, int], ...]]  # (track, dir) -> (AGV, at)
    total_passages: int
    # per zone, every passage through it by latest enter (ascending): the latest enters, and the
    # AGV and route position of each
    deadlines: tuple[tuple[int, ...], ...]
    deadline_agv: tuple[tuple[int, ...], ...]
    deadline_at: tuple[tuple[int, ...], ...]

    @cached_property
    def arrays(self) -> Any:
        """These tables as arrays for the compiled kernel (:class:`agv_rl.first_come_jit.ArrayTables`)."""
        from agv_rl.first_come_jit import ArrayTables

        return ArrayTables.of(self)

    @classmethod
    def of(cls, plan) -> Tables:  # plan: agv_rl.dispatch.DispatchPlan (imported by it)
        instance = plan.instance
        zone_ids = {zone: rank for zone, rank in plan.zone_rank.items()}
        lane_ids: dict[tuple[str, str], int] = {}
        track_ids: dict[tuple[str, str], int] = {}
        for agv in plan.agvs:
            for leg in zip(agv.route, agv.route[1:], strict=False):
                lane_ids.setdefault(leg, len(lane_ids))
            for claims in agv.claims:
                for track, _ in claims:
                    track_ids.setdefault(track, len(track_ids))
            for track in agv.releases:
                if track is not None:
                    track_ids.setdefault(track, len(track_ids))

        def legs(agv) -> list[tuple[str, str]]:
            return list(zip(agv.route, agv.route[1:], strict=False))

        lanes_into: list[list[int]] = [[] for _ in zone_ids]
        for zone, into in plan.legs_into.items():
            lanes_into[zone_ids[zone]] = [lane_ids[leg] for leg in into]
        starting: list[tuple[int, ...]] = [() for _ in zone_ids]
        for zone, order in plan.starting_order.items():
            starting[zone_ids[zone]] = order
        by_zone: list[list[tuple[int, int, int]]] = [[] for _ in zone_ids]
        for agv in plan.agvs:
            for at, zone in enumerate(agv.route):
                by_zone[zone_ids[zone]].append((agv.enter_low[at] + agv.window, agv.index, at))
        for passages in by_zone:
            passages.sort()
        rivals = {
            (track_ids[track], direction): tuple((rival.index, rival.at) for rival in found)
            for (track, direction), found in plan.rivals.items()
        }
        return cls(
            zone_time=instance.zone_time,
            zone_ids=zone_ids,
            lane_ids=lane_ids,
            track_ids=track_ids,
            route=tuple(tuple(zone_ids[z] for z in agv.route) for agv in plan.agvs),
            lane_into=tuple((-1, *(lane_ids[leg] for leg in legs(agv))) for agv in plan.agvs),
            lane_out=tuple((*(lane_ids[leg] for leg in legs(agv)), -1) for agv in plan.agvs),
            lane_in=tuple(agv.lane_in for agv in plan.agvs),
            headway_out=tuple(agv.headway_out for agv in plan.agvs),
            claims=tuple(
                tuple(tuple((track_ids[t], d) for t, d in claims) for claims in agv.claims)
                for agv in plan.agvs
            ),
            releases=tuple(
                tuple(-1 if t is None else track_ids[t] for t in agv.releases) for agv in plan.agvs
            ),
            latest_enter=tuple(tuple(low + agv.window for low in agv.enter_low) for agv in plan.agvs),
            remaining=tuple(agv.remaining for agv in plan.agvs),
            window=tuple(agv.window for agv in plan.agvs),
            cost=tuple(agv.cost for agv in plan.agvs),
            lanes_into_zone=tuple(tuple(lanes) for lanes in lanes_into),
            starting_order=tuple(starting),
            rivals=rivals,
            total_passages=plan.total_passages,
            deadlines=tuple(tuple(d for d, _, _ in passages) for passages in by_zone),
            deadline_agv=tuple(tuple(i for _, i, _ in passages) for passages in by_zone),
            deadline_at=tuple(tuple(k for _, _, k in passages) for passages in by_zone),
        )


@dataclass
class Snapshot:
    """The dynamic state of a process that FCFS reads, in the tables' numbering (copied: the
    completion never writes to the process)."""

    position: list[int]
    arrival: list[int]
    last_leave: list[int]  # the latest leave of every AGV (0 before its first passage)
    zone_free: list[int | None]  # per zone
    lane_free: list[int | None]  # per lane
    lane_queue: list[deque[int]]  # per lane
    track_direction: list[int]  # per track (meaningless while nobody holds it)
    track_holders: list[int]
    overrun: list[float]
    deferred: dict[int, frozenset[int]]  # waiting zone -> AGVs it passed up
    first: tuple[int, int, int, int] | None = None  # a passage to make first: AGV, position, enter, leave

    def copied(self, first: tuple[int, int, int, int] | None) -> Snapshot:
        """A copy for another completion (:func:`finish` uses its state up), with ``first``."""
        return Snapshot(
            position=list(self.position),
            arrival=list(self.arrival),
            last_leave=list(self.last_leave),
            zone_free=list(self.zone_free),
            lane_free=list(self.lane_free),
            lane_queue=[deque(queue) for queue in self.lane_queue],
            track_direction=list(self.track_direction),
            track_holders=list(self.track_holders),
            overrun=list(self.overrun),
            deferred=dict(self.deferred),
            first=first,
        )


def finish(
    tables: Tables,
    state: Snapshot,
    *,
    excess_above: float = math.inf,
    excess_floor: float = math.inf,
    objective_above: float = math.inf,
) -> tuple[float, float] | None:
    """``(window excess, objective)`` of the FCFS completion of ``state``, summed as the process
    sums them; None once it gives up (see the module docstring). ``state`` is used up.

    Compiled (:mod:`agv_rl.first_come_jit`, the same result to the last bit) when numba is
    installed, else :func:`finish_python`."""
    global COMPILED_FROM_PASSAGES
    compiled = compiled_kernel() if tables.total_passages >= COMPILED_FROM_PASSAGES else None
    if compiled is None:
        return finish_python(
            tables,
            state,
            excess_above=excess_above,
            excess_floor=excess_floor,
            objective_above=objective_above,
        )
    from agv_rl.first_come_jit import finish_compiled

    found = finish_compiled(compiled, tables.arrays, state, excess_above, excess_floor, objective_above)
    COMPILED_FROM_PASSAGES = 0  # loaded: from now on it serves every size
    return found


# run(first, excess_above, excess_floor, objective_above) -> finish's result (see finisher)
Finisher = Callable[[tuple[int, int, int, int] | None, float, float, float], tuple[float, float] | None]


def finisher(tables: Tables, state: Snapshot) -> Finisher:
    """:func:`finish` of ``state`` again and again, each time with another passage first:
    ``run(first, excess_above, excess_floor, objective_above)``, the same result as ``finish`` of
    ``state`` with that ``first``. ``state`` is not used up.

    Why. A look-ahead that lets every candidate of one decision pass in turn finishes the same
    state each time but for the passage made first, and turning the process into the kernel's
    arrays cost nearly as much as the completion itself at 480 AGVs; here they are built once and
    copied for each run (the kernel writes to them). The process ``state`` came from must not move
    while ``run`` is used."""
    global COMPILED_FROM_PASSAGES
    compiled = compiled_kernel() if tables.total_passages >= COMPILED_FROM_PASSAGES else None
    base = None
    if compiled is not None:
        from agv_rl.first_come_jit import finish_arrays, state_arrays

        base = state_arrays(tables.arrays, state)
        COMPILED_FROM_PASSAGES = 0  # loaded: from now on it serves every size

    def run(
        first: tuple[int, int, int, int] | None,
        excess_above: float,
        excess_floor: float,
        objective_above: float,
    ) -> tuple[float, float] | None:
        if base is None:  # the plain loop uses its snapshot up, so it gets a copy
            limits = dict(
                excess_above=excess_above, excess_floor=excess_floor, objective_above=objective_above
            )
            return finish_python(tables, state.copied(first), **limits)
        copies = tuple(array.copy() for array in base)
        return finish_arrays(
            compiled, tables.arrays, copies, first, excess_above, excess_floor, objective_above
        )

    return run


def compiled_kernel() -> Any:
    """The compiled completion, or None (no numba, ``AGV_RL_NO_JIT`` set, or ``USE_COMPILED``
    switched off, as the tests do to run the reference)."""
    if not USE_COMPILED:
        return None
    from agv_rl.first_come_jit import kernel

    return kernel()


def finish_python(
    tables: Tables,
    state: Snapshot,
    *,
    excess_above: float = math.inf,
    excess_floor: float = math.inf,
    objective_above: float = math.inf,
) -> tuple[float, float] | None:
    """:func:`finish` in plain Python: the reference the compiled kernel follows."""
    route, lane_into, lane_out = tables.route, tables.lane_into, tables.lane_out
    lane_in, headway_out, claims_of, releases_of = (
        tables.lane_in,
        tables.headway_out,
        tables.claims,
        tables.releases,
    )
    latest_enter, remaining, window, cost = tables.latest_enter, tables.remaining, tables.window, tables.cost
    lanes_into_zone, starting_order, rivals = tables.lanes_into_zone, tables.starting_order, tables.rivals
    zone_time = tables.zone_time
    position, arrival, last_leave = state.position, state.arrival, state.last_leave
    zone_free, lane_free, lane_queue = state.zone_free, state.lane_free, state.lane_queue
    direction_of, holders_of = state.track_direction, state.track_holders
    overrun, deferred = state.overrun, state.deferred
    zones = len(lanes_into_zone)
    start_from = [0] * zones

    def free_to_claim(claims: tuple[tuple[int, int], ...]) -> bool:
        for track, direction in claims:
            if holders_of[track] and direction_of[track] != direction:
                return False  # the corridor is held the other way
        return True

    def best_at(zone: int) -> tuple[int, int, int] | None:
        """``(earliest enter, zone, AGV)`` of the zone's first comer (the earliest ready arrival,
        ties by instance order), None if nothing is ready: sorting these picks the next passage.
        The ready passages are the heads of the lane queues into the zone, and of the AGVs yet to
        start there, the first in ``starting_order`` (the earliest release) that is ready."""
        best_arrival = best_agv = -1
        for lane in lanes_into_zone[zone]:
            queue = lane_queue[lane]
            if queue:
                head = queue[0]
                claims = claims_of[head][position[head]]
                if claims and not free_to_claim(claims):
                    continue
                arrives = arrival[head]
                if best_agv < 0 or arrives < best_arrival or (arrives == best_arrival and head < best_agv):
                    best_arrival, best_agv = arrives, head
        order = starting_order[zone]
        first, starters = start_from[zone], len(order)
        while first < starters and position[order[first]] > 0:
            first += 1  # skip the started prefix for good
        start_from[zone] = first
        for k in range(first, starters):
            index = order[k]
            if position[index] == 0:
                claims = claims_of[index][0]
                if claims and not free_to_claim(claims):
                    continue
                arrives = arrival[index]
                if best_agv < 0 or arrives < best_arrival or (arrives == best_arrival and index < best_agv):
                    best_arrival, best_agv = arrives, index
                break
        if best_agv < 0:
            return None
        free = zone_free[zone]
        return (best_arrival if free is None or free < best_arrival else free), zone, best_agv

    # per waiting zone, the AGVs yet to start there that the wait did not pass up (they were not
    # ready then: their corridor was held); no other starter can be a new candidate
    outside = {
        zone: [i for i in starting_order[zone] if position[i] == 0 and i not in passed_up]
        for zone, passed_up in deferred.items()
    }

    def passes_up_nobody_new(zone: int, passed_up: frozenset[int]) -> bool:
        """Whether every ready passage at waiting ``zone`` is one the wait passed up."""
        for lane in lanes_into_zone[zone]:
            queue = lane_queue[lane]
            if queue and queue[0] not in passed_up and free_to_claim(claims_of[queue[0]][position[queue[0]]]):
                return False
        for index in outside[zone]:
            if position[index] == 0 and free_to_claim(claims_of[index][0]):
                return False
        return True

    bests: dict[int, tuple[int, int, int]] = {}  # zones with a ready passage -> best_at(zone)
    for zone in range(zones):
        found = best_at(zone)
        if found is not None:
            bests[zone] = found
    bound = sum(
        cost[i] * (last_leave[i] if p == len(route[i]) else arrival[i] + remaining[i][p])
        for i, p in enumerate(position)
    )
    objective_limit = objective_above + BOUND_MARGIN * max(1.0, abs(objective_above))
    deadlines, deadline_agv, deadline_at = tables.deadlines, tables.deadline_agv, tables.deadline_at
    # per zone, how many of its deadlines its free time has passed (those already seen)
    seen = [0 if free is None else bisect_left(deadlines[z], free) for z, free in enumerate(zone_free)]
    foreseen = list(overrun)  # per AGV, a lower bound on its final overrun
    excess_bound = sum(foreseen)  # a lower bound on the final window excess
    passed = sum(position)
    total = tables.total_passages
    pending = state.first
    # the waiting zones to look at again: a zone's ready passages change only when it is dirty
    # (see below), so a wait that stood stands until then
    recheck = list(deferred)
    while True:
        if pending is not None:
            index, at, enter, leave = pending
            pending = None
            zone = route[index][at]
        else:
            if not bests:
                if passed < total:
                    raise RuntimeError(f"dispatch deadlock with AGVs at positions {position}")
                break
            if deferred and recheck:
                for waiting in recheck:
                    if waiting in deferred and not passes_up_nobody_new(waiting, deferred[waiting]):
                        del deferred[waiting]  # a new candidate arrived: decide again
            recheck = []
            if deferred:
                open_zones = [best for zone, best in bests.items() if zone not in deferred]
                if not open_zones:  # everyone left is waiting: look again at every zone
                    deferred.clear()
                    open_zones = list(bests.values())
                enter, zone, index = min(open_zones)
            else:
                enter, zone, index = min(bests.values())
            at = position[index]
            leave = enter + zone_time
            out = lane_out[index][at]
            if out >= 0:
                free = lane_free[out]
                if free is not None and free + headway_out[index][at] > leave:
                    leave = free + headway_out[index][at]
        # pass: AGV ``index`` through ``zone`` (its route position ``at``) from enter to leave
        last_leave[index] = leave
        zone_free[zone] = leave
        next_zone = -1  # the moving AGV's next zone, if it is the first comer there now
        if at > 0:
            lane_queue[lane_into[index][at]].popleft()
        released, claims = releases_of[index][at], claims_of[index][at]
        touched: list[int] = []  # single tracks claimed or come off
        if released >= 0:
            holders_of[released] -= 1
            touched.append(released)
        for track, direction in claims:
            direction_of[track] = direction
            holders_of[track] += 1
            touched.append(track)
        foresaw = False
        remaining_here, latest_here, agv_window = remaining[index], latest_enter[index], window[index]
        old_bound = arrival[index] + remaining_here[at]
        out = lane_out[index][at]
        if out >= 0:
            lane_free[out] = leave
            queue = lane_queue[out]
            queue.append(index)
            if len(queue) == 1:  # behind another AGV, it changes nothing there
                next_zone = route[index][at + 1]
            arrives = arrival[index] = leave + lane_in[index][at + 1]
            new_bound = arrives + remaining_here[at + 1]
            late = arrives - latest_here[at + 1]  # it cannot enter before arriving
            if late > 0 and late / agv_window > foreseen[index]:
                foreseen[index] = late / agv_window
                foresaw = True
        else:
            new_bound = leave
        position[index] = at + 1
        passed += 1
        # every AGV yet to pass ``zone`` enters it after ``leave``: those with an earlier latest
        # enter will overrun by at least the difference
        deadlines_here, first_unseen = deadlines[zone], seen[zone]
        if first_unseen < len(deadlines_here) and deadlines_here[first_unseen] < leave:
            agvs_here, ats_here = deadline_agv[zone], deadline_at[zone]
            while first_unseen < len(deadlines_here) and deadlines_here[first_unseen] < leave:
                late_agv = agvs_here[first_unseen]
                if position[late_agv] <= ats_here[first_unseen]:
                    late_by = (leave - deadlines_here[first_unseen]) / window[late_agv]
                    if late_by > foreseen[late_agv]:
                        foreseen[late_agv] = late_by
                        foresaw = True
                first_unseen += 1
            seen[zone] = first_unseen
        dirty = [zone] if next_zone < 0 or next_zone == zone else [zone, next_zone]
        for track in touched:
            for direction in (1, -1):
                for rival, rival_at in rivals.get((track, direction), ()):
                    if position[rival] == rival_at and route[rival][rival_at] not in dirty:
                        dirty.append(route[rival][rival_at])
        # the process's max(enter - latest, leave - latest - zone time): leave >= enter + zone time
        late = leave - latest_here[at] - zone_time
        if late > 0 and late / agv_window > overrun[index]:  # as max(overrun, late / window)
            overrun[index] = late / agv_window
            if overrun[index] > foreseen[index]:  # checked as the process checks it, foreseen or not
                foreseen[index] = overrun[index]
            foresaw = True
        if foresaw:
            excess_bound = sum(foreseen)
            if excess_bound > excess_above + TOLERANCE:
                return None  # the window excess can no longer come in at or under ``excess_above``
        bound += cost[index] * (new_bound - old_bound)
        if excess_bound >= excess_floor and bound > objective_limit:
            return None  # the objective can no longer come in at or under ``objective_above``
        recheck = recheck + dirty if recheck else dirty
        for zone in dirty:
            found = best_at(zone)
            if found is None:
                bests.pop(zone, None)
            else:
                bests[zone] = found
    objective = sum(c * float(leave) for c, leave in zip(cost, last_leave, strict=True))
    return sum(overrun), objective


def snapshot_lists(
    tables: Tables,
    zone_free: Mapping[str, int],
    lane_free: Mapping[tuple[str, str], int],
    lane_queue: Mapping[tuple[str, str], Sequence[int]],
    track_use: Mapping[tuple[str, str], tuple[int, int]],
) -> tuple[list[int | None], list[int | None], list[deque[int]], list[int], list[int]]:
    """The process's dicts keyed by names as the tables' lists."""
    zones: list[int | None] = [None] * len(tables.zone_ids)
    for zone, free in zone_free.items():
        zones[tables.zone_ids[zone]] = free
    lanes: list[int | None] = [None] * len(tables.lane_ids)
    for leg, free in lane_free.items():
        lanes[tables.lane_ids[leg]] = free
    queues: list[deque[int]] = [deque() for _ in tables.lane_ids]
    for leg, queue in lane_queue.items():
        queues[tables.lane_ids[leg]].extend(queue)
    directions = [0] * len(tables.track_ids)
    holders = [0] * len(tables.track_ids)
    for track, (direction, count) in track_use.items():
        directions[tables.track_ids[track]] = direction
        holders[tables.track_ids[track]] = count
    return zones, lanes, queues, directions, holders
