"""Timetables (``agv-schedule/1``): their objective, zone orders and our own validator.

Whatever produced a timetable (CP-SAT, a CQM sample, a policy rollout), :meth:`Schedule.violations`
checks the times alone against every constraint family of MODEL.md; no solver flag is trusted.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from itertools import pairwise
from typing import Any

from agv_rl.errors import ScheduleError
from agv_rl.instance import AgvId, Instance

FORMAT = "agv-schedule/1"
STATUSES = ("optimal", "feasible", "infeasible", "unknown")

Key = tuple[AgvId, str]  # (AGV id, zone)


@dataclass(frozen=True)
class Violation:
    """One broken constraint: its family, the AGVs and zone involved, and the numbers."""

    family: str
    agvs: tuple[AgvId, ...]
    zone: str
    message: str

    def __str__(self) -> str:
        return f"{self.family}: {self.message}"


@dataclass(frozen=True)
class Schedule:
    """Enter and leave times of every AGV at every zone of its route."""

    instance: Instance
    enter: Mapping[Key, int]
    leave: Mapping[Key, int]
    status: str = "feasible"
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, times in (("enter", self.enter), ("leave", self.leave)):
            _check_coverage(self.instance, name, times)
        if self.status not in STATUSES:
            raise ScheduleError("status", self.status, f"must be one of {', '.join(STATUSES)}")

    # ----- derived ---------------------------------------------------------------------
    @property
    def objective(self) -> float:
        last = {agv.id: self.leave[(agv.id, agv.route[-1])] for agv in self.instance.agvs}
        return self.instance.objective_of(last)

    @cached_property
    def zone_orders(self) -> dict[str, list[AgvId]]:
        """The order in which AGVs pass each zone, read off the enter (then leave) times."""
        position = {agv.id: index for index, agv in enumerate(self.instance.agvs)}
        orders: dict[str, list[AgvId]] = {}
        for zone, ids in self.instance.agvs_at.items():
            if ids:
                orders[zone] = sorted(
                    ids,
                    key=lambda a: (self.enter[(a, zone)], self.leave[(a, zone)], position[a]),
                )
        return orders

    def with_status(self, status: str, **metadata: Any) -> Schedule:
        return Schedule(self.instance, self.enter, self.leave, status, {**self.metadata, **metadata})

    # ----- validation ------------------------------------------------------------------
    def violations(self) -> list[Violation]:
        """Every broken constraint, checked from the times alone (empty list: feasible)."""
        found: list[Violation] = []
        found += self._window_violations()
        found += self._zone_time_violations()
        found += self._passing_violations()
        found += self._exclusivity_violations()
        if not self._lanes_in_order():  # else neither check can find anything (see there)
            found += self._headway_violations()
            found += self._overtaking_violations()
        found += self._single_track_violations()
        return found

    def is_feasible(self) -> bool:
        return not self.violations()

    def _window_violations(self) -> Iterable[Violation]:
        inst = self.instance
        for agv in inst.agvs:
            for zone in agv.route:
                for what, times, (low, high) in (
                    ("enters", self.enter, inst.enter_bounds(agv, zone)),
                    ("leaves", self.leave, inst.leave_bounds(agv, zone)),
                ):
                    time = times[(agv.id, zone)]
                    if not low <= time <= high:
                        yield Violation(
                            "window",
                            (agv.id,),
                            zone,
                            f"AGV {agv.id} {what} {zone} at {time}, outside its window [{low}, {high}]",
                        )

    def _zone_time_violations(self) -> Iterable[Violation]:
        need = self.instance.zone_time
        for agv in self.instance.agvs:
            for zone in agv.route:
                stay = self.leave[(agv.id, zone)] - self.enter[(agv.id, zone)]
                if stay < need:
                    yield Violation(
                        "zone_time",
                        (agv.id,),
                        zone,
                        f"AGV {agv.id} stays {stay} in {zone}, less than the zone time {need}",
                    )

    def _passing_violations(self) -> Iterable[Violation]:
        for agv in self.instance.agvs:
            for from_zone, to_zone in agv.legs:
                length = self.instance.lane(from_zone, to_zone).length
                left = self.leave[(agv.id, from_zone)]
                arrived = self.enter[(agv.id, to_zone)]
                if arrived < left + length:
                    yield Violation(
                        "passing",
                        (agv.id,),
                        to_zone,
                        f"AGV {agv.id} leaves {from_zone} at {left} and enters {to_zone} at "
                        f"{arrived}, sooner than the lane length {length}",
                    )

    def _exclusivity_violations(self) -> Iterable[Violation]:
        for zone, order in self.zone_orders.items():
            for i, first in enumerate(order):
                leaves = self.leave[(first, zone)]
                for k in range(i + 1, len(order)):
                    second = order[k]
                    # sorted by enter time, so `second` may not enter before `first` leaves; once
                    # one enters after `first` has left, every later one does too
                    if self.enter[(second, zone)] >= leaves:
                        break
                    yield Violation(
                        "zone_exclusivity",
                        (first, second),
                        zone,
                        f"AGVs {first} [{self.enter[(first, zone)]}, {leaves}]"
                        f" and {second} [{self.enter[(second, zone)]}, "
                        f"{self.leave[(second, zone)]}] are in {zone} at the same time",
                    )

    @cached_property
    def _zone_rank(self) -> dict[str, dict[AgvId, int]]:
        """Each AGV's place in each derived zone order (a look-up, not a scan, per pair)."""
        return {zone: {a: i for i, a in enumerate(order)} for zone, order in self.zone_orders.items()}

    def _first_at(self, zone: str, a: AgvId, b: AgvId) -> bool:
        """Whether ``a`` passes ``zone`` before ``b``, by the derived zone order."""
        rank = self._zone_rank[zone]
        return rank[a] < rank[b]

    def _lanes_in_order(self) -> bool:
        """Whether every lane's travellers (one direction) reach its far end in the order they
        left, each leaving at least the headway after the one before: then no pair breaks the
        headway (gaps between non-neighbours are sums of gaps >= headway >= 0) and none
        overtakes, so the pairwise checks, quadratic per lane, can be skipped. When this says
        False, the pairwise checks run and list every violation as before."""
        rank = self._zone_rank
        agvs = self.instance.agvs
        for (from_zone, to_zone), indices in self.instance.travellers.items():
            if len(indices) < 2:
                continue
            ids = [agvs[i].id for i in indices]
            at_from = sorted(ids, key=rank[from_zone].__getitem__)
            if at_from != sorted(ids, key=rank[to_zone].__getitem__):
                return False
            headway = self.instance.lane(from_zone, to_zone).headway
            leaves = [self.leave[(agv, from_zone)] for agv in at_from]
            if any(later - earlier < headway for earlier, later in pairwise(leaves)):
                return False
        return True

    def _headway_violations(self) -> Iterable[Violation]:
        for one, other, from_zone, to_zone in self.instance.same_direction_pairs():
            first, second = (one.id, other.id)
            if not self._first_at(from_zone, first, second):
                first, second = second, first
            headway = self.instance.lane(from_zone, to_zone).headway
            gap = self.leave[(second, from_zone)] - self.leave[(first, from_zone)]
            if gap < headway:
                yield Violation(
                    "headway",
                    (first, second),
                    from_zone,
                    f"AGVs {first} and {second} leave {from_zone} towards {to_zone} {gap} apart, "
                    f"less than the headway {headway}",
                )

    def _overtaking_violations(self) -> Iterable[Violation]:
        for one, other, from_zone, to_zone in self.instance.same_direction_pairs():
            before = self._first_at(from_zone, one.id, other.id)
            after = self._first_at(to_zone, one.id, other.id)
            if before != after:
                first, second = (one.id, other.id) if before else (other.id, one.id)
                yield Violation(
                    "no_overtaking",
                    (first, second),
                    to_zone,
                    f"AGV {second} overtakes {first} on the lane {from_zone}->{to_zone}",
                )

    def _single_track_violations(self) -> Iterable[Violation]:
        # `forward` travels from_zone -> to_zone, `backward` the other way on one track
        for forward, backward, from_zone, to_zone in self.instance.opposite_single_track_pairs():
            a, b = forward.id, backward.id
            at_from = self._first_at(from_zone, a, b)
            at_to = self._first_at(to_zone, a, b)
            track = f"{from_zone}-{to_zone}"
            if at_from != at_to:
                yield Violation(
                    "single_track",
                    (a, b),
                    to_zone,
                    f"AGVs {a} and {b} pass {from_zone} and {to_zone} in different orders, "
                    f"so they meet head-on on the single track {track}",
                )
            elif at_from and self.leave[(b, to_zone)] < self.enter[(a, to_zone)]:
                yield Violation(
                    "single_track",
                    (a, b),
                    to_zone,
                    f"AGV {b} leaves {to_zone} onto the single track {track} at "
                    f"{self.leave[(b, to_zone)]}, before AGV {a} has come off it at "
                    f"{self.enter[(a, to_zone)]}",
                )
            elif not at_from and self.leave[(a, from_zone)] < self.enter[(b, from_zone)]:
                yield Violation(
                    "single_track",
                    (b, a),
                    from_zone,
                    f"AGV {a} leaves {from_zone} onto the single track {track} at "
                    f"{self.leave[(a, from_zone)]}, before AGV {b} has come off it at "
                    f"{self.enter[(b, from_zone)]}",
                )

    # ----- JSON ------------------------------------------------------------------------
    def to_dict(self, include_violations: bool = True) -> dict[str, Any]:
        data: dict[str, Any] = {
            "format": FORMAT,
            "instance": self.instance.name,
            "objective": self.objective,
            "status": self.status,
            "agvs": [
                {
                    "id": agv.id,
                    "zones": [
                        {
                            "zone": zone,
                            "enter": self.enter[(agv.id, zone)],
                            "leave": self.leave[(agv.id, zone)],
                        }
                        for zone in agv.route
                    ],
                }
                for agv in self.instance.agvs
            ],
            "zone_orders": self.zone_orders,
        }
        if include_violations:
            data["violations"] = [str(v) for v in self.violations()]
        data.update(self.metadata)
        return data

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: Any, instance: Instance) -> Schedule:
        """Read an ``agv-schedule/1`` document against its instance; raises ScheduleError."""
        if not isinstance(data, Mapping):
            raise ScheduleError("schedule", data, "must be a JSON object")
        if data.get("format") != FORMAT:
            raise ScheduleError("format", data.get("format"), f"must be '{FORMAT}'")
        if data.get("instance", instance.name) != instance.name:
            raise ScheduleError(
                "instance", data.get("instance"), f"this schedule is not for '{instance.name}'"
            )
        agvs = data.get("agvs")
        if not isinstance(agvs, list):
            raise ScheduleError("agvs", agvs, "must be a list")
        enter: dict[Key, int] = {}
        leave: dict[Key, int] = {}
        known = instance.agv_by_id
        seen: set[AgvId] = set()
        for i, item in enumerate(agvs):
            agv_id = item.get("id") if isinstance(item, Mapping) else None
            if isinstance(agv_id, bool) or not isinstance(agv_id, int | str) or agv_id not in known:
                raise ScheduleError(f"agvs[{i}].id", agv_id, "no such AGV in the instance")
            if agv_id in seen:
                raise ScheduleError(f"agvs[{i}].id", agv_id, "this AGV is listed twice")
            seen.add(agv_id)
            zones = item.get("zones")
            if not isinstance(zones, list):
                raise ScheduleError(f"agvs[{i}].zones", zones, "must be a list")
            for k, visit in enumerate(zones):
                where = f"agvs[{i}].zones[{k}]"
                if not isinstance(visit, Mapping):
                    raise ScheduleError(where, visit, "must be a JSON object")
                zone = visit.get("zone")
                if not isinstance(zone, str):
                    raise ScheduleError(f"{where}.zone", zone, "must be a zone name")
                key = (agv_id, zone)
                if key in enter:
                    raise ScheduleError(f"{where}.zone", zone, "this zone is listed twice for the AGV")
                enter[key] = _time(visit.get("enter"), f"{where}.enter")
                leave[key] = _time(visit.get("leave"), f"{where}.leave")
        status = data.get("status", "feasible")
        return cls(instance, enter, leave, status if status in STATUSES else "unknown")

    @classmethod
    def from_json(cls, text: str, instance: Instance) -> Schedule:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ScheduleError(
                "schedule", text[:40], f"malformed JSON at line {error.lineno} column {error.colno}"
            ) from None
        return cls.from_dict(data, instance)


def _check_coverage(instance: Instance, name: str, times: Mapping[Key, int]) -> None:
    """Exactly one ``name`` time per AGV and zone of its route. Locations name AGVs by id
    (``agvs[id=3]``), since a timetable built in Python has no list positions to point to."""
    given: dict[AgvId, set[Any]] = {}
    for agv_id, zone in times:
        given.setdefault(agv_id, set()).add(zone)
    for agv in instance.agvs:
        if agv.id not in given:
            listed = [other.id for other in instance.agvs if other.id in given]
            raise ScheduleError("agvs", listed, f"AGV {agv.id} is missing")
        missing = [zone for zone in agv.route if zone not in given[agv.id]]
        if missing:
            raise ScheduleError(
                f"agvs[id={agv.id}].zones", missing[0], f"AGV {agv.id} has no {name} time for this zone"
            )
        extra = sorted(given[agv.id] - set(agv.route), key=str)
        if extra:
            raise ScheduleError(f"agvs[id={agv.id}].zones", extra[0], f"zone is not on AGV {agv.id}'s route")
    unknown = sorted(set(given) - set(instance.agv_by_id), key=str)
    if unknown:
        raise ScheduleError("agvs", unknown[0], "no such AGV in the instance")


def _time(value: Any, where: str) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or (isinstance(value, float) and not (math.isfinite(value) and value.is_integer()))
    ):
        raise ScheduleError(where, value, "must be an integer time")
    return int(value)
