"""The problem data: zones, lanes and AGVs, immutable and validated when built.

An :class:`Instance` is read from and written to ``agv-instance/1`` JSON (see MODEL.md).
Construction validates everything, so every other module may assume a consistent instance.

**Numeric limits.** Every time-like field (``release``, ``d_max``, ``zone_time``, a lane's
``length`` and ``headway``, ``big_m``) is at most :data:`MAX_TIME` (10**9), a weight at most
:data:`MAX_WEIGHT` (10**6), every AGV's latest possible leave time at most :data:`MAX_HORIZON`
(2**40), and the objective, scaled to integers as CP-SAT sees it (``weight / d_max`` over a
common denominator of at most 10**9), at most :data:`MAX_SCALED_OBJECTIVE` (2**53) at those
latest times. So every instance that parses fits CP-SAT's int64 arithmetic with a factor of
1024 to spare (and its objective is exact as a float); anything beyond is an
:class:`InstanceError` naming the field, never an overflow inside a solver.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from typing import Any

from agv_rl.errors import InputError, InstanceError

FORMAT = "agv-instance/1"

MAX_TIME = 10**9  # any one time-like field
MAX_WEIGHT = 10**6
MAX_HORIZON = 2**40  # an AGV's latest leave time: release + travel + window
MAX_SCALED_OBJECTIVE = 2**53  # sum of integer objective coefficients x latest leave times
OBJECTIVE_SCALE_LIMIT = 10**9  # CP-SAT's largest common denominator (agv_rl.solvers.cpsat)

AgvId = int | str
OrderPair = tuple[AgvId, AgvId, str]  # (first, second, zone): first passes zone before second


@dataclass(frozen=True)
class Lane:
    """A lane joining two zones; ``length`` is the same in both directions."""

    from_zone: str
    to_zone: str
    length: int
    headway: int
    single_track: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "from": self.from_zone,
            "to": self.to_zone,
            "length": self.length,
            "headway": self.headway,
            "single_track": self.single_track,
        }


@dataclass(frozen=True)
class Agv:
    """One AGV: the zones it passes in order, its release time and its priority."""

    id: AgvId
    route: tuple[str, ...]
    release: int
    weight: float
    d_max: int | None = None  # overrides the instance's window when set

    @cached_property
    def legs(self) -> tuple[tuple[str, str], ...]:
        """The lanes the AGV travels, as (from zone, to zone) in travel direction (found once:
        the timetable and the validator ask every AGV for them on every call)."""
        return tuple(zip(self.route, self.route[1:], strict=False))

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "id": self.id,
            "route": list(self.route),
            "release": self.release,
            "weight": self.weight,
        }
        if self.d_max is not None:
            data["d_max"] = self.d_max
        return data


@dataclass(frozen=True)
class Instance:
    """A validated AGV zone-scheduling instance."""

    name: str
    d_max: int
    zone_time: int
    lanes: tuple[Lane, ...]
    agvs: tuple[Agv, ...]
    big_m: int = 50
    description: str = ""
    source: str = ""
    extra_zones: tuple[str, ...] = field(default=())  # zones that no lane touches

    def __post_init__(self) -> None:
        _validate(self)

    # ----- derived data ---------------------------------------------------------------
    @cached_property
    def zones(self) -> tuple[str, ...]:
        """Every zone, in order of first mention (lanes, then isolated zones)."""
        seen: dict[str, None] = {}
        for lane in self.lanes:
            seen.setdefault(lane.from_zone)
            seen.setdefault(lane.to_zone)
        for zone in self.extra_zones:
            seen.setdefault(zone)
        return tuple(seen)

    @cached_property
    def _lane_index(self) -> dict[tuple[str, str], Lane]:
        index: dict[tuple[str, str], Lane] = {}
        for lane in self.lanes:
            index[(lane.from_zone, lane.to_zone)] = lane
            index[(lane.to_zone, lane.from_zone)] = lane
        return index

    def lane(self, from_zone: str, to_zone: str) -> Lane:
        """The lane joining two zones, whichever direction it was declared in."""
        return self._lane_index[(from_zone, to_zone)]

    def has_lane(self, from_zone: str, to_zone: str) -> bool:
        return (from_zone, to_zone) in self._lane_index

    @cached_property
    def agv_by_id(self) -> dict[AgvId, Agv]:
        return {agv.id: agv for agv in self.agvs}

    def window(self, agv: Agv) -> int:
        """The length of the time window of ``agv``'s time variables."""
        return self.d_max if agv.d_max is None else agv.d_max

    @cached_property
    def earliest_enter(self) -> dict[tuple[AgvId, str], int]:
        """Lower bound of every enter time: release plus undisturbed travel (MODEL.md)."""
        bounds: dict[tuple[AgvId, str], int] = {}
        for agv in self.agvs:
            time = agv.release
            for index, zone in enumerate(agv.route):
                if index:
                    time += self.zone_time + self.lane(agv.route[index - 1], zone).length
                bounds[(agv.id, zone)] = time
        return bounds

    def enter_bounds(self, agv: Agv, zone: str) -> tuple[int, int]:
        low = self.earliest_enter[(agv.id, zone)]
        return low, low + self.window(agv)

    def leave_bounds(self, agv: Agv, zone: str) -> tuple[int, int]:
        low = self.earliest_enter[(agv.id, zone)] + self.zone_time
        return low, low + self.window(agv)

    @cached_property
    def agvs_at(self) -> dict[str, tuple[AgvId, ...]]:
        """The AGVs that pass each zone, in instance order."""
        at: dict[str, list[AgvId]] = {zone: [] for zone in self.zones}
        for agv in self.agvs:
            for zone in agv.route:
                at[zone].append(agv.id)
        return {zone: tuple(ids) for zone, ids in at.items()}

    @cached_property
    def _travellers(self) -> dict[tuple[str, str], tuple[int, ...]]:
        """The AGVs (instance positions, ascending) that travel each lane in each direction."""
        found: dict[tuple[str, str], list[int]] = {}
        for index, agv in enumerate(self.agvs):
            for leg in agv.legs:
                found.setdefault(leg, []).append(index)
        return {leg: tuple(indices) for leg, indices in found.items()}

    @property
    def travellers(self) -> Mapping[tuple[str, str], tuple[int, ...]]:
        """The AGVs (instance positions, ascending) that travel each lane, per direction."""
        return self._travellers

    def _pairs_by_leg(self, partner_leg: Any) -> Iterator[tuple[Agv, Agv, str, str]]:
        """(first, second, from, to) for i < j, j's leg (from, to) paired with i's leg
        ``partner_leg((from, to))`` (None: no pair): in the order a scan of all pairs gives
        (first by i, then second by j, then j's legs in route order), at the cost of the
        pairs found rather than of all pairs of AGVs."""
        travellers = self._travellers
        for i, first in enumerate(self.agvs):
            partners: set[int] = set()
            for leg in first.legs:
                for other in (leg, (leg[1], leg[0])):
                    if partner_leg(other) == leg:
                        partners.update(j for j in travellers.get(other, ()) if j > i)
            legs = set(first.legs)
            for j in sorted(partners):
                second = self.agvs[j]
                for leg in second.legs:
                    paired = partner_leg(leg)
                    if paired is not None and paired in legs:
                        yield first, second, leg[0], leg[1]

    def same_direction_pairs(self) -> Iterator[tuple[Agv, Agv, str, str]]:
        """Unordered pairs of AGVs that travel one lane in the same direction (i < j)."""
        return iter(self._same_direction_pairs)

    def opposite_single_track_pairs(self) -> Iterator[tuple[Agv, Agv, str, str]]:
        """Unordered pairs meeting head-on on a single track: first travels from->to."""
        return iter(self._opposite_single_track_pairs)

    # the pairs are asked for on every validation and sub-model: found once (an instance is immutable)
    @cached_property
    def _same_direction_pairs(self) -> tuple[tuple[Agv, Agv, str, str], ...]:
        return tuple(self._pairs_by_leg(lambda leg: leg))

    @cached_property
    def _opposite_single_track_pairs(self) -> tuple[tuple[Agv, Agv, str, str], ...]:
        pairs = self._pairs_by_leg(self._reverse_if_single)
        return tuple((first, second, to_zone, from_zone) for first, second, from_zone, to_zone in pairs)

    def _reverse_if_single(self, leg: tuple[str, str]) -> tuple[str, str] | None:
        return (leg[1], leg[0]) if self.lane(*leg).single_track else None

    def objective_of(self, last_leave: Mapping[AgvId, float]) -> float:
        """``sum_j weight_j * leave(j, last zone) / d_max_j`` (MODEL.md).

        Summed exactly (weights read as the decimals they were written as), so that equal
        timetables give equal floats whatever produced them.
        """
        coefficients, scale = self.objective_coefficients
        leaves = [last_leave[agv.id] for agv in self.agvs]
        if all(float(leave).is_integer() for leave in leaves):  # times are integers: one exact sum
            total = sum(c * int(leave) for c, leave in zip(coefficients, leaves, strict=True))
            return float(Fraction(total, scale))
        exact = sum(
            Fraction(str(agv.weight)) * Fraction(str(leave)) / self.window(agv)
            for agv, leave in zip(self.agvs, leaves, strict=True)
        )
        return float(exact)

    @cached_property
    def objective_coefficients(self) -> tuple[tuple[int, ...], int]:
        """Integer ``weight/d_max`` over one common denominator, per AGV in instance order, and
        that denominator (weights read as the decimals they were written as)."""
        exact = [Fraction(str(agv.weight)) / self.window(agv) for agv in self.agvs]
        scale = math.lcm(*(value.denominator for value in exact)) if exact else 1
        return tuple(int(value * scale) for value in exact), scale

    # ----- JSON ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"format": FORMAT, "name": self.name}
        if self.description:
            data["description"] = self.description
        if self.source:
            data["source"] = self.source
        data.update(d_max=self.d_max, big_m=self.big_m, zone_time=self.zone_time)
        if self.extra_zones:
            data["zones"] = list(self.extra_zones)
        data["lanes"] = [lane.to_dict() for lane in self.lanes]
        data["agvs"] = [agv.to_dict() for agv in self.agvs]
        return data

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: Any) -> Instance:
        """Build from a parsed ``agv-instance/1`` document; raises :class:`InstanceError`."""
        if not isinstance(data, Mapping):
            raise InstanceError("instance", data, "must be a JSON object")
        if data.get("format") != FORMAT:
            raise InstanceError("format", data.get("format"), f"must be '{FORMAT}'")
        lanes_data = _require(data, "lanes", list, "lanes")
        agvs_data = _require(data, "agvs", list, "agvs")
        extra = data.get("zones", [])
        if not isinstance(extra, list) or not all(isinstance(z, str) for z in extra):
            raise InstanceError("zones", extra, "must be a list of zone names")
        return cls(
            name=_require(data, "name", str, "name"),
            description=_optional_str(data, "description"),
            source=_optional_str(data, "source"),
            d_max=_integer(data.get("d_max"), "d_max", minimum=1),
            big_m=_integer(data.get("big_m", 50), "big_m"),
            zone_time=_integer(data.get("zone_time"), "zone_time", minimum=1),
            lanes=tuple(_lane(item, f"lanes[{i}]") for i, item in enumerate(lanes_data)),
            agvs=tuple(_agv(item, f"agvs[{i}]") for i, item in enumerate(agvs_data)),
            extra_zones=tuple(extra),
        )

    @classmethod
    def from_json(cls, text: str | bytes) -> Instance:
        """Build from ``agv-instance/1`` text, decoded within agv_rl.jsonio's depth limit."""
        from agv_rl.jsonio import decode

        try:
            data = decode(text, "instance")
        except InputError as error:
            raise InstanceError(error.field, error.value, error.problem) from None
        return cls.from_dict(data)


# ----- parsing helpers -------------------------------------------------------------------
def _require(data: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in data:
        raise InstanceError(where, None, "is missing")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise InstanceError(where, value, f"must be a {kind.__name__}")
    return value


def _optional_str(data: Mapping[str, Any], key: str) -> str:
    value = data.get(key, "")
    if not isinstance(value, str):
        raise InstanceError(key, value, "must be a string")
    return value


def _integer(value: Any, where: str, minimum: int = 0) -> int:
    """Accept ints (and floats with integral value, as JSON writers produce); else fail."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InstanceError(where, value, f"must be an integer >= {minimum}")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise InstanceError(where, value, f"must be an integer >= {minimum}")
    if value < minimum:
        raise InstanceError(where, value, f"must be an integer >= {minimum}")
    if value > MAX_TIME:
        raise InstanceError(where, value, f"must be at most {MAX_TIME} (agv-rl's limit on times)")
    return int(value)


def _lane(item: Any, where: str) -> Lane:
    if not isinstance(item, Mapping):
        raise InstanceError(where, item, "must be a JSON object")
    single = item.get("single_track", False)
    if not isinstance(single, bool):
        raise InstanceError(f"{where}.single_track", single, "must be true or false")
    return Lane(
        from_zone=_require(item, "from", str, f"{where}.from"),
        to_zone=_require(item, "to", str, f"{where}.to"),
        length=_integer(item.get("length"), f"{where}.length"),
        headway=_integer(item.get("headway"), f"{where}.headway"),
        single_track=single,
    )


def _agv(item: Any, where: str) -> Agv:
    if not isinstance(item, Mapping):
        raise InstanceError(where, item, "must be a JSON object")
    agv_id = item.get("id")
    if isinstance(agv_id, bool) or not isinstance(agv_id, int | str):
        raise InstanceError(f"{where}.id", agv_id, "must be an integer or a string")
    route = item.get("route")
    if not isinstance(route, list) or not all(isinstance(zone, str) for zone in route):
        raise InstanceError(f"{where}.route", route, "must be a list of zone names")
    weight = item.get("weight", 1)
    if isinstance(weight, bool) or not isinstance(weight, int | float):
        raise InstanceError(f"{where}.weight", weight, "must be a number > 0")
    d_max = item.get("d_max")
    return Agv(
        id=agv_id,
        route=tuple(route),
        release=_integer(item.get("release"), f"{where}.release"),
        weight=weight,
        d_max=None if d_max is None else _integer(d_max, f"{where}.d_max", minimum=1),
    )


# ----- validation of a built instance ----------------------------------------------------
def _validate(instance: Instance) -> None:
    """Check the semantics; the field types are the constructor's caller's business but are
    checked too, so that instances built in Python are as safe as those read from JSON."""
    if not instance.name:
        raise InstanceError("name", instance.name, "must not be empty")
    # d_max divides the objective, so a window of 0 is refused rather than dividing by zero
    _check_int(instance.d_max, "d_max", 1)
    _check_int(instance.big_m, "big_m", 0)
    _check_int(instance.zone_time, "zone_time", 1)
    _validate_lanes(instance.lanes)
    _validate_agvs(instance)


def _check_int(value: Any, where: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InstanceError(where, value, f"must be an integer >= {minimum}")
    if value > MAX_TIME:
        raise InstanceError(where, value, f"must be at most {MAX_TIME} (agv-rl's limit on times)")


def _validate_lanes(lanes: Sequence[Lane]) -> None:
    seen: set[frozenset[str]] = set()
    for i, lane in enumerate(lanes):
        where = f"lanes[{i}]"
        if lane.from_zone == lane.to_zone:
            raise InstanceError(f"{where}.to", lane.to_zone, "a lane must join two different zones")
        _check_int(lane.length, f"{where}.length", 0)
        _check_int(lane.headway, f"{where}.headway", 0)
        key = frozenset((lane.from_zone, lane.to_zone))
        if key in seen:
            raise InstanceError(
                where, f"{lane.from_zone}-{lane.to_zone}", "duplicate lane between these zones"
            )
        seen.add(key)


def _validate_agvs(instance: Instance) -> None:
    if not instance.agvs:
        raise InstanceError("agvs", [], "must list at least one AGV")
    zones = set(instance.zones)
    ids: set[AgvId] = set()
    for i, agv in enumerate(instance.agvs):
        where = f"agvs[{i}]"
        if agv.id in ids:
            raise InstanceError(f"{where}.id", agv.id, "duplicate AGV id")
        ids.add(agv.id)
        if not agv.route:
            raise InstanceError(f"{where}.route", [], "must not be empty")
        for k, zone in enumerate(agv.route):
            if zone not in zones:
                raise InstanceError(f"{where}.route[{k}]", zone, "unknown zone")
        if len(set(agv.route)) != len(agv.route):
            raise InstanceError(f"{where}.route", list(agv.route), "visits a zone twice")
        for k, (from_zone, to_zone) in enumerate(agv.legs):
            if not instance.has_lane(from_zone, to_zone):
                raise InstanceError(f"{where}.route[{k + 1}]", to_zone, f"no lane joins '{from_zone}' to it")
        _check_int(agv.release, f"{where}.release", 0)
        if not (isinstance(agv.weight, int | float) and math.isfinite(agv.weight)) or (agv.weight <= 0):
            raise InstanceError(f"{where}.weight", agv.weight, "must be a number > 0")
        if agv.weight > MAX_WEIGHT:
            raise InstanceError(f"{where}.weight", agv.weight, f"must be at most {MAX_WEIGHT}")
        if agv.d_max is not None:
            _check_int(agv.d_max, f"{where}.d_max", 1)
    _check_ranges(instance)


def latest_leave(instance: Instance, agv: Agv) -> int:
    """The latest time ``agv`` may leave its last zone: its earliest leave plus its window."""
    return instance.leave_bounds(agv, agv.route[-1])[1]


def _check_ranges(instance: Instance) -> None:
    """Horizons and the scaled objective within the limits of the module text (why: CP-SAT
    computes in int64 and refuses, or overflows on, anything beyond)."""
    horizons = []
    for i, agv in enumerate(instance.agvs):
        horizon = latest_leave(instance, agv)
        if horizon > MAX_HORIZON:
            raise InstanceError(
                f"agvs[{i}].release",
                agv.release,
                f"its latest leave time {horizon} (release + travel + window) exceeds {MAX_HORIZON}",
            )
        horizons.append(horizon)
    exact = [Fraction(str(agv.weight)) / instance.window(agv) for agv in instance.agvs]
    scale = math.lcm(*(value.denominator for value in exact))
    if scale > OBJECTIVE_SCALE_LIMIT:
        return  # CP-SAT refuses such weights by name itself; other solvers use floats
    terms = [int(value * scale) * horizon for value, horizon in zip(exact, horizons, strict=True)]
    if sum(terms) > MAX_SCALED_OBJECTIVE:
        i = max(range(len(terms)), key=terms.__getitem__)
        raise InstanceError(
            f"agvs[{i}].weight",
            instance.agvs[i].weight,
            f"weights x times too large: the objective at the latest times, over a common "
            f"denominator of {scale}, exceeds {MAX_SCALED_OBJECTIVE}",
        )
