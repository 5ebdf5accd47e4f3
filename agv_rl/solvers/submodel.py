"""CP-SAT sub-models for large-neighbourhood search: a few AGVs free, the rest fixed.

Given a valid timetable (the incumbent) and a set of *freed* AGVs, the sub-model has variables
only for the freed AGVs (their enter and leave times and the order literals of the pairs they
are in) and only the constraints that touch them; every other AGV's times are the incumbent's,
as constants. Any timetable of the sub-model, with the fixed AGVs kept where they are, is a
valid timetable of the whole instance, and the incumbent itself is one (it is handed to CP-SAT
as a hint), so the sub-model's optimum is never worse than the incumbent.

Building it never touches the whole model:

* the pairs a freed AGV is in are looked up through per-zone and per-lane indexes, never by
  enumerating all pairs of the instance;
* a pair whose windows cannot meet is *pruned*: if one of the two cannot leave a zone before
  the latest time the other may enter it, the order is forced (the tight model's window-forced
  orders, with the fixed AGVs' windows shrunk to their incumbent times). A forced order needs
  no literal, and its constraints are added plainly, or not at all when the bounds imply them;
* order literals that the model's equalities declare equal (no overtaking on a shared lane,
  one order along a single track) are merged with a union-find, as in the tight formulation.

Dominance: this sub-model does NOT carry the tight model's fixing "identical AGVs pass every
zone in release order" against fixed AGVs, so an incumbent with identical AGVs the other way
round is never contradicted (issue 14). Among the *freed* AGVs it does fix that order: two
identical AGVs that are both free can swap trajectories without any fixed AGV noticing (the
exchange argument of :mod:`agv_rl.formulations.tight` applies to them alone), so the fixing
loses no optimum of the sub-model. The sub-model starts from the incumbent with those
trajectories swapped into release order (``SubModel.start``: the hint, and the centre of the
band), so the fixing never cuts the incumbent off; without that, half of the sub-models at 200
AGVs had an infeasible hint, and with the band often no solution at all.
"""

from __future__ import annotations

import bisect
import itertools
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ortools.sat.python import cp_model

from agv_rl.instance import AgvId, Instance
from agv_rl.schedule import Schedule
from agv_rl.solvers.cpsat import objective_weights

_STATUS = {cp_model.OPTIMAL: "optimal", cp_model.FEASIBLE: "feasible", cp_model.INFEASIBLE: "infeasible"}
PairKey = tuple[int, int, str]  # (lower AGV index, higher AGV index, zone)
Literal = Any  # a CP-SAT Boolean, or a Python bool when the order is forced


@dataclass(frozen=True)
class InstanceIndex:
    """Look-ups the sub-models need, built once per instance (linear in its size)."""

    instance: Instance
    position: Mapping[AgvId, int]
    legs: tuple[frozenset[tuple[str, str]], ...]  # each AGV's lanes in travel direction
    weights: Mapping[AgvId, int]  # integer objective coefficients (see objective_weights)
    scale: int
    reach: int  # the longest headway: how far apart two visits can still constrain each other
    ids: tuple[AgvId, ...]  # AGV index -> id
    next_zone: tuple[Mapping[str, str], ...]  # each AGV's zone -> the zone after it on its route
    single_legs: frozenset[tuple[str, str]]  # single-track lanes, in both directions

    @classmethod
    def of(cls, instance: Instance) -> InstanceIndex:
        weights, scale = objective_weights(instance)
        return cls(
            instance,
            {agv.id: i for i, agv in enumerate(instance.agvs)},
            tuple(frozenset(agv.legs) for agv in instance.agvs),
            weights,
            scale,
            max((lane.headway for lane in instance.lanes), default=0),
            tuple(agv.id for agv in instance.agvs),
            tuple(dict(agv.legs) for agv in instance.agvs),
            frozenset(
                leg
                for lane in instance.lanes
                if lane.single_track
                for leg in ((lane.from_zone, lane.to_zone), (lane.to_zone, lane.from_zone))
            ),
        )


@dataclass(frozen=True)
class Timeline:
    """Each zone's visits in the incumbent, by time: which fixed AGVs a freed one may meet is
    then a binary search, not a scan (visits at a zone never overlap, so enter and leave times
    sort alike)."""

    enters: Mapping[str, list[int]]
    leaves: Mapping[str, list[int]]
    agvs: Mapping[str, list[int]]  # AGV indices, in the same order
    # every visit's (AGV index, zone, is_leave) -> (time, time): a fixed AGV's span in a
    # sub-model, which a build copies and overwrites for its freed AGVs (one look-up per term)
    spans: Mapping[tuple[int, str, bool], tuple[int, int]]

    @classmethod
    def of(cls, index: InstanceIndex, incumbent: Schedule) -> Timeline:
        enters, leaves, agvs = {}, {}, {}
        spans: dict[tuple[int, str, bool], tuple[int, int]] = {}
        for zone, ids in index.instance.agvs_at.items():
            ordered = sorted(ids, key=lambda a: (incumbent.enter[(a, zone)], incumbent.leave[(a, zone)]))
            enters[zone] = [incumbent.enter[(a, zone)] for a in ordered]
            leaves[zone] = [incumbent.leave[(a, zone)] for a in ordered]
            agvs[zone] = [index.position[a] for a in ordered]
            for agv, enter, leave in zip(agvs[zone], enters[zone], leaves[zone], strict=True):
                spans[(agv, zone, False)] = (enter, enter)
                spans[(agv, zone, True)] = (leave, leave)
        return cls(enters, leaves, agvs, spans)

    def meeting(self, zone: str, low: int, high: int) -> list[int]:
        """The AGVs whose visit of ``zone`` ends at or after ``low`` and starts at or before ``high``."""
        first = bisect.bisect_left(self.leaves[zone], low)
        last = bisect.bisect_right(self.enters[zone], high)
        return self.agvs[zone][first:last]


@dataclass
class SubModelStats:
    freed: int = 0
    literals: int = 0  # order literals created (after merging)
    pair_keys: int = 0  # (pair, zone) keys with at least one freed AGV
    forced_keys: int = 0  # keys whose order the windows force (pruned: no literal)
    constraints: int = 0
    build_s: float = 0.0


@dataclass
class SubModel:
    """A built sub-model: the CP-SAT model, the freed AGVs' time variables, and its figures."""

    model: cp_model.CpModel
    enter: dict[tuple[AgvId, str], cp_model.IntVar]
    leave: dict[tuple[AgvId, str], cp_model.IntVar]
    stats: SubModelStats = field(default_factory=SubModelStats)
    # the freed AGVs' (enter, leave) the sub-model starts from and is hinted with: the
    # incumbent's, with identical freed AGVs' trajectories relabelled into release order
    start: Mapping[tuple[AgvId, str], tuple[int, int]] = field(default_factory=dict)
    # each order literal's value in the start: with the times alone as hint, CP-SAT at 200 AGVs
    # often ends a step without any solution (it does not complete the hint by itself in time)
    literal_hints: list[tuple[cp_model.IntVar, bool]] = field(default_factory=list)


class _Builder:
    def __init__(
        self,
        index: InstanceIndex,
        incumbent: Schedule,
        freed: Iterable[AgvId],
        band: int | None,
        timeline: Timeline | None,
        relabel: bool = True,
    ) -> None:
        self.band = band
        self.timeline = timeline or Timeline.of(index, incumbent)
        self.index = index
        self.instance = index.instance
        self.incumbent = incumbent
        self.freed_ids = sorted(set(freed), key=lambda a: index.position[a])
        self.freed = {index.position[a] for a in self.freed_ids}
        self.model = cp_model.CpModel()
        self.enter: dict[tuple[AgvId, str], cp_model.IntVar] = {}
        self.leave: dict[tuple[AgvId, str], cp_model.IntVar] = {}
        self.stats = SubModelStats(freed=len(self.freed))
        self._parent: dict[PairKey, PairKey] = {}
        self._forced: dict[PairKey, bool] = {}  # root -> "lower index first" when forced
        self._literal: dict[PairKey, Literal] = {}
        self._of_key: dict[PairKey, Literal] = {}
        # freed (AGV index, zone, is_leave) -> (low, high)
        self._range: dict[tuple[int, str, bool], tuple[int, int]] = {}
        # every term's (low, high) a time may take: the freed AGVs' (banded) ranges over the fixed
        # ones' incumbent times (filled once the ranges are known, in _time_variables)
        self._span: dict[tuple[int, str, bool], tuple[int, int]] = {}
        self._partners: dict[int, set[int]] = {}  # freed AGV -> the AGVs it has pairs with
        self.start: dict[tuple[AgvId, str], tuple[int, int]] = {}
        self._release_ordered: list[list[int]] = []  # groups whose release order is fixed
        self.literal_hints: list[tuple[cp_model.IntVar, bool]] = []
        self._relabel(relabel)

    # ----- times: a variable for a freed AGV, the incumbent's constant otherwise ------------
    def _start_enter(self, agv: int, zone: str) -> int:
        key = (self.instance.agvs[agv].id, zone)
        return self.start[key][0] if agv in self.freed else self.incumbent.enter[key]

    def _banded(self, bounds: tuple[int, int], incumbent: int) -> tuple[int, int]:
        """The window, cut to ``band`` around the incumbent's time (which stays inside)."""
        if self.band is None:
            return bounds
        return max(bounds[0], incumbent - self.band), min(bounds[1], incumbent + self.band)

    def ge(self, left: tuple[int, str, bool], right: tuple[int, str, bool], offset: int = 0) -> Any:
        """``time(left) >= time(right) + offset`` for (AGV index, zone, is_leave) terms: True when
        the bounds already imply it (nothing to add), a bool between constants, else a constraint."""
        left_low, left_high = self._span[left]
        right_low, right_high = self._span[right]
        if left_low >= right_high + offset:
            return True
        if left_low == left_high and right_low == right_high:
            return False  # two constants that break it: the other side of the order must hold
        return self._term(left) >= self._term(right) + offset

    def _term(self, term: tuple[int, str, bool]) -> Any:
        agv, zone, is_leave = term
        if agv in self.freed:
            key = (self.index.ids[agv], zone)
            return self.leave[key] if is_leave else self.enter[key]
        return self._span[term][0]

    def _relabel(self, relabel: bool) -> None:
        """Where the freed AGVs start, and which groups of identical ones get their release
        order fixed (see the module docstring, "Dominance").

        The incumbent may pass identical freed AGVs in another order than their releases; the
        fixing would then cut the incumbent (the hint) off, and with a band maybe every
        solution. Swapping their whole trajectories changes neither the objective nor any
        other AGV, so the start gives the k-th released AGV the k-th earliest trajectory; a
        group where that is not a valid release-ordered start (checked, never assumed) keeps
        the incumbent's times and is not fixed. ``relabel=False``: the incumbent's times and
        every group fixed, as before (measured worse: benchmarks/lns_speed.py)."""
        inst, s = self.instance, self.incumbent
        for agv_id in self.freed_ids:
            for zone in inst.agv_by_id[agv_id].route:
                self.start[(agv_id, zone)] = (s.enter[(agv_id, zone)], s.leave[(agv_id, zone)])
        groups: dict[tuple[Any, ...], list[int]] = {}
        for i in sorted(self.freed):
            agv = inst.agvs[i]
            groups.setdefault((agv.route, agv.weight, inst.window(agv)), []).append(i)
        for members in groups.values():
            if len(members) < 2:
                continue
            members.sort(key=lambda i: (inst.agvs[i].release, i))
            if not relabel:
                self._release_ordered.append(members)
                continue
            route = inst.agvs[members[0]].route
            ids = [inst.agvs[i].id for i in members]
            donors = sorted(ids, key=lambda a: (self.start[(a, route[0])], ids.index(a)))
            moved = {(a, z): self.start[(d, z)] for a, d in zip(ids, donors, strict=True) for z in route}
            if self._release_ordered_start(ids, route, moved):
                self.start.update(moved)
                self._release_ordered.append(members)

    def _release_ordered_start(
        self, ids: list[AgvId], route: tuple[str, ...], times: Mapping[tuple[AgvId, str], tuple[int, int]]
    ) -> bool:
        """Whether ``times`` keep every AGV in its window and pass ``ids`` in this order everywhere."""
        inst = self.instance
        for a in ids:
            agv = inst.agv_by_id[a]
            for z in route:
                enter, leave = times[(a, z)]
                low, high = inst.enter_bounds(agv, z)
                low_leave, high_leave = inst.leave_bounds(agv, z)
                if not (low <= enter <= high and low_leave <= leave <= high_leave):
                    return False
        return all(
            times[(first, z)][1] <= times[(second, z)][0]
            for first, second in itertools.pairwise(ids)
            for z in route
        )

    # ----- building ------------------------------------------------------------------------
    def build(self) -> SubModel:
        began = time.perf_counter()
        self._time_variables()
        keys = self._pair_keys()
        self._merge(keys)
        self._make_literals(keys)
        self._zone_exclusivity(keys)
        self._lanes()
        self._no_overlap()
        self._dominance_among_freed()
        self._objective()
        self.stats.pair_keys = len(keys)
        self.stats.build_s = time.perf_counter() - began
        return SubModel(self.model, self.enter, self.leave, self.stats, self.start, self.literal_hints)

    def _time_variables(self) -> None:
        inst = self.instance
        for agv_id in self.freed_ids:
            agv = inst.agv_by_id[agv_id]
            for zone in agv.route:
                key = (agv_id, zone)
                enter = self._banded(inst.enter_bounds(agv, zone), self.start[key][0])
                leave = self._banded(inst.leave_bounds(agv, zone), self.start[key][1])
                i = self.index.position[agv_id]
                self._range[(i, zone, False)], self._range[(i, zone, True)] = enter, leave
                self.enter[key] = self.model.new_int_var(*enter, f"enter[{key}]")
                self.leave[key] = self.model.new_int_var(*leave, f"leave[{key}]")
                self._add(self.leave[key] >= self.enter[key] + inst.zone_time)
            for from_zone, to_zone in agv.legs:
                length = inst.lane(from_zone, to_zone).length
                self._add(self.enter[(agv_id, to_zone)] >= self.leave[(agv_id, from_zone)] + length)
        self._span = dict(self.timeline.spans)
        self._span.update(self._range)

    def _pair_keys(self) -> list[PairKey]:
        """Every (pair, zone) of a freed AGV and an AGV it may meet, each once.

        A fixed AGV whose visit of every zone the two share lies more than the longest headway
        before or after all the freed AGV's (banded) times there is left out entirely: at each
        such zone the order is forced, consistently with the incumbent (which keeps every
        equality between them), and every constraint of the pair is implied by the bounds.
        """
        keys: dict[PairKey, None] = {}
        agvs = self.instance.agvs
        reach = self.index.reach
        for i in sorted(self.freed):
            partners = self._partners.setdefault(i, set())
            for zone in agvs[i].route:
                low = self._range[(i, zone, False)][0] - reach
                high = self._range[(i, zone, True)][1] + reach
                partners.update(self.timeline.meeting(zone, low, high))
            partners.update(
                j for j in self.freed if j != i and not set(agvs[j].route).isdisjoint(agvs[i].route)
            )
            partners.discard(i)
            route = set(agvs[i].route)
            for j in partners:
                for zone in agvs[j].route:
                    if zone in route:
                        keys[(min(i, j), max(i, j), zone)] = None
        return list(keys)

    def _find(self, key: PairKey) -> PairKey:
        root = self._parent.setdefault(key, key)
        while root != self._parent[root]:
            root = self._parent[root]
        while key != root:
            self._parent[key], key = root, self._parent[key]
        return root

    def _merge(self, keys: list[PairKey]) -> None:
        """Union the keys the model's equalities tie together, and note forced orders."""
        for key in keys:
            self._parent.setdefault(key, key)
        next_zone, legs, single = self.index.next_zone, self.index.legs, self.index.single_legs
        for a, b, zone in keys:
            for first, second in ((a, b), (b, a)):
                after = next_zone[first].get(zone)
                if after is None:
                    continue
                # same lane, same direction: no overtaking; head-on on a single track: one order
                theirs = legs[second]
                if (zone, after) in theirs or ((after, zone) in theirs and (zone, after) in single):
                    self._union((a, b, zone), (a, b, after))
        for key in keys:
            forced = self._forced_order(key)
            if forced is None:
                continue
            root = self._find(key)
            if self._forced.get(root, forced) != forced:
                raise ValueError(f"the incumbent contradicts the windows at {key}")  # cannot happen
            self._forced[root] = forced

    def _union(self, first: PairKey, second: PairKey) -> None:
        self._parent[self._find(first)] = self._find(second)

    def _forced_order(self, key: PairKey) -> bool | None:
        """True when the lower-index AGV must pass first, False when the other must, else None."""
        a, b, zone = key
        span = self._span
        a_cannot_lead = span[(a, zone, True)][0] > span[(b, zone, False)][1]
        b_cannot_lead = span[(b, zone, True)][0] > span[(a, zone, False)][1]
        if a_cannot_lead and not b_cannot_lead:
            return False
        if b_cannot_lead and not a_cannot_lead:
            return True
        return None

    def _make_literals(self, keys: list[PairKey]) -> None:
        agvs = self.instance.agvs
        roots = [self._find(key) for key in keys]  # the union-find is final from here on
        for root in roots:
            if root in self._literal:
                continue
            if root in self._forced:
                self._literal[root] = self._forced[root]
                continue
            a, b, zone = root
            literal = self.model.new_bool_var(f"before[{agvs[a].id},{agvs[b].id},{zone}]")
            self._literal[root] = literal
            self.literal_hints.append((literal, self._start_enter(a, zone) < self._start_enter(b, zone)))
            self.stats.literals += 1
        # each key's literal, looked up directly from here on
        self._of_key = {key: self._literal[root] for key, root in zip(keys, roots, strict=True)}
        self.stats.forced_keys = sum(1 for literal in self._of_key.values() if isinstance(literal, bool))

    def first(self, a: int, b: int, zone: str) -> Literal:
        """The literal "``a`` passes ``zone`` before ``b``" (a bool when forced)."""
        key = (a, b, zone) if a < b else (b, a, zone)
        literal = self._of_key.get(key)
        if literal is None:
            literal = self._literal[self._find(key)]
        if a < b:
            return literal
        return (not literal) if isinstance(literal, bool) else ~literal

    def _either(self, literal: Literal, if_true: Any, if_false: Any) -> None:
        """``literal => if_true`` and ``not literal => if_false`` (plain when forced)."""
        if isinstance(literal, bool):
            self._add(if_true if literal else if_false)
            return
        for enforce, constraint in ((literal, if_true), (~literal, if_false)):
            if constraint is False:  # that order is impossible
                self.model.add_bool_or([~enforce])
            elif constraint is not True:
                self.model.add(constraint).only_enforce_if(enforce)
                self.stats.constraints += 1

    def _either_ge(self, literal: Literal, if_true: tuple[Any, ...], if_false: tuple[Any, ...]) -> None:
        """:meth:`_either` of ``ge(*if_true)`` and ``ge(*if_false)``; a forced order derives
        only its own side (the model is the same: ``ge`` adds nothing by itself)."""
        if isinstance(literal, bool):
            self._add(self.ge(*(if_true if literal else if_false)))
            return
        self._either(literal, self.ge(*if_true), self.ge(*if_false))

    def _add(self, constraint: Any) -> None:
        """A constraint; one between constants only (both AGVs fixed) is checked, not added."""
        if isinstance(constraint, bool):
            if not constraint:
                raise ValueError("the incumbent breaks a constraint between fixed AGVs")
            return
        self.model.add(constraint)
        self.stats.constraints += 1

    def _zone_exclusivity(self, keys: list[PairKey]) -> None:
        span = self._span
        for key in keys:
            a, b, zone = key
            literal = self._of_key[key]
            if isinstance(literal, bool):  # most keys: a forced order the bounds already imply
                first, second = (a, b) if literal else (b, a)
                if span[(second, zone, False)][0] >= span[(first, zone, True)][1]:
                    continue
            self._either_ge(literal, ((b, zone, False), (a, zone, True)), ((a, zone, False), (b, zone, True)))

    def _lanes(self) -> None:
        """Headway on shared lanes, and the single-track constraint for head-on pairs."""
        inst = self.instance
        for i in sorted(self.freed):
            agv = inst.agvs[i]
            partners = sorted(j for j in self._partners[i] if not (j in self.freed and j < i))  # pairs once
            for from_zone, to_zone in agv.legs:
                lane = inst.lane(from_zone, to_zone)
                for j in partners:
                    if (from_zone, to_zone) not in self.index.legs[j]:
                        continue
                    literal = self.first(i, j, from_zone)
                    self._either_ge(
                        literal,
                        ((j, from_zone, True), (i, from_zone, True), lane.headway),
                        ((i, from_zone, True), (j, from_zone, True), lane.headway),
                    )
                if not lane.single_track:
                    continue
                for j in partners:
                    if (to_zone, from_zone) not in self.index.legs[j]:
                        continue
                    # i travels from -> to, j the other way: whoever enters the track first has
                    # come off it before the other gets on
                    literal = self.first(i, j, from_zone)
                    self._either_ge(
                        literal,
                        ((j, to_zone, True), (i, to_zone, False)),
                        ((i, from_zone, True), (j, from_zone, False)),
                    )

    def _no_overlap(self) -> None:
        """Per zone, the freed visits and the fixed ones they may meet cannot overlap; implied
        by the pairs, added for CP-SAT's stronger propagation (as in the tight model)."""
        inst = self.instance
        freed_at: dict[str, list[AgvId]] = {}
        for agv_id in self.freed_ids:
            for zone in inst.agv_by_id[agv_id].route:
                freed_at.setdefault(zone, []).append(agv_id)
        for zone, ids in freed_at.items():
            intervals = []
            for agv_id in ids:
                agv, key = inst.agv_by_id[agv_id], (agv_id, zone)
                size = self.model.new_int_var(inst.zone_time, inst.zone_time + inst.window(agv), "")
                self._add(size == self.leave[key] - self.enter[key])
                intervals.append(self.model.new_interval_var(self.enter[key], size, self.leave[key], ""))
            position = self.index.position
            low = min(self._range[(position[a], zone, False)][0] for a in ids)
            high = max(self._range[(position[a], zone, True)][1] for a in ids)
            for j in self.timeline.meeting(zone, low + 1, high - 1):  # the rest cannot meet them
                if j not in self.freed:
                    agv_id = inst.agvs[j].id
                    start, end = self.incumbent.enter[(agv_id, zone)], self.incumbent.leave[(agv_id, zone)]
                    intervals.append(self.model.new_fixed_size_interval_var(start, end - start, ""))
            if len(intervals) > 1:
                self.model.add_no_overlap(intervals)

    def _dominance_among_freed(self) -> None:
        inst = self.instance
        for members in self._release_ordered:
            for leader, follower in itertools.pairwise(members):
                for zone in inst.agvs[leader].route:
                    literal = self.first(leader, follower, zone)
                    if not isinstance(literal, bool):  # a forced one agrees: the windows are equal
                        self.model.add(literal == 1)

    def _objective(self) -> None:
        weights = self.index.weights
        inst = self.instance
        self.model.minimize(
            sum(
                weights[agv_id] * self.leave[(agv_id, inst.agv_by_id[agv_id].route[-1])]
                for agv_id in self.freed_ids
            )
        )


def build_submodel(
    index: InstanceIndex,
    incumbent: Schedule,
    freed: Iterable[AgvId],
    *,
    band: int | None = None,
    timeline: Timeline | None = None,
    relabel: bool = True,
) -> SubModel:
    """The sub-model of ``incumbent`` with ``freed`` AGVs free; see the module docstring.

    ``band``: each freed time stays within ``band`` of the incumbent's (and in its window), so
    that fewer pairs can meet; None leaves the whole window.
    """
    return _Builder(index, incumbent, freed, band, timeline, relabel).build()


def hint_incumbent(sub: SubModel, incumbent: Schedule, *, literals: bool = True) -> None:
    """Hint the freed AGVs' times with the sub-model's start, the incumbent's but for relabelled
    identical AGVs, and with ``literals`` the order literals' values in it too (else they are
    left to presolve)."""
    for key, variable in sub.enter.items():
        sub.model.add_hint(variable, sub.start[key][0] if key in sub.start else incumbent.enter[key])
    for key, variable in sub.leave.items():
        sub.model.add_hint(variable, sub.start[key][1] if key in sub.start else incumbent.leave[key])
    for literal, value in sub.literal_hints if literals else ():
        sub.model.add_hint(literal, value)


@dataclass(frozen=True)
class SubSolution:
    status: str  # optimal / feasible / infeasible / unknown (CP-SAT's word for the sub-model)
    schedule: Schedule | None  # the whole timetable: freed AGVs re-timed, the rest as before
    seconds: float


def solve_submodel(
    sub: SubModel,
    incumbent: Schedule,
    *,
    time_limit: float,
    workers: int = 1,
    seed: int = 0,
    parameters: Mapping[str, int] | None = None,
    hint_literals: bool = True,
) -> SubSolution:
    """Solve the sub-model, hinted with the incumbent; the whole timetable if it found one.

    ``parameters``: CP-SAT parameters by name (e.g. ``cp_model_probing_level``), set first;
    ``hint_literals``: hint the order literals too (:func:`hint_incumbent`)."""
    hint_incumbent(sub, incumbent, literals=hint_literals)
    solver = cp_model.CpSolver()
    for name, value in (parameters or {}).items():
        setattr(solver.parameters, name, value)
    solver.parameters.max_time_in_seconds = max(0.01, float(time_limit))
    solver.parameters.num_workers = int(workers)
    solver.parameters.random_seed = int(seed)
    began = time.perf_counter()
    status = _STATUS.get(solver.solve(sub.model), "unknown")  # type: ignore[call-overload]
    seconds = time.perf_counter() - began
    if status not in ("optimal", "feasible"):
        return SubSolution(status, None, seconds)
    enter = dict(incumbent.enter)
    leave = dict(incumbent.leave)
    enter.update({key: solver.value(var) for key, var in sub.enter.items()})
    leave.update({key: solver.value(var) for key, var in sub.leave.items()})
    return SubSolution(status, Schedule(incumbent.instance, enter, leave, "feasible"), seconds)
