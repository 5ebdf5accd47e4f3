"""The dispatch process: zone orders decided one passage at a time, in event order.

Rules, PPO rollouts and the Gymnasium environment all drive this one process, so they cannot
disagree about what a decision is, what is allowed, or what timetable results.

How it works. Every AGV has a *next passage*: the next zone of its route. A passage is
*ready* when the AGV has passed its previous zone, it is at the head of the queue on the lane
into the zone (no overtaking), and, when the AGV is about to enter a single-track corridor,
no AGV holds that corridor in the other direction. Dispatching a passage appends the AGV to
the zone's order and fixes its enter and leave times: every constraint of the model points
from an earlier dispatched passage to a later one, so the times are final at once and equal
those of :func:`agv_rl.timetable.earliest_timetable` for the finished orders.

The process repeatedly takes the zone whose ready passages could start earliest. Its ready
AGVs are the *candidates*; the choice among them is a *decision*. One more option, *wait*,
keeps the zone free for an AGV still on its way (or for one that will use the single track
the other way); the zone is then skipped until a new candidate arrives there. A passage that
has no rival (one candidate, nobody to wait for) is dispatched automatically.

Why no choice can end in a conflict or a deadlock:

* the dispatch sequence is a topological order of the timetable's constraint graph (each
  AGV passes its zones in route order, each zone order is the dispatch order), so the graph
  has no cycle;
* lane queues are first in, first out, so AGVs keep their order along every lane;
* an AGV entering a *corridor* (a maximal run of consecutive single tracks on its route)
  claims every track of it at once, in its direction, until it comes off each track. Two
  AGVs meeting head-on on a track therefore pass both ends in the same order, and an AGV on
  a corridor never needs a track another AGV holds, so the AGVs holding tracks can always
  move on: some passage is always ready, and the process always ends.

Claiming whole corridors is the one restriction against the model. Orders are out of reach
when they let an AGV through a later track of a corridor (of two or more tracks) before an AGV
going the other way, yet no dispatch sequence can put the first AGV onto that track before the
second enters the corridor (for instance because the first passes the second's entry zone
after it). Corridors of one track (all of the paper's instances) lose nothing: every
conflict-free ordering of them can be dispatched, and
:func:`agv_rl.policies.follow_orders` does so.
"""

from __future__ import annotations

import copy
import math
import operator
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

from agv_rl.errors import AgvRlError
from agv_rl.instance import AgvId, Instance
from agv_rl.schedule import Schedule
from agv_rl.timetable import earliest_timetable

if TYPE_CHECKING:
    from agv_rl.finish_bounds_jit import BoundArrays
    from agv_rl.first_come import Snapshot, Tables

Track = tuple[str, str]  # a single track, its zones sorted
Claim = tuple[Track, int]  # a track and the direction it is used in (+1: sorted order)
Leg = tuple[str, str]  # (from zone, to zone) in travel direction


_TOLERANCE = 1e-9  # as the first-come guard compares window excess
# the fewest AGVs for which the process refreshes its finish bounds compiled where numba is
# installed (agv_rl.finish_bounds_jit; below, the Python refresh touches a handful of AGVs a
# passage and costs less than the kernel's call, and small instances never load numba)
COMPILED_BOUNDS_FROM_AGVS = 100


def _arrival_order(candidate: Candidate) -> tuple[int, int]:
    """How a decision's candidates are sorted: earliest arrival first, ties by instance order."""
    return candidate.arrival, candidate.index


class IllegalAction(AgvRlError, ValueError):
    """A choice the current decision does not allow (masked out)."""


# ----- what never changes during an episode ------------------------------------------------
@dataclass(frozen=True)
class AgvPlan:
    """One AGV's route with everything the process looks up per passage."""

    index: int
    id: AgvId
    route: tuple[str, ...]
    release: int
    weight: float
    window: int
    enter_low: tuple[int, ...]  # earliest enter per route position (MODEL.md lower bounds)
    lane_in: tuple[int, ...]  # lane length into each position (0 at the first zone)
    headway_out: tuple[int, ...]  # headway of the lane out of each position (0 at the last)
    claims: tuple[tuple[Claim, ...], ...]  # tracks claimed when passing each position
    releases: tuple[Track | None, ...]  # track come off when passing each position
    remaining: tuple[int, ...]  # undisturbed time from entering each position to the end
    cost: float  # the AGV's coefficient in the objective, weight / window
    finish_low: int  # undisturbed leave time of the last zone


@dataclass(frozen=True)
class Rival:
    """An AGV that will claim a track in one direction when it passes route position ``at``."""

    index: int
    at: int


@dataclass(frozen=True)
class DispatchPlan:
    """The static part of the process for one instance (built once, shared by episodes)."""

    instance: Instance
    agvs: tuple[AgvPlan, ...]
    zone_rank: Mapping[str, int]
    rivals: Mapping[Claim, tuple[Rival, ...]]  # who claims each track in each direction
    legs_into: Mapping[str, tuple[Leg, ...]]  # the lanes (in travel direction) AGVs take into a zone
    time_scale: int  # a typical duration, to normalise times in features

    @classmethod
    def of(cls, instance: Instance) -> DispatchPlan:
        agvs = tuple(_agv_plan(instance, index) for index in range(len(instance.agvs)))
        rivals: dict[Claim, list[Rival]] = {}
        for plan in agvs:
            for position, claims in enumerate(plan.claims):
                for claim in claims:
                    rivals.setdefault(claim, []).append(Rival(plan.index, position))
        legs_into: dict[str, dict[Leg, None]] = {}
        for agv in instance.agvs:
            for leg in agv.legs:
                legs_into.setdefault(leg[1], {})[leg] = None
        longest = max(plan.remaining[0] for plan in agvs)
        return cls(
            instance=instance,
            agvs=agvs,
            zone_rank={zone: rank for rank, zone in enumerate(instance.zones)},
            rivals={claim: tuple(found) for claim, found in rivals.items()},
            legs_into={zone: tuple(legs) for zone, legs in legs_into.items()},
            time_scale=max(instance.d_max, longest, 1),
        )

    @cached_property
    def starting_order(self) -> Mapping[str, tuple[int, ...]]:
        """The AGVs starting at each zone, by release (ties by instance order): the order in
        which first come, first served lets them in."""
        found: dict[str, list[int]] = {}
        for plan in sorted(self.agvs, key=lambda p: (p.release, p.index)):
            found.setdefault(plan.route[0], []).append(plan.index)
        return {zone: tuple(order) for zone, order in found.items()}

    @cached_property
    def total_passages(self) -> int:
        return sum(len(plan.route) for plan in self.agvs)

    @cached_property
    def max_weight(self) -> float:
        return max(plan.weight for plan in self.agvs)

    @cached_property
    def max_cost(self) -> float:
        return max(plan.cost for plan in self.agvs)

    @cached_property
    def first_come_tables(self) -> Tables:
        """This plan flattened for :mod:`agv_rl.first_come` (built on first use)."""
        from agv_rl.first_come import Tables

        return Tables.of(self)

    @cached_property
    def costs(self) -> tuple[float, ...]:
        """Each AGV's objective coefficient, in instance order."""
        return tuple(plan.cost for plan in self.agvs)

    @cached_property
    def initial_bound(self) -> float:
        """The objective if no AGV ever waited: the lower bound before any decision."""
        return sum(plan.cost * plan.finish_low for plan in self.agvs)


def _agv_plan(instance: Instance, index: int) -> AgvPlan:
    agv = instance.agvs[index]
    legs = agv.legs
    lanes = [instance.lane(a, b) for a, b in legs]
    single = [lane.single_track for lane in lanes]
    claims: list[tuple[Claim, ...]] = []
    for position in range(len(agv.route)):
        starts_corridor = position < len(legs) and single[position]
        starts_corridor = starts_corridor and (position == 0 or not single[position - 1])
        corridor: list[Claim] = []
        leg = position
        while starts_corridor and leg < len(legs) and single[leg]:
            corridor.append(_claim(legs[leg]))
            leg += 1
        claims.append(tuple(corridor))
    releases = [None] + [_claim(leg)[0] if single[k] else None for k, leg in enumerate(legs)]
    enter_low = tuple(instance.earliest_enter[(agv.id, zone)] for zone in agv.route)
    finish = enter_low[-1] + instance.zone_time
    return AgvPlan(
        index=index,
        id=agv.id,
        route=agv.route,
        release=agv.release,
        weight=agv.weight,
        window=instance.window(agv),
        enter_low=enter_low,
        lane_in=(0, *(lane.length for lane in lanes)),
        headway_out=(*(lane.headway for lane in lanes), 0),
        claims=tuple(claims),
        releases=tuple(releases),
        remaining=tuple(finish - low for low in enter_low),
        cost=agv.weight / instance.window(agv),
        finish_low=finish,
    )


def _claim(leg: Leg) -> Claim:
    first, second = leg
    return ((first, second), 1) if first < second else ((second, first), -1)


# ----- what a decision looks like ------------------------------------------------------------
@dataclass(frozen=True)
class Candidate:
    """An AGV ready to pass the contested zone, and what passing it now would mean."""

    index: int  # position of the AGV in the instance
    agv: AgvId
    zone: str
    position: int  # index of the zone in the AGV's route
    arrival: int  # when it can be at the zone: release, or left the previous zone + lane
    enter: int  # earliest enter if it goes next
    leave: int  # earliest leave if it goes next (zone time, headway)
    claims: tuple[Claim, ...]  # single tracks it claims by going


@dataclass(frozen=True)
class Decision:
    """Who passes ``zone`` next: one of ``candidates`` (sorted by arrival), or wait."""

    zone: str
    candidates: tuple[Candidate, ...]
    waitable: tuple[int, ...]  # AGVs (instance positions) worth keeping the zone free for
    can_wait: bool

    @property
    def time(self) -> int:
        """The decision's moment: the earliest a candidate could enter the zone."""
        return min(candidate.enter for candidate in self.candidates)

    @property
    def options(self) -> int:
        return len(self.candidates) + int(self.can_wait)


@dataclass(frozen=True)
class Step:
    """One entry of the dispatch log: an AGV passed ``zone``, or the zone was kept waiting."""

    zone: str
    agv: AgvId | None  # None: wait
    decided: bool  # False when it had no rival and went automatically


def reference_finish_bound(process: DispatchProcess, index: int) -> float:
    """AGV ``index``'s finish bound by the recurrence over its whole remaining route: what the
    process's refresh, which resumes at the zone that changed and stops where it meets the old
    recurrence (:meth:`DispatchProcess._bound_finish`), must equal (tests and
    ``benchmarks/proposal_speed.py`` compare the two)."""
    plan = process.plan.agvs[index]
    position = process.position[index]
    route = plan.route
    if position == len(route):
        return float(process.leave[index][-1])
    enter, leave = process.arrival[index], 0
    for k in range(position, len(route)):
        zone = route[k]
        enter = max(enter, process._zone_free.get(zone, enter))
        leave = enter + process.instance.zone_time
        if k < len(route) - 1:
            lane_free = process._lane_free.get((zone, route[k + 1]))
            if lane_free is not None:
                leave = max(leave, lane_free + plan.headway_out[k])
            enter = leave + plan.lane_in[k + 1]
    return float(leave)


# ----- the process ---------------------------------------------------------------------------
class DispatchProcess:
    """One episode of dispatching an instance; see the module docstring."""

    def __init__(self, instance: Instance | DispatchPlan, *, bounds: bool = True) -> None:
        """``bounds=False``: no finish bounds are kept (see :meth:`clone`), for callers that read
        only candidates and the final timetable, such as the dispatching rules."""
        self.plan = instance if isinstance(instance, DispatchPlan) else DispatchPlan.of(instance)
        self.instance = self.plan.instance
        self._zone_time = self.instance.zone_time
        agvs = self.plan.agvs
        self.position = [0] * len(agvs)  # next route position of each AGV
        self.enter: list[list[int]] = [[] for _ in agvs]
        self.leave: list[list[int]] = [[] for _ in agvs]
        self.arrival = [plan.release for plan in agvs]  # when each can reach its next zone
        self.orders: dict[str, list[AgvId]] = {zone: [] for zone in self.instance.zones}
        self._zone_free: dict[str, int] = {}  # leave time of the last AGV through each zone
        self._lane_free: dict[Leg, int] = {}  # leave time of the last AGV onto each lane
        self._lane_queue: dict[Leg, deque[int]] = {}  # AGVs on each lane, front first
        self._track_use: dict[Track, tuple[int, int]] = {}  # track -> (direction, holders)
        self._remaining_at: dict[str, set[int]] = {zone: set() for zone in self.instance.zones}
        # AGVs not yet started, by first zone: with the heads of the lane queues into a zone, the
        # only AGVs whose candidate a passage through that zone can change (see _mark_stale)
        self._starting: dict[str, set[int]] = {zone: set() for zone in self.instance.zones}
        for plan in agvs:
            for zone in plan.route:
                self._remaining_at[zone].add(plan.index)
            self._starting[plan.route[0]].add(plan.index)
        self._deferred: dict[str, frozenset[int]] = {}  # waiting zone -> candidates it passed up
        self._finish_bound = [float(plan.finish_low) for plan in agvs]
        # per AGV, when each of its route positions can be reached in the last finish-bound
        # recurrence (None until the first): a refresh then resumes at the zone that changed and
        # stops where it meets the old recurrence again (see _bound_finish)
        self._bound_arrivals: list[list[int] | None] = [None] * len(agvs)
        self._bound_cache: float | None = None  # lower_bound(), until the next passage
        self._tracks_bounds = bounds  # False in look-ahead copies (see clone), which need no bounds
        # the same bounds kept over arrays and refreshed compiled, on large instances where numba
        # is installed (agv_rl.finish_bounds_jit); None: the lists above are the bounds
        self._bounds: BoundArrays | None = None
        if bounds and len(agvs) >= COMPILED_BOUNDS_FROM_AGVS:
            from agv_rl.finish_bounds_jit import start_arrays

            self._bounds = start_arrays(self.plan)
        # the ready passages by zone (AGV index -> candidate), recomputed only for the AGVs in
        # _stale: a passage changes the candidates of few AGVs (see _mark_stale). Kept by zone,
        # so that taking the next decision never scans every AGV.
        self._ready_at: dict[str, dict[int, Candidate]] = {zone: {} for zone in self.instance.zones}
        self._ready_zone: dict[int, str] = {}  # AGV index -> the zone it is ready at
        self._zone_enter: dict[str, int] = {}  # zones with a ready passage -> its earliest enter
        self._stale: set[int] = {plan.index for plan in agvs}
        # first-come mode (see _start_first_come_mode): of the AGVs not yet started at a zone,
        # only the first ready one is kept ready (its "representative"), recomputed for the
        # zones in _stale_starts; _start_from skips the started prefix of starting_order
        self._first_come_only = False
        self._stale_starts: set[str] = set()
        self._start_rep: dict[str, int] = {}
        self._start_from: dict[str, int] = {}
        self._deferred_outside: dict[str, list[int]] = {}  # waiting zone -> starters not passed up
        self._overrun = [0.0] * len(agvs)  # latest window excess per AGV, in windows
        self.log: list[Step] = []
        self.decision: Decision | None = None
        self._advance()

    def clone(self, *, bounds: bool = True) -> DispatchProcess:
        """An independent copy of the episode so far, for looking ahead without committing.

        ``bounds=False`` makes a cheaper copy that stops updating the finish bounds (most of the
        cost of a passage): its ``lower_bound()`` and ``finish_bound()`` are then meaningless
        until the end, and :meth:`objective` is the way to read the result.
        """
        twin = copy.copy(self)  # shares the immutable plan; every mutable field is copied below
        twin._tracks_bounds = self._tracks_bounds and bounds
        twin.position = list(self.position)
        twin.enter = [list(times) for times in self.enter]
        twin.leave = [list(times) for times in self.leave]
        twin.arrival = list(self.arrival)
        twin.orders = {zone: list(order) for zone, order in self.orders.items()}
        twin._zone_free = dict(self._zone_free)
        twin._lane_free = dict(self._lane_free)
        twin._lane_queue = {leg: deque(queue) for leg, queue in self._lane_queue.items()}
        twin._track_use = dict(self._track_use)
        twin._remaining_at = {zone: set(agvs) for zone, agvs in self._remaining_at.items()}
        twin._starting = {zone: set(agvs) for zone, agvs in self._starting.items()}
        twin._deferred = dict(self._deferred)
        twin._finish_bound = list(self.finish_bounds)
        if self._bounds is not None:  # a twin without bounds keeps them as they are now, in the list
            twin._bounds = self._bounds.copy() if twin._tracks_bounds else None
        elif twin._tracks_bounds:  # a twin without bounds never reads them: share, do not copy
            twin._bound_arrivals = [None if a is None else list(a) for a in self._bound_arrivals]
        twin._overrun = list(self._overrun)
        twin._ready_at = {zone: dict(ready) for zone, ready in self._ready_at.items()}
        twin._ready_zone = dict(self._ready_zone)
        twin._zone_enter = dict(self._zone_enter)
        twin._stale = set(self._stale)
        twin._stale_starts = set(self._stale_starts)
        twin._start_rep = dict(self._start_rep)
        twin._start_from = dict(self._start_from)
        twin._deferred_outside = {zone: list(agvs) for zone, agvs in self._deferred_outside.items()}
        twin.log = list(self.log)
        return twin

    # ----- public view ---------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.decision is None

    @property
    def passed(self) -> int:
        """How many passages have been dispatched."""
        return sum(self.position)

    @property
    def decisions(self) -> int:
        return sum(1 for step in self.log if step.decided)

    def objective(self) -> float:
        """The objective of the finished process, summed like :meth:`lower_bound` sums it."""
        if not self.done:
            raise IllegalAction("the process is not finished: some passages are undecided")
        return sum(plan.cost * float(self.leave[plan.index][-1]) for plan in self.plan.agvs)

    def lower_bound(self) -> float:
        """A lower bound on the objective of any completion; the objective once done."""
        if self._bound_cache is None:
            # the same products in the same order as a loop over the AGVs, without its overhead
            self._bound_cache = sum(map(operator.mul, self.plan.costs, self.finish_bounds))
        return self._bound_cache

    @property
    def finish_bounds(self) -> list[float]:
        """Every AGV's :meth:`finish_bound`, in instance order (read only: it may be the
        process's own list)."""
        return self._finish_bound if self._bounds is None else self._bounds.finish.tolist()

    @property
    def overruns(self) -> list[float]:
        """Every AGV's :meth:`overrun`, in instance order (the process's own list: read only)."""
        return self._overrun

    def finish_bound(self, index: int) -> float:
        """Lower bound on when AGV ``index`` leaves its last zone (exact once it has)."""
        if self._bounds is not None:
            return float(self._bounds.finish[index])
        return self._finish_bound[index]

    def overrun(self, index: int) -> float:
        """AGV ``index``'s largest time past a window so far, in units of its window."""
        return self._overrun[index]

    def followers(self, index: int) -> int:
        """How many AGVs are queued behind AGV ``index`` on the lane it is on."""
        plan = self.plan.agvs[index]
        position = self.position[index]
        if not 0 < position < len(plan.route):
            return 0
        queue = self._lane_queue[(plan.route[position - 1], plan.route[position])]
        return len(queue) - 1 - queue.index(index)

    @property
    def window_excess(self) -> float:
        """Sum over AGVs of their largest time past a window so far, in units of the window."""
        return sum(self._overrun)

    def remaining_at(self, zone: str) -> frozenset[int]:
        """AGVs (instance positions) that have yet to pass ``zone``."""
        return frozenset(self._remaining_at[zone])

    def remaining_at_view(self, zone: str) -> set[int]:
        """:meth:`remaining_at` without the copy (the process's own set: read only)."""
        return self._remaining_at[zone]

    def remaining_count(self, zone: str) -> int:
        """How many AGVs have yet to pass ``zone``."""
        return len(self._remaining_at[zone])

    def holds_track(self, index: int) -> bool:
        """Whether AGV ``index`` is on a single track: it left the zone before it, not the one after."""
        plan = self.plan.agvs[index]
        position = self.position[index]
        return 0 < position < len(plan.route) and plan.releases[position] is not None

    def zone_orders(self) -> dict[str, list[AgvId]]:
        """The orders decided so far (complete once done), zones nobody passes left out."""
        return {zone: list(order) for zone, order in self.orders.items() if order}

    def schedule(self) -> Schedule:
        """The earliest timetable of the decided orders (windows reported, not enforced)."""
        if not self.done:
            raise IllegalAction("the process is not finished: some passages are undecided")
        return earliest_timetable(self.instance, self.zone_orders(), check_windows=False)

    # ----- choices -------------------------------------------------------------------------
    def dispatch(self, rank: int) -> None:
        """Let the ``rank``-th candidate of the current decision pass its zone next."""
        decision = self._require_decision()
        if not 0 <= rank < len(decision.candidates):
            raise IllegalAction(
                f"candidate {rank} does not exist at zone {decision.zone}: the candidates are "
                f"AGVs {[c.agv for c in decision.candidates]} (ranks 0..{len(decision.candidates) - 1})"
            )
        self._pass(decision.candidates[rank], decided=True)
        self._advance()

    def wait(self) -> None:
        """Keep the contested zone free for an AGV still on its way."""
        decision = self._require_decision()
        if not decision.can_wait:
            reason = (
                "no other AGV could pass it first"
                if not decision.waitable
                else "no other zone has a ready passage, so waiting would stall"
            )
            raise IllegalAction(f"waiting at zone {decision.zone} is not allowed: {reason}")
        self._deferred[decision.zone] = frozenset(c.index for c in decision.candidates)
        self.log.append(Step(decision.zone, None, decided=True))
        self._advance()

    def _require_decision(self) -> Decision:
        if self.decision is None:
            raise IllegalAction("the process is finished: every AGV has left its last zone")
        return self.decision

    # ----- the event loop ------------------------------------------------------------------
    def _advance(self) -> None:
        """Dispatch every passage without a rival, up to the next real decision or the end."""
        while True:
            decision = self._next_decision()
            if decision is None or decision.options > 1:
                self.decision = decision
                return
            self._pass(decision.candidates[0], decided=False)

    def _next_decision(self) -> Decision | None:
        found = self._next_zone()
        if found is None:
            return None
        zone, open_zones = found
        candidates = tuple(sorted(self._ready_at[zone].values(), key=_arrival_order))
        waitable = self._waitable(zone, candidates)
        return Decision(zone, candidates, waitable, can_wait=bool(waitable) and open_zones > 1)

    def _next_zone(self) -> tuple[str, int] | None:
        """The zone of the next decision and how many zones are open (not waiting); None at the end."""
        self._refresh_ready()
        ready = self._zone_enter
        if not ready:
            if self.passed < self.plan.total_passages:  # the module docstring proves otherwise
                raise RuntimeError(f"dispatch deadlock with AGVs at positions {self.position}")
            return None
        for zone, passed_up in list(self._deferred.items()):
            if not self._ready_at[zone].keys() <= passed_up or self._new_starter(zone):
                del self._deferred[zone]  # a new candidate arrived: decide again
        open_zones = [zone for zone in ready if zone not in self._deferred]
        if not open_zones:  # everyone left is waiting: look again at every zone
            self._deferred.clear()
            open_zones = list(ready)
        rank = self.plan.zone_rank
        return min(open_zones, key=lambda z: (ready[z], rank[z])), len(open_zones)

    def _refresh_ready(self) -> None:
        """Recompute the candidates of the AGVs in ``_stale``, and the earliest enter of each
        zone whose candidates changed."""
        if not self._stale and not self._stale_starts:
            return
        changed: set[str] = set()
        for index in self._stale:
            listed = self._ready_zone.pop(index, None)
            if listed is not None:
                del self._ready_at[listed][index]
                changed.add(listed)
            position = self.position[index]
            if position < len(self.plan.agvs[index].route):
                candidate = self._candidate(index, position)
                if candidate is not None:
                    self._ready_at[candidate.zone][index] = candidate
                    self._ready_zone[index] = candidate.zone
                    changed.add(candidate.zone)
        self._stale.clear()
        if self._stale_starts:
            for zone in self._stale_starts:
                self._refresh_start(zone)
                changed.add(zone)
            self._stale_starts.clear()
        for zone in changed:
            ready = self._ready_at[zone]
            if ready:
                self._zone_enter[zone] = min(c.enter for c in ready.values())
            else:
                self._zone_enter.pop(zone, None)

    def _refresh_start(self, zone: str) -> None:
        """First-come mode: make the first ready AGV not yet started at ``zone`` its only ready
        starter (the one first come, first served would let in; the others cannot change the
        zone's earliest enter, which is the earliest arrival's)."""
        old = self._start_rep.pop(zone, None)
        if old is not None and self._ready_zone.get(old) == zone and self.position[old] == 0:
            del self._ready_at[zone][old]
            del self._ready_zone[old]
        order = self.plan.starting_order.get(zone, ())
        first = self._start_from.get(zone, 0)
        while first < len(order) and self.position[order[first]] > 0:
            first += 1
        self._start_from[zone] = first
        for index in order[first:]:
            if self.position[index] > 0:
                continue
            candidate = self._candidate(index, 0)
            if candidate is not None:
                self._ready_at[zone][index] = candidate
                self._ready_zone[index] = zone
                self._start_rep[zone] = index
                return

    def _new_starter(self, zone: str) -> bool:
        """First-come mode, for a waiting zone: whether an AGV not yet started there is ready that
        the wait did not pass up (the mode's ready set holds only the first ready starter; an
        AGV outside the passed-up set can only have been unready then, so only those are read)."""
        if not self._first_come_only:
            return False
        outside = self._deferred_outside.get(zone, ())
        return any(self.position[i] == 0 and self._candidate(i, 0) is not None for i in outside)

    def _start_first_come_mode(self) -> None:
        """From here on only first come, first served: keep one ready starter per zone instead of
        all (at 500 AGVs, dozens wait at an entry zone, and every passage through it would
        recompute them all). FCFS reads only each zone's earliest enter and first comer, which
        the first ready starter gives, and, for a waiting zone, whether a candidate arrived that
        the wait passed up (:meth:`_new_starter` answers it for the starters)."""
        self._refresh_ready()
        self._first_come_only = True
        self._deferred_outside = {
            zone: [i for i in self._starting[zone] if i not in passed_up]
            for zone, passed_up in self._deferred.items()
        }
        for zone, unstarted in self._starting.items():
            if not unstarted:
                continue
            ready = self._ready_at[zone]
            for index in unstarted:
                if index in ready:
                    del ready[index]
                    del self._ready_zone[index]
            self._stale_starts.add(zone)
        self._refresh_ready()
        return True

    def _stop_first_come_mode(self) -> None:
        """Back to every ready passage (for a process left unfinished)."""
        self._first_come_only = False
        self._deferred_outside = {}
        self._stale_starts.clear()
        self._start_rep.clear()
        for unstarted in self._starting.values():
            self._stale.update(unstarted)
        self._refresh_ready()

    def finish_first_come(self, give_up_above: float = math.inf) -> bool:
        """Finish the process first come, first served, exactly as ``dispatch(0)`` repeated would
        (same orders, times and window excess), but without building each decision. The guard's
        look-aheads use :meth:`first_come_outcome`, faster still (and tested against this).

        The log records no steps from here on. Returns False, leaving the process unfinished at
        its next decision, as soon as its window excess passes ``give_up_above`` (excess only
        grows).
        """
        pending = self.decision
        self.decision = None
        self._start_first_come_mode()
        while pending is not None or (found := self._next_zone()) is not None:
            if pending is not None:
                candidate, pending = pending.candidates[0], None
            else:
                candidate = min(self._ready_at[found[0]].values(), key=_arrival_order)
            before = self._overrun[candidate.index]
            self._pass(candidate, decided=False, logged=False)
            if self._overrun[candidate.index] != before and self.window_excess > give_up_above + _TOLERANCE:
                self._stop_first_come_mode()
                self.decision = self._next_decision()  # a consistent, unfinished process
                return False
        return True

    def first_come_outcome(
        self,
        rank: int | None = None,
        *,
        wait: bool = False,
        excess_above: float = math.inf,
        excess_floor: float = math.inf,
        objective_above: float = math.inf,
    ) -> tuple[float, float] | None:
        """``(window excess, objective)`` of finishing the process first come, first served, after
        letting candidate ``rank`` of the current decision pass (default: FCFS's own choice), or
        after keeping its zone waiting (``wait``), as
        :meth:`finish_first_come` on a copy would give them, bit for bit; the process itself is
        untouched. None once the completion gives up: its window excess passes ``excess_above``,
        or it has reached ``excess_floor`` and its objective is sure to pass ``objective_above``
        (see :mod:`agv_rl.first_come`). Much faster than a copy and :meth:`finish_first_come`:
        for the first-come guard's look-aheads.
        """
        from agv_rl.first_come import finish

        decision = self.decision
        if decision is None:
            if rank is not None or wait:
                self._require_decision()
            return self.window_excess, self.objective()
        deferred = dict(self._deferred)
        if wait:
            if rank is not None:
                raise ValueError("a completion starts with a passage (rank) or a wait, not both")
            if not decision.can_wait:
                self.wait()  # raises the IllegalAction that waiting would, changing nothing
            deferred[decision.zone] = frozenset(c.index for c in decision.candidates)
            first = None
        else:
            first = self._candidate_at(decision, 0 if rank is None else rank)
        tables = self.plan.first_come_tables
        state = self.first_come_snapshot(deferred, first)
        return finish(
            tables,
            state,
            excess_above=excess_above,
            excess_floor=excess_floor,
            objective_above=objective_above,
        )

    def first_come_outcomes(self) -> Callable[..., tuple[float, float] | None]:
        """``outcome(rank, *, excess_above, excess_floor, objective_above)``: what
        :meth:`first_come_outcome` gives for candidate ``rank`` of the current decision, bit for
        bit, the process read once for every rank (:func:`agv_rl.first_come.finisher`): for
        look-aheads that try many candidates of one decision. Use it before the process moves."""
        from agv_rl.first_come import finisher

        decision = self._require_decision()
        run = finisher(self.plan.first_come_tables, self.first_come_snapshot(dict(self._deferred)))

        def outcome(
            rank: int,
            *,
            excess_above: float = math.inf,
            excess_floor: float = math.inf,
            objective_above: float = math.inf,
        ) -> tuple[float, float] | None:
            first = self._candidate_at(decision, rank)
            return run(
                (first.index, first.position, first.enter, first.leave),
                excess_above,
                excess_floor,
                objective_above,
            )

        return outcome

    def _candidate_at(self, decision: Decision, rank: int) -> Candidate:
        """Candidate ``rank`` of ``decision``; a rank out of range raises the IllegalAction that
        dispatching it would, changing nothing."""
        if not 0 <= rank < len(decision.candidates):
            self.dispatch(rank)
        return decision.candidates[rank]

    def first_come_snapshot(
        self, deferred: Mapping[str, frozenset[int]] | None = None, first: Candidate | None = None
    ) -> Snapshot:
        """The state the compiled completions read (:mod:`agv_rl.first_come`), copied: the zones
        kept waiting (default: the process's own) and a passage to make first (default: none)."""
        from agv_rl.first_come import Snapshot, snapshot_lists

        tables = self.plan.first_come_tables
        zone_free, lane_free, queues, directions, holders = snapshot_lists(
            tables, self._zone_free, self._lane_free, self._lane_queue, self._track_use
        )
        waiting = self._deferred if deferred is None else deferred
        return Snapshot(
            position=list(self.position),
            arrival=list(self.arrival),
            last_leave=[times[-1] if times else 0 for times in self.leave],
            zone_free=zone_free,
            lane_free=lane_free,
            lane_queue=queues,
            track_direction=directions,
            track_holders=holders,
            overrun=list(self._overrun),
            deferred={tables.zone_ids[zone]: passed_up for zone, passed_up in waiting.items()},
            first=None if first is None else (first.index, first.position, first.enter, first.leave),
        )

    def _ready_by_zone(self) -> dict[str, list[Candidate]]:
        """The ready passages by zone, each zone's in instance order (what a full scan gives)."""
        self._refresh_ready()
        return {
            zone: [found[index] for index in sorted(found)] for zone, found in self._ready_at.items() if found
        }

    def _mark_stale(self, plan: AgvPlan, zone: str, position: int) -> None:
        """Mark the AGVs whose next passage the passage of ``plan`` through ``zone`` can change.

        A candidate reads its AGV's position and arrival, the zone's free time, the lane into it
        (who is at its head) and out of it (when it is free), and the single tracks it claims.
        Passing ``zone`` changes the first two for the moving AGV only, the next three for AGVs
        whose next zone is ``zone`` (of those, only AGVs not yet started and the heads of the lane
        queues into ``zone`` can be ready: an AGV behind another on a lane is not), and the tracks
        for AGVs about to claim a track it claimed or came off.
        """
        self._stale.add(plan.index)
        if self._first_come_only:
            if self._starting[zone]:
                self._stale_starts.add(zone)
        else:
            self._stale.update(self._starting[zone])
        for leg in self.plan.legs_into.get(zone, ()):  # a new head of a lane queue, a new zone free time
            queue = self._lane_queue.get(leg)
            if queue:
                self._stale.add(queue[0])
        tracks = [track for track, _ in plan.claims[position]]
        if plan.releases[position] is not None:
            tracks.append(plan.releases[position])
        for track in tracks:
            for direction in (1, -1):
                for rival in self.plan.rivals.get((track, direction), ()):
                    if self.position[rival.index] == rival.at:
                        if rival.at == 0 and self._first_come_only:
                            self._stale_starts.add(self.plan.agvs[rival.index].route[0])
                        else:
                            self._stale.add(rival.index)

    def _candidate(self, index: int, position: int) -> Candidate | None:
        """The AGV's next passage if it is ready, with its times; None if it is not."""
        plan = self.plan.agvs[index]
        zone = plan.route[position]
        if position > 0:
            queue = self._lane_queue[(plan.route[position - 1], zone)]
            if queue[0] != index:
                return None  # an AGV ahead on the same lane must pass first
        claims = plan.claims[position]
        for track, direction in claims:
            used = self._track_use.get(track)
            if used is not None and used[0] != direction:
                return None  # the corridor is held the other way
        arrival = self.arrival[index]
        enter = max(arrival, self._zone_free.get(zone, arrival))
        leave = enter + self._zone_time
        if position + 1 < len(plan.route):
            lane_free = self._lane_free.get((zone, plan.route[position + 1]))
            if lane_free is not None:
                leave = max(leave, lane_free + plan.headway_out[position])
        return Candidate(index, plan.id, zone, position, arrival, enter, leave, claims)

    def _waitable(self, zone: str, candidates: tuple[Candidate, ...]) -> tuple[int, ...]:
        """AGVs that could pass ``zone`` before every candidate, or win a track they claim."""
        ready = {c.index for c in candidates}
        behind: set[int] = set()  # queued behind another AGV on a lane into the zone
        for leg in self.plan.legs_into.get(zone, ()):
            queue = self._lane_queue.get(leg)
            if queue:
                behind.update(list(queue)[1:])
        found = self._remaining_at[zone] - behind
        for candidate in candidates:
            for track, direction in candidate.claims:
                for rival in self.plan.rivals.get((track, -direction), ()):
                    if self.position[rival.index] <= rival.at:
                        found.add(rival.index)
        return tuple(sorted(found - ready))

    # ----- passing a zone ------------------------------------------------------------------
    def _pass(self, candidate: Candidate, decided: bool, logged: bool = True) -> None:
        index, zone, position = candidate.index, candidate.zone, candidate.position
        plan = self.plan.agvs[index]
        self.enter[index].append(candidate.enter)
        self.leave[index].append(candidate.leave)
        self.orders[zone].append(plan.id)
        self._zone_free[zone] = candidate.leave
        self._remaining_at[zone].discard(index)
        self._starting[zone].discard(index)
        if position > 0:
            self._lane_queue[(plan.route[position - 1], zone)].popleft()
        self._update_tracks(plan, position)
        if position + 1 < len(plan.route):
            leg = (zone, plan.route[position + 1])
            self._lane_free[leg] = candidate.leave
            self._lane_queue.setdefault(leg, deque()).append(index)
            self.arrival[index] = candidate.leave + plan.lane_in[position + 1]
        self.position[index] = position + 1
        self._mark_stale(plan, zone, position)
        self._note_overrun(plan, candidate, position)
        if self._bounds is not None:
            self._bound_cache = None
            self._bounds.passed(index, candidate.leave, self._remaining_at[zone])
        elif self._tracks_bounds:
            self._refresh_bounds(zone, index)
        if logged:
            self.log.append(Step(zone, plan.id, decided))

    def _update_tracks(self, plan: AgvPlan, position: int) -> None:
        released = plan.releases[position]
        if released is not None:
            direction, holders = self._track_use[released]
            if holders == 1:
                del self._track_use[released]
            else:
                self._track_use[released] = (direction, holders - 1)
        for track, direction in plan.claims[position]:
            _, holders = self._track_use.get(track, (direction, 0))
            self._track_use[track] = (direction, holders + 1)

    def _note_overrun(self, plan: AgvPlan, candidate: Candidate, position: int) -> None:
        latest_enter = plan.enter_low[position] + plan.window
        late = max(candidate.enter - latest_enter, candidate.leave - latest_enter - self._zone_time)
        if late > 0:
            self._overrun[plan.index] = max(self._overrun[plan.index], late / plan.window)

    def _refresh_bounds(self, zone: str, moved: int) -> None:
        """Recompute the finish bounds the last passage can have raised: the moved AGV's, and
        those of the AGVs still to pass ``zone`` (nothing else on their remaining routes moved)."""
        self._bound_cache = None
        self._finish_bound[moved] = self._bound_finish(moved)
        agvs = self.plan.agvs
        for index in self._remaining_at[zone]:
            self._finish_bound[index] = self._bound_finish(index, agvs[index].route.index(zone))

    def _bound_finish(self, index: int, changed: int | None = None) -> float:
        """Earliest finish of AGV ``index`` behind everything already dispatched.

        ``changed``: the only route position whose zone or lane out changed since this AGV's
        last bound (None: the AGV itself moved). Every change to what the recurrence reads
        comes through _refresh_bounds, so the recurrence is the same up to that position, and
        from the first later position it reaches at the same time as before, the rest is too:
        the old bound stands. The result is the full recurrence's, exactly (integer times).
        """
        plan = self.plan.agvs[index]
        position = self.position[index]
        route = plan.route
        if position == len(route):
            return float(self.leave[index][-1])
        arrivals = self._bound_arrivals[index]
        known = arrivals is not None
        if arrivals is None:
            arrivals = self._bound_arrivals[index] = [0] * len(route)
        if known and changed is not None and changed > position:
            k, enter = changed, arrivals[changed]
        else:
            k, enter = position, self.arrival[index]
        first, last = k, len(route) - 1
        while True:
            if known and k > first and arrivals[k] == enter:
                return self._finish_bound[index]
            arrivals[k] = enter
            zone = route[k]
            enter = max(enter, self._zone_free.get(zone, enter))
            leave = enter + self._zone_time
            if k == last:
                return float(leave)
            lane_free = self._lane_free.get((zone, route[k + 1]))
            if lane_free is not None:
                leave = max(leave, lane_free + plan.headway_out[k])
            enter = leave + plan.lane_in[k + 1]
            k += 1
