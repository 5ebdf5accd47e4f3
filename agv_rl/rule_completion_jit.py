"""A rule's first-come-guarded completion, compiled with numba: the auto guard's look-ahead.

Why. The auto guard finishes each of its look-aheads by several rules (Smith's rule, least slack,
...), each choice of a rule vetted by the first-come guard, and at 100 to 200 AGVs those
completions were nearly all of a rollout's time (12 s a rollout on average, up to 37 s). Of one
completion at 150 AGVs only a tenth was the compiled FCFS completions that vet the choices; the
rest was the dispatch process in Python (its ready sets, candidates and log), the rule's columns
and the snapshots handed to the kernel. This kernel runs the whole completion over arrays.

What it computes. What :func:`agv_rl.policies.policy_guard.finish_with_policy` computes for a
rule, guarded, from a process at a decision: the same passages in the same order and the same
outcome, to the last bit (``tests/test_rule_completion.py`` runs both on the same states). Each
decision is the process's: the zone whose ready passages could enter earliest (ties by zone
rank, zones kept waiting skipped as the process skips them), its candidates every ready passage
there (the heads of the lane queues into it and the AGVs yet to start there whose corridor is
free), sorted by arrival, ties by instance order. The rule ranks them by its column as the
encoder computes it (clipped, rounded to float32, as :meth:`agv_rl.policies.rules.RulePolicy.choose`
reads it), and its choice stands if the FCFS completion after it (the compiled one of
:mod:`agv_rl.first_come_jit`) is at least as good as the standing one, else the first comer
passes. Without numba, or with ``AGV_RL_NO_JIT=1``, the Python completion runs instead. The first
call after an install compiles the kernel (about 20 s on a 2-core machine), cached on disk after
that (about 0.7 s to load in each process).

The helpers below are the sections of :func:`agv_rl.first_come_jit._finish` that this loop
shares; that kernel keeps its own copies inlined by hand, because there a call per passage
costs more than the passage (0.44 against 0.04 ms an FCFS completion at 150 AGVs, measured
when it called these). Here they run once per passage of a completion whose time is the FCFS
completions it starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from typing import Any

import numpy as np

from agv_rl.first_come import BOUND_MARGIN, TOLERANCE
from agv_rl.first_come_jit import (
    COMPENSATED_SUM,
    DEADLOCK,
    DONE,
    GAVE_UP,
    NONE_TIME,
    ArrayTables,
    _earlier,
    _finish,
    _free_to_claim,
    _total,
    state_arrays,
)
from agv_rl.jit import NUMBA as _NUMBA
from agv_rl.jit import compiled as _compiled

# the columns a rule ranks by (agv_rl.policies.rules: _CANDIDATE_VALUES and _DERIVED), by code
FEATURES = ("arrival", "release", "weight", "slack", "remaining_time", "time_left")
ARRIVAL, RELEASE, WEIGHT, SLACK, REMAINING_TIME, TIME_LEFT = range(len(FEATURES))
TINY32 = float(np.finfo(np.float32).tiny)  # the least cost a rule divides by (rules._per_cost)


def available() -> bool:
    """Whether the kernel can run (numba installed, ``AGV_RL_NO_JIT`` unset)."""
    return _NUMBA is not None


def finish_with_rules_compiled(
    arrays: ArrayTables,
    state: Any,
    rules: Sequence[tuple[int, bool, bool]],
    agv_columns: tuple[np.ndarray, np.ndarray, float, float, float, float],
    give_up_above: float,
    pool: Executor | None = None,
) -> list[tuple[float, float, np.ndarray, np.ndarray] | None]:
    """For each of ``rules`` (feature code, per cost, highest first), in order: ``(window
    excess, objective, AGVs, zones)`` of the rule's guarded completion of ``state`` (a
    :class:`agv_rl.first_come.Snapshot` with no passage first), the AGV and zone of every passage
    it makes, in order; None once its window excess passes ``give_up_above`` (or its FCFS
    completion's does, where it starts). ``agv_columns``: the AGVs' releases and weights, the time
    scale, the largest weight and cost, the feature limit. The state's arrays are built once, and
    with ``pool`` the completions run side by side (the kernel holds no GIL; each works on its own
    copy of the state, so the results are the same)."""
    state_of = state_arrays(arrays, state)
    static = arrays.static()

    def one(rule: tuple[int, bool, bool]) -> tuple[float, float, np.ndarray, np.ndarray] | None:
        copies = [part.copy() for part in state_of] if len(rules) > 1 else state_of
        return _run(static, copies, arrays.total_passages, rule, agv_columns, give_up_above)

    if pool is None or len(rules) < 2:
        return [one(rule) for rule in rules]
    return list(pool.map(one, rules))


def _run(
    static: tuple[Any, ...],
    state_of: Sequence[np.ndarray],
    total_passages: int,
    rule: tuple[int, bool, bool],
    agv_columns: tuple[np.ndarray, np.ndarray, float, float, float, float],
    give_up_above: float,
) -> tuple[float, float, np.ndarray, np.ndarray] | None:
    feature, per_cost, highest_first = rule
    release, weight, time_scale, max_weight, max_cost, limit = agv_columns
    passage_agv = np.empty(total_passages, dtype=np.int64)
    passage_zone = np.empty(total_passages, dtype=np.int64)
    status, excess, objective, count = _rule_finish(
        *static,
        *state_of,
        feature,
        per_cost,
        highest_first,
        release,
        weight,
        float(time_scale),
        float(max_weight),
        float(max_cost),
        float(limit),
        float(give_up_above),
        COMPENSATED_SUM,
        passage_agv,
        passage_zone,
    )
    if status == DEADLOCK:
        raise RuntimeError("dispatch deadlock in the rule's completion")
    if status == GAVE_UP:
        return None
    return excess, objective, passage_agv[:count], passage_zone[:count]


@_compiled
def _refresh_best(  # type: ignore[no-untyped-def]
    zone,
    position,
    arrival,
    zone_free,
    queue_buf,
    queue_head,
    queue_len,
    queue_ptr,
    zone_lane_ptr,
    zone_lane,
    start_ptr,
    start_agv,
    start_from,
    claim_ptr,
    claim_track,
    claim_dir,
    holders,
    direction_of,
    has_best,
    best_enter,
    best_agv,
):
    """``best_at(zone)`` of the reference: the zone's first comer (the earliest ready arrival,
    ties by instance order) and its earliest enter, into ``has_best``, ``best_enter`` and
    ``best_agv``. Of the AGVs yet to start there only the first ready one in starting order can
    be the first comer; ``start_from`` skips the started prefix for good."""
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
        has_best[zone] = True
        best_enter[zone] = _enter(found_arrival, zone_free[zone])
        best_agv[zone] = found_agv


@_compiled
def _enter(arrives, free):  # type: ignore[no-untyped-def]
    """When an AGV arriving at ``arrives`` can enter a zone free from ``free`` (NONE_TIME: never used)."""
    return arrives if free == NONE_TIME or free < arrives else free


@_compiled
def _passes_up_nobody_new(  # type: ignore[no-untyped-def]
    waiting,
    position,
    passed_up,
    queue_buf,
    queue_head,
    queue_len,
    queue_ptr,
    zone_lane_ptr,
    zone_lane,
    start_ptr,
    start_agv,
    claim_ptr,
    claim_track,
    claim_dir,
    holders,
    direction_of,
):
    """Whether every ready passage at waiting zone ``waiting`` is one its wait passed up."""
    for k in range(zone_lane_ptr[waiting], zone_lane_ptr[waiting + 1]):
        lane = zone_lane[k]
        if queue_len[lane] > 0:
            head = queue_buf[queue_ptr[lane] + queue_head[lane]]
            if not passed_up[waiting, head] and _free_to_claim(
                head, position[head], claim_ptr, claim_track, claim_dir, holders, direction_of
            ):
                return False
    for k in range(start_ptr[waiting], start_ptr[waiting + 1]):
        index = start_agv[k]
        if (
            position[index] == 0
            and not passed_up[waiting, index]
            and _free_to_claim(index, 0, claim_ptr, claim_track, claim_dir, holders, direction_of)
        ):
            return False
    return True


@_compiled
def _next_zone(  # type: ignore[no-untyped-def]
    has_best,
    best_enter,
    deferred,
    deferred_count,
    recheck,
    any_recheck,
    position,
    passed_up,
    queue_buf,
    queue_head,
    queue_len,
    queue_ptr,
    zone_lane_ptr,
    zone_lane,
    start_ptr,
    start_agv,
    claim_ptr,
    claim_track,
    claim_dir,
    holders,
    direction_of,
):
    """The zone of the next passage (the earliest enter among the zones not kept waiting, ties
    by rank), after ending the waits a new candidate reached (only the zones in ``recheck`` can
    have one, and ``recheck`` is cleared); -1 if no zone has a ready passage. Also returns the
    number of zones left waiting."""
    zones = len(has_best)
    open_any = False
    for z in range(zones):
        if has_best[z]:
            open_any = True
            break
    if not open_any:
        return -1, deferred_count
    if deferred_count > 0 and any_recheck:
        for waiting in range(zones):
            if (
                recheck[waiting]
                and deferred[waiting]
                and not _passes_up_nobody_new(
                    waiting,
                    position,
                    passed_up,
                    queue_buf,
                    queue_head,
                    queue_len,
                    queue_ptr,
                    zone_lane_ptr,
                    zone_lane,
                    start_ptr,
                    start_agv,
                    claim_ptr,
                    claim_track,
                    claim_dir,
                    holders,
                    direction_of,
                )
            ):
                deferred[waiting] = False  # a new candidate arrived: decide again
                deferred_count -= 1
    for z in range(zones):
        recheck[z] = False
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
    return chosen, deferred_count


@_compiled
def _leave_of(index, at, enter, zone_time, lane_out, lane_free, headway_out):  # type: ignore[no-untyped-def]
    """When AGV ``index`` entering its ``at``-th zone at ``enter`` can leave it: after the zone
    time, and no sooner than the headway behind the last AGV onto its lane out."""
    leave = enter + zone_time
    out = lane_out[index, at]
    if out >= 0:
        free = lane_free[out]
        if free != NONE_TIME and free + headway_out[index, at] > leave:
            leave = free + headway_out[index, at]
    return leave


@_compiled
def _move(  # type: ignore[no-untyped-def]
    index,
    at,
    zone,
    leave,
    route,
    lane_into,
    lane_out,
    lane_in,
    claim_ptr,
    claim_track,
    claim_dir,
    releases,
    position,
    arrival,
    last_leave,
    zone_free,
    lane_free,
    queue_buf,
    queue_head,
    queue_len,
    queue_ptr,
    direction_of,
    holders,
    touched,
):
    """Pass AGV ``index`` through ``zone`` (its route position ``at``), leaving at ``leave``: the
    state's part of a passage. Returns how many single tracks it claimed or came off (listed in
    ``touched``) and its next zone if it is the first comer there now (else -1)."""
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
    out = lane_out[index, at]
    if out >= 0:
        lane_free[out] = leave
        tail = queue_ptr[out] + queue_head[out] + queue_len[out]
        queue_buf[tail] = index
        queue_len[out] += 1
        if queue_len[out] == 1:  # behind another AGV, it changes nothing there
            next_zone = route[index, at + 1]
        arrival[index] = leave + lane_in[index, at + 1]
    position[index] = at + 1
    return touched_count, next_zone


@_compiled
def _mark_dirty(  # type: ignore[no-untyped-def]
    zone, next_zone, touched, touched_count, route, rival_ptr, rival_agv, rival_at, position, dirty, is_dirty
):
    """The zones whose ready passages the last passage can have changed, into ``dirty``; their
    count. The zone passed, the moving AGV's next zone, and the zones where AGVs wait to claim a
    track the passage claimed or came off."""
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
    return refresh


@_compiled
def _encoded(value, limit):  # type: ignore[no-untyped-def]
    """A feature as the encoder stores it: clipped, then rounded to float32."""
    if value < -limit:
        value = -limit
    elif value > limit:
        value = limit
    return np.float64(np.float32(value))


@_compiled
def _rule_key(  # type: ignore[no-untyped-def]
    feature,
    per_cost,
    highest_first,
    agv,
    at,
    arrives,
    enter,
    now,
    scale,
    release,
    weight,
    max_weight,
    cost,
    max_cost,
    latest_enter,
    remaining,
    limit,
):
    """The value the rule ranks candidate ``agv`` by, lowest first (the rules' ``_column``)."""
    if feature == ARRIVAL:
        key = _encoded((arrives - now) / scale, limit)
    elif feature == RELEASE:
        key = _encoded((release[agv] - now) / scale, limit)
    elif feature == WEIGHT:
        key = _encoded(weight[agv] / max_weight, limit)
    elif feature == SLACK:
        key = _encoded((latest_enter[agv, at] - enter) / scale, limit)
    elif feature == REMAINING_TIME:
        key = _encoded(remaining[agv, at] / scale, limit)
    else:  # TIME_LEFT: the wait to arrive (if any) and the undisturbed rest of the route
        key = max(_encoded((arrives - now) / scale, limit), 0.0) + _encoded(remaining[agv, at] / scale, limit)
    if per_cost:
        key = key / max(_encoded(cost[agv] / max_cost, limit), TINY32)
    return -key if highest_first else key


@_compiled
def _at_least_as_good(excess, objective, other_excess, other_objective):  # type: ignore[no-untyped-def]
    """:meth:`agv_rl.policies.guard.Outcome.at_least_as_good_as`."""
    if abs(excess - other_excess) > TOLERANCE:
        return excess < other_excess
    return objective <= other_objective + TOLERANCE


@_compiled
def _rule_finish(  # type: ignore[no-untyped-def]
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
    feature,
    per_cost,
    highest_first,
    release,
    weight,
    time_scale,
    max_weight,
    max_cost,
    limit,
    give_up_above,
    compensated,
    passage_agv,
    passage_zone,
):
    """The loop of :func:`finish_with_rules_compiled`; (status, excess, objective, passages)."""
    zones = len(zone_lane_ptr) - 1
    agvs = len(route_len)
    unlimited = np.inf

    def first_come(first, excess_above, objective_limit):  # type: ignore[no-untyped-def]
        """The FCFS completion of a copy of the state (after ``first``, if its AGV is >= 0)."""
        return _finish(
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
            position.copy(),
            arrival.copy(),
            last_leave.copy(),
            zone_free.copy(),
            lane_free.copy(),
            queue_buf.copy(),
            queue_head.copy(),
            queue_len.copy(),
            direction_of.copy(),
            holders.copy(),
            overrun.copy(),
            deferred.copy(),
            passed_up,  # read only
            first,
            excess_above,
            excess_above,
            objective_limit,
            compensated,
        )

    first = np.full(4, -1, dtype=np.int64)
    status, standing_excess, standing_objective = first_come(first, unlimited, unlimited)
    if status == DEADLOCK:
        return DEADLOCK, 0.0, 0.0, 0
    if standing_excess > give_up_above + TOLERANCE:
        return GAVE_UP, 0.0, 0.0, 0  # as the Python completion gives up on its FCFS start

    start_from = np.zeros(zones, dtype=np.int64)
    touched = np.empty(1 + (claim_ptr[:, 1:] - claim_ptr[:, :-1]).max(), dtype=np.int64)
    has_best = np.zeros(zones, dtype=np.bool_)
    best_enter = np.zeros(zones, dtype=np.int64)
    best_agv = np.zeros(zones, dtype=np.int64)
    is_dirty = np.zeros(zones, dtype=np.bool_)
    dirty = np.zeros(zones, dtype=np.int64)
    recheck = np.zeros(zones, dtype=np.bool_)
    candidates = np.empty(agvs, dtype=np.int64)
    deferred_count = 0
    for z in range(zones):
        if deferred[z]:
            deferred_count += 1
            recheck[z] = True
    any_recheck = deferred_count > 0
    for z in range(zones):
        dirty[z] = z
    refresh = zones
    passed = 0
    for i in range(agvs):
        passed += position[i]
    count = 0
    while True:
        for d in range(refresh):
            zone = dirty[d]
            is_dirty[zone] = False
            _refresh_best(
                zone,
                position,
                arrival,
                zone_free,
                queue_buf,
                queue_head,
                queue_len,
                queue_ptr,
                zone_lane_ptr,
                zone_lane,
                start_ptr,
                start_agv,
                start_from,
                claim_ptr,
                claim_track,
                claim_dir,
                holders,
                direction_of,
                has_best,
                best_enter,
                best_agv,
            )
        zone, deferred_count = _next_zone(
            has_best,
            best_enter,
            deferred,
            deferred_count,
            recheck,
            any_recheck,
            position,
            passed_up,
            queue_buf,
            queue_head,
            queue_len,
            queue_ptr,
            zone_lane_ptr,
            zone_lane,
            start_ptr,
            start_agv,
            claim_ptr,
            claim_track,
            claim_dir,
            holders,
            direction_of,
        )
        any_recheck = False
        if zone < 0:
            if passed < total:
                return DEADLOCK, 0.0, 0.0, 0
            break
        # the decision's candidates: every ready passage at the zone, sorted by arrival
        n = 0
        for k in range(zone_lane_ptr[zone], zone_lane_ptr[zone + 1]):
            lane = zone_lane[k]
            if queue_len[lane] > 0:
                head = queue_buf[queue_ptr[lane] + queue_head[lane]]
                if _free_to_claim(
                    head, position[head], claim_ptr, claim_track, claim_dir, holders, direction_of
                ):
                    candidates[n] = head
                    n += 1
        for k in range(start_ptr[zone], start_ptr[zone + 1]):
            index = start_agv[k]
            if position[index] == 0 and _free_to_claim(
                index, 0, claim_ptr, claim_track, claim_dir, holders, direction_of
            ):
                candidates[n] = index
                n += 1
        for a in range(1, n):  # insertion sort: a decision has a few candidates
            agv = candidates[a]
            b = a - 1
            while b >= 0 and not _earlier(arrival[candidates[b]], candidates[b], arrival[agv], agv):
                candidates[b + 1] = candidates[b]
                b -= 1
            candidates[b + 1] = agv
        free = zone_free[zone]
        now = best_enter[zone]
        pick = 0
        best_key = 0.0
        for c in range(n):
            agv = candidates[c]
            enter = _enter(arrival[agv], free)
            key = _rule_key(
                feature,
                per_cost,
                highest_first,
                agv,
                position[agv],
                arrival[agv],
                enter,
                now,
                time_scale,
                release,
                weight,
                max_weight,
                cost,
                max_cost,
                latest_enter,
                remaining,
                limit,
            )
            if c == 0 or key < best_key:  # the first of equals
                pick, best_key = c, key
        index = candidates[0]  # the first comer, unless the rule's choice stands
        if pick != 0:
            agv = candidates[pick]
            at = position[agv]
            enter = _enter(arrival[agv], free)
            first[0], first[1], first[2] = agv, at, enter
            first[3] = _leave_of(agv, at, enter, zone_time, lane_out, lane_free, headway_out)
            objective_above = standing_objective + TOLERANCE
            objective_limit = objective_above + BOUND_MARGIN * max(1.0, abs(objective_above))
            status, excess, objective = first_come(first, standing_excess, objective_limit)
            if status == DEADLOCK:
                return DEADLOCK, 0.0, 0.0, 0
            if status == DONE and _at_least_as_good(excess, objective, standing_excess, standing_objective):
                standing_excess, standing_objective = excess, objective
                index = agv
        at = position[index]
        enter = _enter(arrival[index], free)
        leave = _leave_of(index, at, enter, zone_time, lane_out, lane_free, headway_out)
        touched_count, next_zone = _move(
            index,
            at,
            zone,
            leave,
            route,
            lane_into,
            lane_out,
            lane_in,
            claim_ptr,
            claim_track,
            claim_dir,
            releases,
            position,
            arrival,
            last_leave,
            zone_free,
            lane_free,
            queue_buf,
            queue_head,
            queue_len,
            queue_ptr,
            direction_of,
            holders,
            touched,
        )
        passage_agv[count] = index
        passage_zone[count] = zone
        count += 1
        passed += 1
        refresh = _mark_dirty(
            zone,
            next_zone,
            touched,
            touched_count,
            route,
            rival_ptr,
            rival_agv,
            rival_at,
            position,
            dirty,
            is_dirty,
        )
        late = leave - latest_enter[index, at] - zone_time  # the process's overrun, as _finish takes it
        if late > 0 and late / window[index] > overrun[index]:
            overrun[index] = late / window[index]
            if _total(overrun, compensated) > give_up_above + TOLERANCE:
                return GAVE_UP, 0.0, 0.0, 0  # the window excess only grows
        for d in range(refresh):
            recheck[dirty[d]] = True
        any_recheck = True
    leaves = np.empty(agvs, dtype=np.float64)
    for i in range(agvs):
        leaves[i] = cost[i] * float(last_leave[i])
    return DONE, _total(overrun, compensated), _total(leaves, compensated), count
