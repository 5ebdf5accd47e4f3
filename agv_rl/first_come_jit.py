"""The first-come completion of :mod:`agv_rl.first_come`, compiled with numba when it is installed.

Why. The first-come guard runs one FCFS completion for every choice it vets, and at 200 AGVs that
was about 60% of a guarded rollout's time even over flat Python lists (issue 10 asks for a
guarded 200-AGV proposal within 2 s). The same loop over numpy arrays, compiled, runs it in a
small fraction of that.

What it computes. Exactly what :func:`agv_rl.first_come.finish_python` computes, statement for
statement: the same passages in the same order, the same integer times, and every float summed
in the same order, so the window excess and objective are equal to the last bit, and it gives up
at the same passage (``tests/test_fast_paths.py`` runs both on the same states). The Python
function stays the reference and the fallback: without numba (``pip install 'agv-rl[fast]'``),
or with ``AGV_RL_NO_JIT=1``, it is what runs.

How the Python structures map onto arrays. Per-AGV and per-position tables become 2-D arrays
padded to the longest route; variable-length lists (lanes into a zone, starters, single-track
claims, rivals, deadlines) become offset arrays ("CSR"); ``None`` times become ``NONE_TIME``,
far below any real time; each lane's FIFO queue is a ring buffer as long as the number of
passages that can ever enter that lane; the waits (``deferred``) are a flag per zone and a
zone-by-AGV table of the AGVs each wait passed up.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.jit import NUMBA as _NUMBA
from agv_rl.jit import compiled as _compiled

NONE_TIME = -(2**40)  # a zone or lane never used: below every time, as None is in the reference
GAVE_UP, DONE, DEADLOCK = 0, 1, 2
# Python's sum() of floats is compensated (Neumaier) from 3.12 on and plain before: the kernel
# sums as the reference's sum() does on the running interpreter
COMPENSATED_SUM = sys.version_info >= (3, 12)


def kernel() -> Any:
    """The compiled completion, or None when numba is not installed or ``AGV_RL_NO_JIT`` is set."""
    return None if _NUMBA is None else _finish


@dataclass(frozen=True)
class ArrayTables:
    """:class:`agv_rl.first_come.Tables` as arrays (built once per plan)."""

    zone_time: int
    total_passages: int
    route: np.ndarray  # (agvs, width) zone ids, -1 past the end
    route_len: np.ndarray
    lane_into: np.ndarray
    lane_out: np.ndarray
    lane_in: np.ndarray
    headway_out: np.ndarray
    claim_ptr: (
        np.ndarray
    )  # (agvs, width + 1): claims of (i, p) are claim_*[claim_ptr[i, p]: claim_ptr[i, p + 1]]
    claim_track: np.ndarray
    claim_dir: np.ndarray
    releases: np.ndarray
    latest_enter: np.ndarray
    remaining: np.ndarray
    window: np.ndarray  # float64
    cost: np.ndarray
    zone_lane_ptr: np.ndarray  # lanes into zone z: zone_lane[zone_lane_ptr[z]: zone_lane_ptr[z + 1]]
    zone_lane: np.ndarray
    start_ptr: np.ndarray  # AGVs starting at zone z, by release
    start_agv: np.ndarray
    rival_ptr: np.ndarray  # key 2 * track + (0 for direction 1, 1 for -1)
    rival_agv: np.ndarray
    rival_at: np.ndarray
    deadline_ptr: np.ndarray
    deadline: np.ndarray
    deadline_agv: np.ndarray
    deadline_at: np.ndarray
    queue_ptr: np.ndarray  # lane l's ring buffer: queue_ptr[l]..queue_ptr[l + 1]

    def static(self) -> tuple[Any, ...]:
        """The tables as the kernels take them, in their order."""
        return (
            self.zone_time,
            self.total_passages,
            self.route,
            self.route_len,
            self.lane_into,
            self.lane_out,
            self.lane_in,
            self.headway_out,
            self.claim_ptr,
            self.claim_track,
            self.claim_dir,
            self.releases,
            self.latest_enter,
            self.remaining,
            self.window,
            self.cost,
            self.zone_lane_ptr,
            self.zone_lane,
            self.start_ptr,
            self.start_agv,
            self.rival_ptr,
            self.rival_agv,
            self.rival_at,
            self.deadline_ptr,
            self.deadline,
            self.deadline_agv,
            self.deadline_at,
            self.queue_ptr,
        )

    @classmethod
    def of(cls, tables: Any) -> ArrayTables:  # tables: agv_rl.first_come.Tables
        agvs = len(tables.route)
        width = max(len(r) for r in tables.route)

        def padded(rows: Any, fill: int = -1, dtype: Any = np.int64) -> np.ndarray:
            out = np.full((agvs, width), fill, dtype=dtype)
            for i, row in enumerate(rows):
                out[i, : len(row)] = row
            return out

        claim_ptr = np.zeros((agvs, width + 1), dtype=np.int64)
        tracks: list[int] = []
        directions: list[int] = []
        for i, per_position in enumerate(tables.claims):
            for p in range(width):
                claim_ptr[i, p] = len(tracks)
                for track, direction in per_position[p] if p < len(per_position) else ():
                    tracks.append(track)
                    directions.append(direction)
            claim_ptr[i, width] = len(tracks)
        rival_lists = [()] * (2 * len(tables.track_ids))
        for (track, direction), found in tables.rivals.items():
            rival_lists[2 * track + (0 if direction == 1 else 1)] = found
        rival_ptr, rival_flat = _csr(rival_lists)
        lane_ptr, lane_flat = _csr(tables.lanes_into_zone)
        start_ptr, start_flat = _csr(tables.starting_order)
        deadline_ptr, deadline_flat = _csr(tables.deadlines)
        _, deadline_agv = _csr(tables.deadline_agv)
        _, deadline_at = _csr(tables.deadline_at)
        capacity = np.zeros(len(tables.lane_ids), dtype=np.int64)
        for outs in tables.lane_out:
            for lane in outs:
                if lane >= 0:
                    capacity[lane] += 1
        queue_ptr = np.concatenate(([0], np.cumsum(capacity))).astype(np.int64)
        return cls(
            zone_time=int(tables.zone_time),
            total_passages=int(tables.total_passages),
            route=padded(tables.route),
            route_len=np.array([len(r) for r in tables.route], dtype=np.int64),
            lane_into=padded(tables.lane_into),
            lane_out=padded(tables.lane_out),
            lane_in=padded(tables.lane_in, 0),
            headway_out=padded(tables.headway_out, 0),
            claim_ptr=claim_ptr,
            claim_track=np.array(tracks, dtype=np.int64),
            claim_dir=np.array(directions, dtype=np.int64),
            releases=padded(tables.releases),
            latest_enter=padded(tables.latest_enter, 0),
            remaining=padded(tables.remaining, 0),
            window=np.array(tables.window, dtype=np.float64),
            cost=np.array(tables.cost, dtype=np.float64),
            zone_lane_ptr=lane_ptr,
            zone_lane=lane_flat,
            start_ptr=start_ptr,
            start_agv=start_flat,
            rival_ptr=rival_ptr,
            rival_agv=np.array([agv for agv, _ in rival_flat], dtype=np.int64),
            rival_at=np.array([at for _, at in rival_flat], dtype=np.int64),
            deadline_ptr=deadline_ptr,
            deadline=deadline_flat,
            deadline_agv=deadline_agv,
            deadline_at=deadline_at,
            queue_ptr=queue_ptr,
        )


def state_arrays(arrays: ArrayTables, state: Any) -> tuple[np.ndarray, ...]:
    """A :class:`agv_rl.first_come.Snapshot` as the kernels' state arrays, in their order (fresh
    copies: the kernels write to them)."""
    zones = len(arrays.zone_lane_ptr) - 1
    agvs = len(arrays.route_len)
    queue_buf = np.zeros(int(arrays.queue_ptr[-1]), dtype=np.int64)
    queue_head = np.zeros(len(arrays.queue_ptr) - 1, dtype=np.int64)
    queue_len = np.zeros(len(arrays.queue_ptr) - 1, dtype=np.int64)
    for lane, queue in enumerate(state.lane_queue):
        base = arrays.queue_ptr[lane]
        for k, agv in enumerate(queue):
            queue_buf[base + k] = agv
        queue_len[lane] = len(queue)
    deferred = np.zeros(zones, dtype=np.bool_)
    passed_up = np.zeros((zones, agvs), dtype=np.bool_)
    for zone, agv_set in state.deferred.items():
        deferred[zone] = True
        passed_up[zone, list(agv_set)] = True
    return (
        np.array(state.position, dtype=np.int64),
        np.array(state.arrival, dtype=np.int64),
        np.array(state.last_leave, dtype=np.int64),
        np.array([NONE_TIME if f is None else f for f in state.zone_free], dtype=np.int64),
        np.array([NONE_TIME if f is None else f for f in state.lane_free], dtype=np.int64),
        queue_buf,
        queue_head,
        queue_len,
        np.array(state.track_direction, dtype=np.int64),
        np.array(state.track_holders, dtype=np.int64),
        np.array(state.overrun, dtype=np.float64),
        deferred,
        passed_up,
    )


def _csr(lists: Any) -> tuple[np.ndarray, Any]:
    """Offsets and the flattened items (an int64 array when the items are numbers)."""
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    flat: list[Any] = []
    for k, items in enumerate(lists):
        flat.extend(items)
        ptr[k + 1] = len(flat)
    if flat and isinstance(flat[0], tuple):
        return ptr, flat
    return ptr, np.array(flat, dtype=np.int64)


def finish_compiled(
    compiled: Any,
    arrays: ArrayTables,
    state: Any,  # agv_rl.first_come.Snapshot
    excess_above: float,
    excess_floor: float,
    objective_above: float,
) -> tuple[float, float] | None:
    """:func:`agv_rl.first_come.finish` through the compiled kernel; the same result."""
    return finish_arrays(
        compiled,
        arrays,
        state_arrays(arrays, state),
        state.first,
        excess_above,
        excess_floor,
        objective_above,
    )


def finish_arrays(
    compiled: Any,
    arrays: ArrayTables,
    state: tuple[np.ndarray, ...],  # state_arrays' (used up: the kernel writes to them)
    first: tuple[int, int, int, int] | None,
    excess_above: float,
    excess_floor: float,
    objective_above: float,
) -> tuple[float, float] | None:
    """:func:`finish_compiled` from the state arrays themselves, with ``first`` as the passage to
    make first (:attr:`agv_rl.first_come.Snapshot.first`)."""
    from agv_rl.first_come import BOUND_MARGIN

    first = first if first is not None else (-1, 0, 0, 0)
    objective_limit = objective_above + BOUND_MARGIN * max(1.0, abs(objective_above))
    status, excess, objective = compiled(
        *arrays.static(),
        *state,
        np.array(first, dtype=np.int64),
        float(excess_above),
        float(excess_floor),
        float(objective_limit),
        COMPENSATED_SUM,
    )
    if status == DEADLOCK:
        raise RuntimeError("dispatch deadlock in the first-come completion")
    return None if status == GAVE_UP else (excess, objective)


@_compiled
def _total(values, compensated):  # type: ignore[no-untyped-def]
    """``sum(values)`` as Python sums floats (Neumaier's compensation from 3.12 on)."""
    total = 0.0
    if not compensated:
        for x in values:
            total += x
        return total
    correction = 0.0
    for x in values:
        t = total + x
        if abs(total) >= abs(x):
            correction += (total - t) + x
        else:
            correction += (x - t) + total
        total = t
    if correction != 0.0 and abs(correction) != np.inf and correction == correction:
        total += correction
    return total


@_compiled
def _earlier(arrives, agv, found_arrival, found_agv):  # type: ignore[no-untyped-def]
    """Whether ``agv``, arriving at ``arrives``, comes before the first comer found so far (none
    while ``found_agv`` < 0; ties by instance order)."""
    return found_agv < 0 or arrives < found_arrival or (arrives == found_arrival and agv < found_agv)


@_compiled
def _free_to_claim(i, p, claim_ptr, claim_track, claim_dir, holders, direction_of):  # type: ignore[no-untyped-def]
    for k in range(claim_ptr[i, p], claim_ptr[i, p + 1]):
        track = claim_track[k]
        if holders[track] != 0 and direction_of[track] != claim_dir[k]:
            return False  # the corridor is held the other way
    return True


@_compiled
def _finish(  # type: ignore[no-untyped-def]  (one loop, as the reference's)
    zone_time,
    total,
    route,
    route_len,
    lane_into,
    lane_out,
    lane_in,
    headway_out,
    claim_ptr,
    claim_track,
    claim_dir,
    releases,
    latest_enter,
    remaining,
    window,
    cost,
    zone_lane_ptr,
    zone_lane,
    start_ptr,
    start_agv,
    rival_ptr,
    rival_agv,
    rival_at,
    deadline_ptr,
    deadlines,
    deadline_agv,
    deadline_at,
    queue_ptr,
    position,
    arrival,
    last_leave,
    zone_free,
    lane_free,
    queue_buf,
    queue_head,
    queue_len,
    direction_of,
    holders,
    overrun,
    deferred,
    passed_up,
    first,
    excess_above,
    excess_floor,
    objective_limit,
    compensated,
):
    """The loop of :func:`agv_rl.first_come.finish` over arrays; (status, excess, objective)."""
    tolerance = 1e-9
    zones = len(zone_lane_ptr) - 1
    agvs = len(route_len)
    start_from = np.zeros(zones, dtype=np.int64)
    # single tracks one passage claims or comes off: at most its claims and one release
    touched = np.empty(1 + (claim_ptr[:, 1:] - claim_ptr[:, :-1]).max(), dtype=np.int64)
    has_best = np.zeros(zones, dtype=np.bool_)
    best_enter = np.zeros(zones, dtype=np.int64)
    best_agv = np.zeros(zones, dtype=np.int64)
    is_dirty = np.zeros(zones, dtype=np.bool_)
    dirty = np.zeros(zones, dtype=np.int64)
    recheck = np.zeros(zones, dtype=np.bool_)
    deferred_count = 0
    for z in range(zones):
        if deferred[z]:
            deferred_count += 1
            recheck[z] = True
    any_recheck = deferred_count > 0

    # best_at for every zone (inlined below as a loop over the zones to refresh)
    for z in range(zones):
        dirty[z] = z
    refresh = zones
    terms = np.empty(agvs, dtype=np.float64)
    for i in range(agvs):
        p = position[i]
        if p == route_len[i]:
            terms[i] = cost[i] * last_leave[i]
        else:
            terms[i] = cost[i] * (arrival[i] + remaining[i, p])
    bound = _total(terms, compensated)
    seen = np.zeros(zones, dtype=np.int64)
    for z in range(zones):
        free = zone_free[z]
        if free != NONE_TIME:
            lo, hi = deadline_ptr[z], deadline_ptr[z + 1]
            k = lo
            while k < hi and deadlines[k] < free:  # bisect_left, linearly: run once
                k += 1
            seen[z] = k - lo
    foreseen = overrun.copy()
    excess_bound = _total(foreseen, compensated)
    passed = 0
    for i in range(agvs):
        passed += position[i]
    pending = first[0] >= 0
    while True:
        # refresh the best passage of the dirty zones (best_at in the reference)
        for d in range(refresh):
            zone = dirty[d]
            is_dirty[zone] = False
            found_arrival = -1
            found_agv = -1
            for k in range(zone_lane_ptr[zone], zone_lane_ptr[zone + 1]):
                lane = zone_lane[k]
                if queue_len[lane] > 0:
                    head = queue_buf[queue_ptr[lane] + queue_head[lane]]
                    hp = position[head]
                    if claim_ptr[head, hp] < claim_ptr[head, hp + 1] and not _free_to_claim(
                        head, hp, claim_ptr, claim_track, claim_dir, holders, direction_of
                    ):
                        continue
                    if _earlier(arrival[head], head, found_arrival, found_agv):
                        found_arrival = arrival[head]
                        found_agv = head
            lo, hi = start_ptr[zone], start_ptr[zone + 1]
            s = lo + start_from[zone]
            while s < hi and position[start_agv[s]] > 0:
                s += 1
            start_from[zone] = s - lo
            for k in range(s, hi):
                index = start_agv[k]
                if position[index] == 0:
                    if claim_ptr[index, 0] < claim_ptr[index, 1] and not _free_to_claim(
                        index, 0, claim_ptr, claim_track, claim_dir, holders, direction_of
                    ):
                        continue
                    if _earlier(arrival[index], index, found_arrival, found_agv):
                        found_arrival = arrival[index]
                        found_agv = index
                    break
            if found_agv < 0:
                has_best[zone] = False
            else:
                free = zone_free[zone]
                has_best[zone] = True
                best_enter[zone] = found_arrival if free == NONE_TIME or free < found_arrival else free
                best_agv[zone] = found_agv
        if pending:
            pending = False
            index, at, enter, leave = first[0], first[1], first[2], first[3]
            zone = route[index, at]
        else:
            open_any = False
            for z in range(zones):
                if has_best[z]:
                    open_any = True
                    break
            if not open_any:
                if passed < total:
                    return DEADLOCK, 0.0, 0.0
                break
            if deferred_count > 0 and any_recheck:
                for waiting in range(zones):
                    if recheck[waiting] and deferred[waiting]:
                        nobody_new = True
                        for k in range(zone_lane_ptr[waiting], zone_lane_ptr[waiting + 1]):
                            lane = zone_lane[k]
                            if queue_len[lane] > 0:
                                head = queue_buf[queue_ptr[lane] + queue_head[lane]]
                                if not passed_up[waiting, head] and _free_to_claim(
                                    head,
                                    position[head],
                                    claim_ptr,
                                    claim_track,
                                    claim_dir,
                                    holders,
                                    direction_of,
                                ):
                                    nobody_new = False
                                    break
                        if nobody_new:
                            for k in range(start_ptr[waiting], start_ptr[waiting + 1]):
                                index = start_agv[k]
                                if (
                                    position[index] == 0
                                    and not passed_up[waiting, index]
                                    and _free_to_claim(
                                        index, 0, claim_ptr, claim_track, claim_dir, holders, direction_of
                                    )
                                ):
                                    nobody_new = False
                                    break
                        if not nobody_new:
                            deferred[waiting] = False  # a new candidate arrived: decide again
                            deferred_count -= 1
            for z in range(zones):
                recheck[z] = False
            any_recheck = False
            chosen = -1
            if deferred_count > 0:
                for z in range(zones):
                    earlier = chosen < 0 or best_enter[z] < best_enter[chosen]
                    if has_best[z] and not deferred[z] and earlier:
                        chosen = z
                if chosen < 0:  # everyone left is waiting: look again at every zone
                    for z in range(zones):
                        deferred[z] = False
                    deferred_count = 0
            if chosen < 0:
                for z in range(zones):
                    if has_best[z] and (chosen < 0 or best_enter[z] < best_enter[chosen]):
                        chosen = z
            zone = chosen
            enter = best_enter[zone]
            index = best_agv[zone]
            at = position[index]
            leave = enter + zone_time
            out = lane_out[index, at]
            if out >= 0:
                free = lane_free[out]
                if free != NONE_TIME and free + headway_out[index, at] > leave:
                    leave = free + headway_out[index, at]
        # pass: AGV ``index`` through ``zone`` (its route position ``at``) from enter to leave
        last_leave[index] = leave
        zone_free[zone] = leave
        next_zone = -1
        if at > 0:
            lane = lane_into[index, at]
            queue_head[lane] += 1
            queue_len[lane] -= 1
        released = releases[index, at]
        touched_count = 0
        if released >= 0:
            holders[released] -= 1
            touched[touched_count] = released
            touched_count += 1
        for k in range(claim_ptr[index, at], claim_ptr[index, at + 1]):
            track = claim_track[k]
            direction_of[track] = claim_dir[k]
            holders[track] += 1
            touched[touched_count] = track
            touched_count += 1
        foresaw = False
        agv_window = window[index]
        old_bound = arrival[index] + remaining[index, at]
        out = lane_out[index, at]
        if out >= 0:
            lane_free[out] = leave
            tail = queue_ptr[out] + queue_head[out] + queue_len[out]
            queue_buf[tail] = index
            queue_len[out] += 1
            if queue_len[out] == 1:
                next_zone = route[index, at + 1]
            arrives = leave + lane_in[index, at + 1]
            arrival[index] = arrives
            new_bound = arrives + remaining[index, at + 1]
            late = arrives - latest_enter[index, at + 1]
            if late > 0 and late / agv_window > foreseen[index]:
                foreseen[index] = late / agv_window
                foresaw = True
        else:
            new_bound = leave
        position[index] = at + 1
        passed += 1
        lo = deadline_ptr[zone]
        hi = deadline_ptr[zone + 1]
        unseen = lo + seen[zone]
        if unseen < hi and deadlines[unseen] < leave:
            while unseen < hi and deadlines[unseen] < leave:
                late_agv = deadline_agv[unseen]
                if position[late_agv] <= deadline_at[unseen]:
                    late_by = (leave - deadlines[unseen]) / window[late_agv]
                    if late_by > foreseen[late_agv]:
                        foreseen[late_agv] = late_by
                        foresaw = True
                unseen += 1
            seen[zone] = unseen - lo
        refresh = 0
        dirty[refresh] = zone
        is_dirty[zone] = True
        refresh += 1
        if next_zone >= 0 and not is_dirty[next_zone]:
            dirty[refresh] = next_zone
            is_dirty[next_zone] = True
            refresh += 1
        for t in range(touched_count):
            track = touched[t]
            for side in range(2):
                key = 2 * track + side
                for k in range(rival_ptr[key], rival_ptr[key + 1]):
                    rival = rival_agv[k]
                    rival_pos = rival_at[k]
                    if position[rival] == rival_pos:
                        rival_zone = route[rival, rival_pos]
                        if not is_dirty[rival_zone]:
                            dirty[refresh] = rival_zone
                            is_dirty[rival_zone] = True
                            refresh += 1
        late = leave - latest_enter[index, at] - zone_time
        if late > 0 and late / agv_window > overrun[index]:
            overrun[index] = late / agv_window
            if overrun[index] > foreseen[index]:
                foreseen[index] = overrun[index]
            foresaw = True
        if foresaw:
            excess_bound = _total(foreseen, compensated)
            if excess_bound > excess_above + tolerance:
                return GAVE_UP, 0.0, 0.0
        bound += cost[index] * (new_bound - old_bound)
        if excess_bound >= excess_floor and bound > objective_limit:
            return GAVE_UP, 0.0, 0.0
        for d in range(refresh):
            recheck[dirty[d]] = True
        any_recheck = True
    leaves = np.empty(agvs, dtype=np.float64)
    for i in range(agvs):
        leaves[i] = cost[i] * float(last_leave[i])
    return DONE, _total(overrun, compensated), _total(leaves, compensated)
