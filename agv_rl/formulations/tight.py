"""The tight formulation: the same schedules as the paper's model, stated for CP-SAT.

What makes it tight, and why each piece is valid:

* **No big-M.** Every disjunction is an implication with an enforcement literal
  (``before => enter_b >= leave_a``). A big-M that is too small silently removes schedules;
  an enforcement literal removes none, and CP-SAT propagates it directly.
* **One Boolean per unordered pair and zone.** ``y(a,b,s) + y(b,a,s) = 1`` means one of the two is
  the negation of the other, so only ``y(a,b,s)`` is kept and ``y(b,a,s)`` is its negation.
* **Merged order literals.** The paper's equalities ``y(a,b,s) = y(a,b,s')`` (no overtaking on a
  shared lane) and ``z(a,b,s,s') = y(a,b,s) = y(a,b,s')`` (single track) say that some literals
  are the same; a union-find merges them into one variable instead of linking copies.
* **Redundant no-overlap per zone.** The zone visits are intervals ``[enter, leave)`` and at most
  one AGV is in a zone at a time, so ``AddNoOverlap`` over each zone's intervals is implied by
  the pairwise constraints; it is added because its propagation (edge finding, energetic
  reasoning) is much stronger than that of the pairs.
* **Window-forced orders.** If ``a`` could only pass ``s`` first by leaving after the latest time
  ``b`` may enter (``earliest leave(a,s) > latest enter(b,s)``), then ``b`` goes first. This
  removes no feasible schedule.
* **Dominance of identical AGVs.** Two AGVs with the same route, weight and window are
  interchangeable: in any schedule, hand the k-th earliest of their trajectories to the k-th
  earliest released one. Each trajectory still lies in its new owner's window (the k AGVs
  released first all finish their trajectories inside windows that end no later than the
  k-th's; symmetrically for the start), every other AGV sees the same occupied intervals, and
  the objective sums the same weighted times. So some optimal schedule passes every zone in
  release order (ties by instance order), and fixing that order loses no optimum.
  **Caller fixings** (fixed orders, pairs or times) name particular AGVs, and swapping a named
  AGV's trajectory could break them. So every AGV that a fixing names is *exempt*: the fixing
  orders only the unnamed members of each group among themselves. The exchange argument still
  holds for them (it needs only that the AGVs swapped are identical; the named ones keep their
  trajectories, and every fixing constrains only named AGVs), so the dominance fixing never
  contradicts a caller and still loses no optimum of the fixed problem.

The tight model's optimum is therefore never worse than the paper model's (which, with its big-M,
can only remove schedules), and it is the true optimum of MODEL.md's problem.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from typing import Any

from ortools.sat.python import cp_model

from agv_rl.instance import Agv, Instance
from agv_rl.schedule import Schedule

PairKey = tuple[int, int, str]  # (index of a, index of b, zone) with index a < index b


class _UnionFind:
    def __init__(self) -> None:
        self.parent: dict[PairKey, PairKey] = {}

    def find(self, key: PairKey) -> PairKey:
        root = self.parent.setdefault(key, key)
        while root != self.parent[root]:
            root = self.parent[root]
        while key != root:  # path compression
            self.parent[key], key = root, self.parent[key]
        return root

    def union(self, first: PairKey, second: PairKey) -> None:
        self.parent[self.find(first)] = self.find(second)


@dataclass
class TightCounts:
    order_literals: int = 0
    pair_keys: int = 0
    dominance_fixed: int = 0
    window_fixed: int = 0
    enforced_constraints: int = 0
    no_overlaps: int = 0


class TightFormulation:
    """Builds the tight model into ``model``; exposes the time variables and order literals."""

    def __init__(
        self,
        instance: Instance,
        model: cp_model.CpModel,
        dominance: bool = True,
        exempt: Collection[Any] = (),
    ) -> None:
        self.instance = instance
        self.model = model
        self.dominance = dominance
        # AGVs named by a caller's fixings are distinguishable: the dominance fixing leaves them out
        self.exempt = frozenset(exempt)
        self.index = {agv.id: i for i, agv in enumerate(instance.agvs)}
        self.enter: dict[tuple[Any, str], cp_model.IntVar] = {}
        self.leave: dict[tuple[Any, str], cp_model.IntVar] = {}
        self.stay: dict[tuple[Any, str], cp_model.IntVar] = {}  # only at shared zones
        self.counts = TightCounts()
        self._literal_of_class: dict[PairKey, cp_model.IntVar] = {}
        self._classes = _UnionFind()

    # ----- public ------------------------------------------------------------------------
    def build(self) -> TightFormulation:
        self._time_variables()
        self._order_literals()
        self._zone_time_and_passing()
        self._zone_exclusivity()
        self._no_overlap()
        self._headway()
        self._single_track()
        self._window_forced_orders()
        if self.dominance:
            self._dominance()
        return self

    def before(self, first: Any, second: Any, zone: str) -> cp_model.LinearExprT:
        """The literal "``first`` passes ``zone`` before ``second``"."""
        i, j = self.index[first], self.index[second]
        if i < j:
            return self._literal((i, j, zone))
        return ~self._literal((j, i, zone))

    def order_literals(self) -> Iterator[tuple[Any, Any, str, cp_model.IntVar]]:
        """Every pair key (a before b at zone, a first in instance order) with its literal."""
        for zone, ids in self.instance.agvs_at.items():
            for position, first in enumerate(ids):
                for second in ids[position + 1 :]:
                    yield first, second, zone, self.before(first, second, zone)

    # ----- variables ---------------------------------------------------------------------
    def _time_variables(self) -> None:
        for agv in self.instance.agvs:
            for zone in agv.route:
                key = (agv.id, zone)
                self.enter[key] = self.model.new_int_var(
                    *self.instance.enter_bounds(agv, zone), f"enter[{agv.id},{zone}]"
                )
                self.leave[key] = self.model.new_int_var(
                    *self.instance.leave_bounds(agv, zone), f"leave[{agv.id},{zone}]"
                )

    def _pair_key(self, first: Agv, second: Agv, zone: str) -> PairKey:
        i, j = self.index[first.id], self.index[second.id]
        return (i, j, zone) if i < j else (j, i, zone)

    def _order_literals(self) -> None:
        """One literal per class of pair keys that the model's equalities declare equal."""
        for zone, ids in self.instance.agvs_at.items():
            for position, first in enumerate(ids):
                for second in ids[position + 1 :]:
                    i, j = sorted((self.index[first], self.index[second]))
                    self._classes.find((i, j, zone))
        for one, other, from_zone, to_zone in self.instance.same_direction_pairs():
            self._classes.union(self._pair_key(one, other, from_zone), self._pair_key(one, other, to_zone))
        for one, other, from_zone, to_zone in self.instance.opposite_single_track_pairs():
            self._classes.union(self._pair_key(one, other, from_zone), self._pair_key(one, other, to_zone))
        agvs = self.instance.agvs
        for key in list(self._classes.parent):
            root = self._classes.find(key)
            if root not in self._literal_of_class:
                i, j, zone = root
                self._literal_of_class[root] = self.model.new_bool_var(
                    f"before[{agvs[i].id},{agvs[j].id},{zone}]"
                )
        self.counts.pair_keys = len(self._classes.parent)
        self.counts.order_literals = len(self._literal_of_class)

    def _literal(self, key: PairKey) -> cp_model.IntVar:
        return self._literal_of_class[self._classes.find(key)]

    # ----- constraint families -------------------------------------------------------------
    def _zone_time_and_passing(self) -> None:
        for agv in self.instance.agvs:
            for zone in agv.route:
                key = (agv.id, zone)
                self.model.add(self.leave[key] >= self.enter[key] + self.instance.zone_time)
            for from_zone, to_zone in agv.legs:
                length = self.instance.lane(from_zone, to_zone).length
                self.model.add(self.enter[(agv.id, to_zone)] >= self.leave[(agv.id, from_zone)] + length)

    def _enforce(self, literal: Any, constraint: cp_model.BoundedLinearExpression) -> None:
        self.model.add(constraint).only_enforce_if(literal)
        self.counts.enforced_constraints += 1

    def _zone_exclusivity(self) -> None:
        for first, second, zone, literal in self.order_literals():
            a, b = (first, zone), (second, zone)
            self._enforce(literal, self.enter[b] >= self.leave[a])
            self._enforce(~literal, self.enter[a] >= self.leave[b])

    def _no_overlap(self) -> None:
        for zone, ids in self.instance.agvs_at.items():
            if len(ids) < 2:
                continue
            intervals = [self._visit_interval(a, zone) for a in ids]
            self.model.add_no_overlap(intervals)
            self.counts.no_overlaps += 1

    def _visit_interval(self, agv_id: Any, zone: str) -> cp_model.IntervalVar:
        # CP-SAT wants an affine size, hence a stay variable: leave - enter
        key = (agv_id, zone)
        longest = self.instance.zone_time + self.instance.window(self.instance.agv_by_id[agv_id])
        self.stay[key] = self.model.new_int_var(self.instance.zone_time, longest, f"stay[{agv_id},{zone}]")
        return self.model.new_interval_var(
            self.enter[key], self.stay[key], self.leave[key], f"visit[{agv_id},{zone}]"
        )

    def _headway(self) -> None:
        for one, other, from_zone, to_zone in self.instance.same_direction_pairs():
            headway = self.instance.lane(from_zone, to_zone).headway
            literal = self.before(one.id, other.id, from_zone)
            a, b = (one.id, from_zone), (other.id, from_zone)
            self._enforce(literal, self.leave[b] >= self.leave[a] + headway)
            self._enforce(~literal, self.leave[a] >= self.leave[b] + headway)

    def _single_track(self) -> None:
        # `forward` goes from_zone -> to_zone, `backward` the other way on the same track
        for forward, backward, from_zone, to_zone in self.instance.opposite_single_track_pairs():
            literal = self.before(forward.id, backward.id, from_zone)
            f, b = forward.id, backward.id
            self._enforce(literal, self.leave[(b, to_zone)] >= self.enter[(f, to_zone)])
            self._enforce(~literal, self.leave[(f, from_zone)] >= self.enter[(b, from_zone)])

    def _window_forced_orders(self) -> None:
        inst = self.instance
        for first, second, zone, literal in self.order_literals():
            a, b = inst.agv_by_id[first], inst.agv_by_id[second]
            a_cannot_lead = inst.leave_bounds(a, zone)[0] > inst.enter_bounds(b, zone)[1]
            b_cannot_lead = inst.leave_bounds(b, zone)[0] > inst.enter_bounds(a, zone)[1]
            if a_cannot_lead and not b_cannot_lead:
                self.model.add(literal == 0)
                self.counts.window_fixed += 1
            elif b_cannot_lead and not a_cannot_lead:
                self.model.add(literal == 1)
                self.counts.window_fixed += 1

    def _dominance(self) -> None:
        for group in interchangeable_groups(self.instance, self.exempt):
            for i, leader in enumerate(group):
                for follower in group[i + 1 :]:
                    for zone in leader.route:
                        self.model.add(self.before(leader.id, follower.id, zone) == 1)
                    self.counts.dominance_fixed += 1


def interchangeable_groups(instance: Instance, exempt: Collection[Any] = ()) -> list[tuple[Agv, ...]]:
    """AGVs with the same route, weight and window, each group in release order (ties: instance
    order): the order the dominance fixing imposes on them at every zone. AGVs in ``exempt``
    (named by a caller's fixings) belong to no group."""
    groups: dict[tuple[Any, ...], list[Agv]] = {}
    for agv in instance.agvs:
        if agv.id in exempt:
            continue
        groups.setdefault((agv.route, agv.weight, instance.window(agv)), []).append(agv)
    position = {agv.id: i for i, agv in enumerate(instance.agvs)}
    return [
        tuple(sorted(members, key=lambda a: (a.release, position[a.id])))
        for members in groups.values()
        if len(members) > 1
    ]


def dominance_relabelling(schedule: Schedule, exempt: Collection[Any] = ()) -> dict[Any, Any]:
    """Who should own each AGV's trajectory so that identical AGVs pass in release order.

    The k-th earliest trajectory of a group goes to the group's k-th AGV; by the exchange
    argument above this keeps every window and the objective. Maps old owner -> new owner.
    """
    relabel: dict[Any, Any] = {}
    for group in interchangeable_groups(schedule.instance, exempt):
        first_zone = group[0].route[0]
        by_time = sorted(
            group, key=lambda a: (schedule.enter[(a.id, first_zone)], schedule.leave[(a.id, first_zone)])
        )
        relabel.update({old.id: new.id for old, new in zip(by_time, group, strict=True)})
    return relabel


def in_dominance_order(schedule: Schedule, exempt: Collection[Any] = ()) -> Schedule:
    """The same timetable with identical AGVs' trajectories handed out in release order, so
    that it satisfies the tight model's dominance fixing (a usable hint); ``exempt`` AGVs keep
    their own trajectories."""
    relabel = dominance_relabelling(schedule, exempt)
    if all(old == new for old, new in relabel.items()):
        return schedule
    enter = {(relabel.get(a, a), z): t for (a, z), t in schedule.enter.items()}
    leave = {(relabel.get(a, a), z): t for (a, z), t in schedule.leave.items()}
    return Schedule(schedule.instance, enter, leave, schedule.status, schedule.metadata)


def tight_stats(instance: Instance) -> dict[str, Any]:
    """Sizes of the tight model, for ``agv-rl stats --formulation tight``."""
    model = cp_model.CpModel()
    formulation = TightFormulation(instance, model).build()
    counts = formulation.counts
    proto = model.proto
    return {
        "int": len(formulation.enter) + len(formulation.leave) + len(formulation.stay),
        "bool": counts.order_literals,
        "pair_keys_merged": counts.pair_keys - counts.order_literals,
        "constraints": len(proto.constraints),
        "enforced_constraints": counts.enforced_constraints,
        "no_overlap": counts.no_overlaps,
        "dominance_fixed_pairs": counts.dominance_fixed,
        "window_fixed_orders": counts.window_fixed,
    }
