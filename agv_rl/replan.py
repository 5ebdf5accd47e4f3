"""Re-planning at time ``now``: freeze the past, apply the changes, warm-start from the old plan.

How the past is frozen, and why this way:

* **One instance, every AGV kept.** A visit that is over still constrains the future (a headway
  behind an AGV that left a zone, the order on a lane it is driving along, a single track it
  occupies), so no AGV is cut out of the model: the re-plan instance keeps each AGV's whole
  route and ``fixed_times`` pins every time of the previous timetable that lies before ``now``.
* **Times that have not happened lie at or after ``now``.** The model bounds times from below
  only through an AGV's release (its windows move together), so:

  - an AGV that has not started gets ``release = max(release, now, delay)``; its window moves
    with it and keeps its ``d_max`` of slack. This is exact.
  - an AGV under way keeps its release, since moving its windows would push its frozen past out
    of them. Its only time whose bound is not implied by the frozen past is its *next event*
    (leaving the zone it is in, or entering the zone it drives to). When that bound is not
    already implied, the next event is **committed**: fixed at its earliest time under the
    previous zone orders adjusted for the changes. Everything after it stays free.
* **Windows that must grow** grow upwards only, so the frozen past stays inside them: an AGV
  under way that a change names (delayed, re-routed) keeps ``d_max`` of slack after its next
  event, and a commitment past its window end widens that window. Other AGVs keep their
  windows, so a delay that pushes them past their ends (stuck behind it on a lane) makes the
  re-plan infeasible, unless ``elastic_windows`` grows every window as far as the repaired
  previous plan needs. ``d_max`` is raised and the weight scaled with it, so
  ``weight / d_max``, and hence the objective, does not change.
* **Warm start.** The previous zone orders, with removed AGVs dropped and new visits appended
  (or, if a re-route makes those inconsistent, every zone sorted by planned or estimated times),
  give the earliest timetable that respects the frozen past and the commitments; clipped into
  the windows it is a complete hint.
* **Finished AGVs** (left their last zone before ``now``) cannot be re-routed or delayed: they
  have left the network; a new transport order is an added AGV.

A solver only sees equalities for the past (``fixed_times``), which is why commitments exist: a
per-time lower bound (``t >= now``) is not expressible otherwise. :meth:`Replan.check` verifies a
re-planned timetable against all of this, independently of the solver.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction
from functools import partial
from typing import Any

from agv_rl.changes import AddAgv, Change, ChangeRoute, Delay, RemoveAgv
from agv_rl.errors import InputError, InstanceError, OrdersInfeasible
from agv_rl.instance import Agv, AgvId, Instance
from agv_rl.schedule import Schedule
from agv_rl.timetable import earliest_timetable
from agv_rl.warmstart import clipped_to_windows

Node = tuple[AgvId, str, bool]  # (AGV, zone, is_leave), as in agv_rl.timetable
TimeKey = tuple[AgvId, str, str]  # (AGV, zone, "enter" | "leave"), as fixed_times wants


@dataclass(frozen=True)
class Replan:
    """The re-planning problem: its instance, what is fixed, and a warm start."""

    instance: Instance
    now: int
    frozen: Mapping[TimeKey, int]  # every previous time before now, of AGVs still planned
    committed: Mapping[TimeKey, int]  # next events of AGVs under way (see the module text)
    earliest: Mapping[TimeKey, int]  # lower bounds the re-plan must respect (now, delays)
    hint: Schedule | None
    hint_feasible: bool = False
    changed: frozenset[AgvId] = frozenset()  # AGVs a change named
    notes: tuple[str, ...] = ()
    widened: Mapping[AgvId, int] = field(default_factory=dict)  # AGV -> its new d_max

    @property
    def fixed_times(self) -> dict[TimeKey, int]:
        return {**self.frozen, **self.committed}

    def check(self, schedule: Schedule) -> list[str]:
        """What ``schedule`` gets wrong about the frozen past, ``now`` and the delays."""
        problems = []
        for (agv_id, zone, which), value in self.fixed_times.items():
            got = _time_of(schedule, (agv_id, zone, which == "leave"))
            if got != value:
                problems.append(f"AGV {agv_id} {which} {zone} moved from fixed {value} to {got}")
        for agv in schedule.instance.agvs:
            for node in route_nodes(agv):
                key = time_key(node)
                got = _time_of(schedule, node)
                if key not in self.frozen and got < self.now:
                    problems.append(f"AGV {agv.id} {key[2]} {node[1]} at {got}, before now={self.now}")
                if key in self.earliest and got < self.earliest[key]:
                    problems.append(f"AGV {agv.id} {key[2]} {node[1]} at {got}, before {self.earliest[key]}")
        return problems

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures for ``Result.info``."""
        return {
            "now": self.now,
            "frozen_times": len(self.frozen),
            "committed": [[a, z, w, t] for (a, z, w), t in self.committed.items()],
            "widened_d_max": {str(a): d for a, d in self.widened.items()},
            "hint_feasible": self.hint_feasible,
            "hint_objective": self.hint.objective if self.hint is not None and self.hint_feasible else None,
            "notes": list(self.notes),
        }


# ----- nodes and keys ----------------------------------------------------------------------
def route_nodes(agv: Agv) -> list[Node]:
    """The AGV's times in the order they happen: enter, leave, enter, leave, ..."""
    return [(agv.id, zone, is_leave) for zone in agv.route for is_leave in (False, True)]


def time_key(node: Node) -> TimeKey:
    agv_id, zone, is_leave = node
    return (agv_id, zone, "leave" if is_leave else "enter")


def _time_of(schedule: Schedule, node: Node) -> int:
    agv_id, zone, is_leave = node
    return (schedule.leave if is_leave else schedule.enter)[(agv_id, zone)]


def _offsets(instance: Instance, agv: Agv) -> dict[Node, int]:
    """Undisturbed time from entering the first zone to each of the AGV's times."""
    offsets: dict[Node, int] = {}
    time = 0
    for index, zone in enumerate(agv.route):
        if index:
            time += instance.lane(agv.route[index - 1], zone).length
        offsets[(agv.id, zone, False)] = time
        time += instance.zone_time
        offsets[(agv.id, zone, True)] = time
    return offsets


def _window_low(instance: Instance, node: Node) -> int:
    agv_id, zone, is_leave = node
    low = instance.earliest_enter[(agv_id, zone)]
    return low + instance.zone_time if is_leave else low


def _step(instance: Instance, agv: Agv, before: Node, node: Node) -> int:
    """The model's least gap between two consecutive times of one AGV."""
    if node[2]:
        return instance.zone_time
    return instance.lane(before[1], node[1]).length


# ----- building the re-plan ----------------------------------------------------------------
def build_replan(
    previous: Schedule, now: int, changes: Sequence[Change] = (), *, elastic_windows: bool = False
) -> Replan:
    """The re-planning problem at ``now`` after ``changes``; raises InputError on bad changes.

    ``elastic_windows``: also grow every other window as far as the repaired previous plan needs
    (AGVs stuck behind a delayed one, say), so that plan is always a valid answer.
    """
    if isinstance(now, bool) or not isinstance(now, int) or now < 0:
        raise InputError("now", now, "must be an integer time >= 0")
    base = previous.instance
    past = _past(previous, now)
    agvs, delays, fresh, changed = _apply_changes(base, past, list(changes))
    past = {node: t for node, t in past.items() if node[0] in agvs and node[0] not in fresh}
    started = {node[0] for node in past}
    instance = _with_agvs(
        base, [_released(base, agv, now, delays) if agv.id not in started else agv for agv in agvs.values()]
    )
    events = _next_events(instance, past, now, delays)
    bounds = {event.node: event.bound for event in events.values() if event.committed}
    earliest = _delay_bounds(instance, delays)
    earliest.update({time_key(node): bound for node, bound in bounds.items()})
    unplanned = _unplanned_visits(base, instance, fresh)
    repaired, notes = _repaired(previous, instance, unplanned, past, bounds, events)
    pins = {
        node: repaired[node] if repaired else _fallback_pin(previous, node, b) for node, b in bounds.items()
    }
    fit = repaired if elastic_windows and repaired is not None else {}
    instance, widened = _widen_windows(instance, pins, events, changed, fit)
    hint, feasible = _hint(instance, repaired)
    return Replan(
        instance=instance,
        now=now,
        frozen={time_key(node): t for node, t in past.items()},
        committed={time_key(node): t for node, t in pins.items()},
        earliest=earliest,
        hint=hint,
        hint_feasible=feasible,
        changed=frozenset(changed),
        notes=notes,
        widened=widened,
    )


def _past(previous: Schedule, now: int) -> dict[Node, int]:
    past: dict[Node, int] = {}
    for agv in previous.instance.agvs:
        for node in route_nodes(agv):
            value = _time_of(previous, node)
            if value < now:
                past[node] = value
    return past


def _apply_changes(
    base: Instance, past: Mapping[Node, int], changes: list[Change]
) -> tuple[dict[AgvId, Agv], list[tuple[str, Delay]], set[AgvId], set[AgvId]]:
    """The AGVs after the structural changes (in order), the delays, new ids, named ids."""
    agvs: dict[AgvId, Agv] = {agv.id: agv for agv in base.agvs}
    delays: list[tuple[str, Delay]] = []
    fresh: set[AgvId] = set()  # ids whose past (if any) is not theirs: added in this batch
    changed: set[AgvId] = set()
    for index, change in enumerate(changes):
        where = f"changes[{index}]"
        if isinstance(change, Delay):
            delays.append((where, change))
        elif isinstance(change, RemoveAgv):
            _known(agvs, change.agv, f"{where}.agv")
            del agvs[change.agv]
        elif isinstance(change, AddAgv):
            agv = _parse_agv(base, change.agv, f"{where}.agv")
            if agv.id in agvs:
                raise InputError(f"{where}.agv.id", agv.id, "an AGV with this id is already planned")
            agvs[agv.id] = agv
            fresh.add(agv.id)
        elif isinstance(change, ChangeRoute):
            _known(agvs, change.agv, f"{where}.agv")
            old = agvs[change.agv]
            if old.id not in fresh:
                _check_prefix(old, change.route, past, f"{where}.route")
            agvs[old.id] = _parse_agv(base, {**old.to_dict(), "route": list(change.route)}, where)
        else:
            raise InputError(where, change, "is not a Delay, AddAgv, RemoveAgv or ChangeRoute")
        changed.add(_named_agv(change))
    if not agvs:
        raise InputError("changes", len(changes), "would remove every AGV from the plan")
    for where, delay in delays:
        _check_delay(agvs, fresh, past, delay, where)
    return agvs, delays, fresh, changed


def _named_agv(change: Change) -> AgvId:
    if isinstance(change, AddAgv):
        return change.agv.id if isinstance(change.agv, Agv) else change.agv["id"]
    return change.agv


def _known(agvs: Mapping[AgvId, Agv], agv_id: AgvId, where: str) -> None:
    if agv_id not in agvs:
        raise InputError(where, agv_id, "no such AGV in the plan")


def _parse_agv(base: Instance, data: Agv | Mapping[str, Any], where: str) -> Agv:
    """Validate one AGV against the base topology; errors name the change's field."""
    if isinstance(data, Agv):
        data = data.to_dict()
    document = {**base.to_dict(), "agvs": [data]}
    try:
        return Instance.from_dict(document).agvs[0]
    except InstanceError as error:
        field_name = error.field.replace("agvs[0]", where, 1) if error.field.startswith("agvs[0]") else where
        raise InputError(field_name, error.value, error.problem) from None


def _entered_prefix(agv: Agv, past: Mapping[Node, int]) -> list[str]:
    """The zones the AGV has reached: entered before now, plus the one it drives to."""
    entered = [zone for zone in agv.route if (agv.id, zone, False) in past]
    if entered and (agv.id, entered[-1], True) in past and len(entered) < len(agv.route):
        entered.append(agv.route[len(entered)])  # it left its zone and is on the lane: no U-turn
    return entered


def _check_prefix(agv: Agv, route: Sequence[str], past: Mapping[Node, int], where: str) -> None:
    last = agv.route[-1]
    if (agv.id, last, True) in past:
        # it has left the network; a longer route would put it back on a lane it never took
        raise InputError(
            where,
            list(route),
            f"AGV {agv.id} finished its route (left {last} at "
            f"{past[(agv.id, last, True)]}, before now): add a new AGV instead",
        )
    prefix = _entered_prefix(agv, past)
    if list(route[: len(prefix)]) != prefix:
        raise InputError(
            where, list(route), f"must start with {prefix}, the zones AGV {agv.id} has already reached"
        )


def _check_delay(
    agvs: Mapping[AgvId, Agv], fresh: set[AgvId], past: Mapping[Node, int], delay: Delay, where: str
) -> None:
    _known(agvs, delay.agv, f"{where}.agv")
    agv = agvs[delay.agv]
    if delay.zone not in agv.route:
        raise InputError(f"{where}.zone", delay.zone, f"is not on the route of AGV {agv.id}")
    if agv.id not in fresh and (agv.id, delay.zone, False) in past:
        raise InputError(
            f"{where}.zone",
            delay.zone,
            f"AGV {agv.id} entered it at {past[(agv.id, delay.zone, False)]}, "
            "before now: only zones still ahead can be delayed",
        )


def _pace_bound(instance: Instance, agv: Agv, delays: list[tuple[str, Delay]], node: Node) -> int | None:
    """The latest bound the delays put on ``node`` (undisturbed pace back from each delay)."""
    offsets = _offsets(instance, agv)
    bounds = [
        delay.earliest_enter - offsets[(agv.id, delay.zone, False)] + offsets[node]
        for _, delay in delays
        if delay.agv == agv.id
    ]
    return max(bounds) if bounds else None


def _released(base: Instance, agv: Agv, now: int, delays: list[tuple[str, Delay]]) -> Agv:
    """An AGV that has not started: it cannot start before now, nor outrun its delays."""
    start = max(agv.release, now)
    paced = _pace_bound(base, agv, delays, (agv.id, agv.route[0], False))
    return replace(agv, release=start if paced is None else max(start, paced))


def _with_agvs(base: Instance, agvs: list[Agv]) -> Instance:
    return replace(base, agvs=tuple(agvs))


@dataclass(frozen=True)
class _NextEvent:
    """The first time of an AGV under way that has not happened yet."""

    node: Node
    implied: int  # the lower bound its frozen past and window already give
    bound: int  # the lower bound it must respect: now, or a delay's pace
    delayed: bool

    @property
    def committed(self) -> bool:
        return self.implied < self.bound


def _next_events(
    instance: Instance, past: Mapping[Node, int], now: int, delays: list[tuple[str, Delay]]
) -> dict[AgvId, _NextEvent]:
    events: dict[AgvId, _NextEvent] = {}
    for agv in instance.agvs:
        nodes = route_nodes(agv)
        if nodes[0] not in past:
            continue  # not started: its release carries the bound
        future = [index for index, node in enumerate(nodes) if node not in past]
        if not future:
            continue  # finished
        node, before = nodes[future[0]], nodes[future[0] - 1]
        implied = max(_window_low(instance, node), past[before] + _step(instance, agv, before, node))
        paced = _pace_bound(instance, agv, delays, node)
        bound = now if paced is None else max(now, paced)
        events[agv.id] = _NextEvent(node, implied, bound, paced is not None and paced > now)
    return events


def _delay_bounds(instance: Instance, delays: list[tuple[str, Delay]]) -> dict[TimeKey, int]:
    bounds: dict[TimeKey, int] = {}
    for _, delay in delays:
        key = (delay.agv, delay.zone, "enter")
        bounds[key] = max(bounds.get(key, 0), delay.earliest_enter)
    return bounds


def _repaired(
    previous: Schedule,
    instance: Instance,
    unplanned: set[tuple[AgvId, str]],
    past: Mapping[Node, int],
    bounds: Mapping[Node, int],
    events: Mapping[AgvId, _NextEvent],
) -> tuple[dict[Node, int] | None, tuple[str, ...]]:
    """The best earliest timetable that keeps the past, over a few adjustments of the old orders.

    Visits without a place in the previous orders (see :func:`_unplanned_visits`, or, more
    cautiously, every visit of a changed AGV not yet made) are appended last, or every zone is
    sorted by happened, planned or estimated times. Each candidate costs one longest-path pass;
    a change can make any one of them inconsistent (a re-routed AGV appended behind AGVs it is
    ahead of on a lane), so the best consistent one is kept: within the windows, then cheapest.
    None, with the first reason, if none fits.
    """
    lower = {**past, **bounds}
    cautious = unplanned | _changed_future_visits(previous, instance, past)
    order_sets = [
        orders
        for visits in (unplanned, cautious)
        for orders in (
            _adjusted_orders(previous, instance, visits),
            _orders_by_time(previous, instance, visits, past, events),
        )
    ]
    repaired, reason = _best_fitting(instance, order_sets, lower, past)
    if repaired is None:
        return None, (f"no warm start: the previous orders do not fit the changes ({reason})",)
    return repaired, ()


def _best_fitting(
    instance: Instance,
    order_sets: Sequence[Mapping[str, Sequence[AgvId]]],
    lower: Mapping[Node, int],
    kept: Mapping[Node, int],
    prepare: Callable[[Mapping[str, Sequence[AgvId]]], Mapping[str, Sequence[AgvId]]] | None = None,
) -> tuple[dict[Node, int] | None, str | None]:
    """The best earliest timetable over ``order_sets`` (each ``prepare``d first) that keeps the
    ``kept`` times: within the windows first, then cheapest. None, with the first reason, if no
    candidate fits."""
    candidates = []
    reasons = []
    for orders in order_sets:
        try:
            times = _earliest_with_bounds(instance, prepare(orders) if prepare else orders, lower)
            _check_past_kept(times, kept)
        except OrdersInfeasible as reason:
            reasons.append(str(reason))
            continue
        candidates.append((_window_excess(instance, times), _objective(instance, times), times))
    if not candidates:
        return None, reasons[0]
    return min(candidates, key=lambda c: (c[0], c[1]))[2], None


def _changed_future_visits(
    previous: Schedule, instance: Instance, past: Mapping[Node, int]
) -> set[tuple[AgvId, str]]:
    """Visits not yet made by AGVs whose route differs from the previous plan's."""
    old = previous.instance.agv_by_id
    return {
        (agv.id, zone)
        for agv in instance.agvs
        if agv.id not in old or old[agv.id].route != agv.route
        for zone in agv.route
        if (agv.id, zone, False) not in past
    }


def _window_excess(instance: Instance, times: Mapping[Node, int]) -> int:
    """How far, in total, times lie past their windows' ends."""
    excess = 0
    for agv in instance.agvs:
        for node in route_nodes(agv):
            excess += max(0, times[node] - _window_low(instance, node) - instance.window(agv))
    return excess


def _objective(instance: Instance, times: Mapping[Node, int]) -> float:
    return instance.objective_of({agv.id: times[(agv.id, agv.route[-1], True)] for agv in instance.agvs})


def _orders_by_time(
    previous: Schedule,
    instance: Instance,
    unplanned: set[tuple[AgvId, str]],
    past: Mapping[Node, int],
    events: Mapping[AgvId, _NextEvent],
) -> dict[str, list[AgvId]]:
    """Each zone's AGVs sorted by when they enter it: as happened, as planned, or estimated."""
    position = {agv.id: index for index, agv in enumerate(instance.agvs)}
    when: dict[tuple[AgvId, str], int] = {}
    for agv in instance.agvs:
        offsets = _offsets(instance, agv)
        event = events.get(agv.id)
        for zone in agv.route:
            node = (agv.id, zone, False)
            planned = None if (agv.id, zone) in unplanned else previous.enter.get((agv.id, zone))
            if node in past or planned is not None:
                when[(agv.id, zone)] = past.get(node, planned)  # type: ignore[assignment]
            elif event is not None and offsets[node] >= offsets[event.node]:
                start = max(event.implied, event.bound)  # undisturbed from its next event
                when[(agv.id, zone)] = start + offsets[node] - offsets[event.node]
            else:
                when[(agv.id, zone)] = instance.earliest_enter[(agv.id, zone)]
    return {
        zone: sorted(ids, key=lambda a, z=zone: (when[(a, z)], position[a]))
        for zone, ids in instance.agvs_at.items()
        if ids
    }


def _unplanned_visits(base: Instance, instance: Instance, fresh: set[AgvId]) -> set[tuple[AgvId, str]]:
    """Visits with no place in the previous orders: all of an added AGV's, and a re-routed AGV's
    from where its new route leaves the old one (before that, it approaches each zone as planned)."""
    unplanned: set[tuple[AgvId, str]] = set()
    for agv in instance.agvs:
        old = None if agv.id in fresh else base.agv_by_id.get(agv.id)
        shared = 0
        if old is not None:
            while shared < min(len(old.route), len(agv.route)) and old.route[shared] == agv.route[shared]:
                shared += 1
        unplanned.update((agv.id, zone) for zone in agv.route[shared:])
    return unplanned


def _adjusted_orders(
    previous: Schedule, instance: Instance, unplanned: set[tuple[AgvId, str]]
) -> dict[str, list[AgvId]]:
    """Previous zone orders without the AGVs that no longer pass, new visits appended last."""
    orders: dict[str, list[AgvId]] = {}
    for zone, ids in instance.agvs_at.items():
        if not ids:
            continue
        kept = [a for a in previous.zone_orders.get(zone, []) if a in ids and (a, zone) not in unplanned]
        orders[zone] = kept + [a for a in ids if a not in kept]
    return orders


def _earliest_with_bounds(
    instance: Instance, orders: Mapping[str, Sequence[AgvId]], lower: Mapping[Node, int]
) -> dict[Node, int]:
    """Earliest times under the orders, each starting from its own lower bound (the frozen
    past, ``now``) rather than its window's; raises OrdersInfeasible with the reason."""
    schedule = earliest_timetable(instance, orders, check_windows=False, lower_bounds=lower)
    times: dict[Node, int] = {(a, z, False): t for (a, z), t in schedule.enter.items()}
    times.update({(a, z, True): t for (a, z), t in schedule.leave.items()})
    return times


def _fallback_pin(previous: Schedule, node: Node, bound: int) -> int:
    """Without a repaired plan: the event as previously planned, if it was planned and is late enough.

    A route extended past its old end has no planned time for its next zone; the bound is all
    there is then.
    """
    agv_id, zone, is_leave = node
    planned = (previous.leave if is_leave else previous.enter).get((agv_id, zone))
    return bound if planned is None else max(bound, planned)


def _check_past_kept(repaired: Mapping[Node, int], past: Mapping[Node, int]) -> None:
    for node, value in past.items():
        if repaired[node] != value:
            agv_id, zone, which = time_key(node)
            raise OrdersInfeasible(f"they would move AGV {agv_id}'s past {which} of {zone}")


def _widen_windows(
    instance: Instance,
    pins: Mapping[Node, int],
    events: Mapping[AgvId, _NextEvent],
    changed: set[AgvId],
    fit: Mapping[Node, int],
) -> tuple[Instance, dict[AgvId, int]]:
    """Grow windows upwards: to hold each commitment, and, for an AGV under way that a change
    names (delayed, re-routed), to leave it d_max of slack after its next event's earliest time:
    its old windows were laid out for a pace it no longer keeps."""
    widened: dict[AgvId, int] = {}
    agvs = list(instance.agvs)
    for index, agv in enumerate(agvs):
        d_max = instance.window(agv)
        need = max(
            [d_max] + [fit[node] - _window_low(instance, node) for node in route_nodes(agv) if node in fit]
        )
        event = events.get(agv.id)
        if event is not None:
            low = _window_low(instance, event.node)
            need = max(need, pins.get(event.node, low) - low)
            if agv.id in changed:
                need = max(need, d_max + max(event.implied, event.bound) - low)
        if need > d_max:
            agvs[index] = _with_window(agv, d_max, need)
            widened[agv.id] = instance.window(agvs[index])
    return (_with_agvs(instance, agvs), widened) if widened else (instance, widened)


def _with_window(agv: Agv, d_max: int, need: int) -> Agv:
    """A wider window with the weight scaled alike, so weight/d_max (the objective) is unchanged.

    The scaled weight must stay an exactly readable decimal (CP-SAT's objective is exact); when
    ``need`` does not give one, the window grows to the next multiple of d_max instead.
    """
    weight = Fraction(str(agv.weight))
    scaled = weight * need / d_max
    if Fraction(str(float(scaled))) != scaled:
        need = d_max * math.ceil(need / d_max)
        scaled = weight * need / d_max
    value: float = int(scaled) if scaled.denominator == 1 else float(scaled)
    return replace(agv, d_max=need, weight=value)


def _hint(instance: Instance, repaired: Mapping[Node, int] | None) -> tuple[Schedule | None, bool]:
    """The repaired timetable as a complete hint, clipped into the windows; and if it is valid."""
    if repaired is None:
        return None, False
    enter = {(a, z): t for (a, z, is_leave), t in repaired.items() if not is_leave}
    leave = {(a, z): t for (a, z, is_leave), t in repaired.items() if is_leave}
    schedule = Schedule(instance, enter, leave, "feasible")
    if schedule.is_feasible():
        return schedule, True
    return clipped_to_windows(schedule), False


# ----- a proposer's orders for the future --------------------------------------------------
@dataclass(frozen=True)
class ProposedHint:
    """A proposer's zone orders made to agree with the frozen past, and their timetable.

    ``schedule`` is the earliest timetable of the merged orders that keeps every fixed time,
    clipped into the windows when it breaks them (``feasible`` False); None, with ``unusable``
    saying why, when the orders cannot be made to agree with the past.
    """

    schedule: Schedule | None
    feasible: bool
    unusable: str | None = None

    @property
    def objective(self) -> float | None:
        return self.schedule.objective if self.schedule is not None and self.feasible else None


def proposed_hint(replan: Replan, zone_orders: Mapping[str, Sequence[AgvId]]) -> ProposedHint:
    """The proposer's orders for what has not happened, behind the frozen past's, as a hint.

    Candidates, per zone: (1) the AGVs that entered it before ``now`` keep their places (in the
    order they entered), the rest follow in the proposer's order; (2) as (1), with the AGVs
    committed to enter it next right after the past (an AGV the proposer puts first may
    otherwise push a commitment back); (3) the AGVs under way keep the repaired previous plan's
    order and the proposer orders only those not started. A proposer that knows nothing of the
    past may order AGVs on a lane against the order in which they already left its start; such
    orders are put back in leaving order (no overtaking). Each candidate's earliest timetable
    starts every time from its fixed value or bound; one that would move a fixed time is
    unusable. The best usable one is kept: within the windows, then cheapest.
    """
    instance = replan.instance
    fixed = {_node(key): value for key, value in replan.fixed_times.items()}
    lower = {**{_node(key): value for key, value in replan.earliest.items()}, **fixed}
    prefixes = (replan.frozen, replan.fixed_times) if replan.committed else (replan.frozen,)
    merged = [_merged_orders(instance, prefix, zone_orders) for prefix in prefixes]
    if replan.hint is not None:
        merged.append(_behind_those_under_way(replan, replan.hint.zone_orders, zone_orders))
    prepare = partial(_lanes_in_leaving_order, instance)
    times, reason = _best_fitting(instance, merged, lower, fixed, prepare)
    if times is None:
        return ProposedHint(None, False, f"the proposer's orders do not fit the frozen past ({reason})")
    schedule, feasible = _hint(instance, times)
    if feasible and replan.check(schedule):  # the bounds above imply the checks; belt and braces
        feasible = False
    return ProposedHint(schedule, feasible)


def _node(key: TimeKey) -> Node:
    agv_id, zone, which = key
    return (agv_id, zone, which == "leave")


def _merged_orders(
    instance: Instance, prefix: Mapping[TimeKey, int], zone_orders: Mapping[str, Sequence[AgvId]]
) -> dict[str, list[AgvId]]:
    """Per zone: the AGVs with a time in ``prefix`` for entering it, by that time; then the
    proposer's order for the rest (any AGV it left out last)."""
    orders: dict[str, list[AgvId]] = {}
    for zone, ids in instance.agvs_at.items():
        if not ids:
            continue
        entered = sorted((prefix[(a, zone, "enter")], a) for a in ids if (a, zone, "enter") in prefix)
        first = [a for _, a in entered]
        rest = [a for a in zone_orders.get(zone, ()) if a in ids and a not in first]
        orders[zone] = first + rest + [a for a in ids if a not in first and a not in rest]
    return orders


def _behind_those_under_way(
    replan: Replan, repaired: Mapping[str, Sequence[AgvId]], zone_orders: Mapping[str, Sequence[AgvId]]
) -> dict[str, list[AgvId]]:
    """Per zone: the AGVs under way (or done) in the repaired previous plan's order, then those
    that have not started in the proposer's: the proposer only orders what has not begun."""
    started = {agv_id for agv_id, _, _ in replan.frozen}
    orders: dict[str, list[AgvId]] = {}
    for zone, ids in replan.instance.agvs_at.items():
        if not ids:
            continue
        first = [a for a in repaired.get(zone, ()) if a in started and a in ids]
        rest = [a for a in zone_orders.get(zone, ()) if a in ids and a not in first]
        orders[zone] = first + rest + [a for a in ids if a not in first and a not in rest]
    return orders


def _lanes_in_leaving_order(instance: Instance, orders: dict[str, list[AgvId]]) -> dict[str, list[AgvId]]:
    """Orders in which AGVs reach each lane's end in the order they left its start.

    The AGVs of one lane direction are re-sorted among the places they hold at its end; a
    frozen prefix stays put (the past kept the order, so its AGVs are the first to leave).
    Repeated until nothing changes, as one repair can disturb a lane further on.
    """
    for _ in range(len(instance.zones) + 1):
        changed = False
        for lane in instance.lanes:
            for start, end in ((lane.from_zone, lane.to_zone), (lane.to_zone, lane.from_zone)):
                travellers = [a for a in orders.get(start, ()) if (start, end) in instance.agv_by_id[a].legs]
                if len(travellers) < 2:
                    continue
                members = set(travellers)
                places = [i for i, a in enumerate(orders[end]) if a in members]
                if [orders[end][i] for i in places] != travellers:
                    for place, agv_id in zip(places, travellers, strict=True):
                        orders[end][place] = agv_id
                    changed = True
        if not changed:
            return orders
    raise OrdersInfeasible("their lane orders keep contradicting each other")
