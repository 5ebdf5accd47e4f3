"""Neighbourhoods for large-neighbourhood search: which AGVs to free around an incumbent.

Each kind is a small class behind one protocol (:class:`Neighbourhood`), so a learned chooser
is one more of them. A kind picks ``size`` AGVs that are likely to gain from being re-ordered
*together*: AGVs that meet in time and space. Randomness comes from the ``rng`` handed in (the
search seeds it), so a run is reproducible up to the wall-clock limits.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.schedule import Schedule


@dataclass(frozen=True)
class Context:
    """What a neighbourhood may look at: the instance, the incumbent and the proposal's
    confidence in its order pairs (empty when the proposer gives none)."""

    instance: Instance
    incumbent: Schedule
    confidence: Mapping[OrderPair, float]

    @cached_property
    def span(self) -> dict[AgvId, tuple[int, int]]:
        """Each AGV's first enter and last leave in the incumbent."""
        s = self.incumbent
        return {a.id: (s.enter[(a.id, a.route[0])], s.leave[(a.id, a.route[-1])]) for a in self.instance.agvs}

    @cached_property
    def delay_cost(self) -> dict[AgvId, float]:
        """Each AGV's weighted delay: its finish past its undisturbed finish, times its cost."""
        inst = self.instance
        found = {}
        for agv in inst.agvs:
            low = inst.leave_bounds(agv, agv.route[-1])[0]
            found[agv.id] = agv.weight / inst.window(agv) * (self.span[agv.id][1] - low)
        return found


def nearest_in_time(context: Context, time: int, size: int, rng: random.Random) -> list[AgvId]:
    """The ``size`` AGVs whose incumbent span is nearest ``time`` (0 if it contains it)."""

    def distance(agv_id: AgvId) -> tuple[int, float]:
        start, end = context.span[agv_id]
        return (max(0, start - time, time - end), rng.random())

    return sorted(context.span, key=distance)[:size]


class Neighbourhood(Protocol):
    name: str

    def available(self, context: Context) -> bool:
        """Whether this kind can say anything here (e.g. confidences were given)."""
        ...

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        """About ``size`` AGVs to free."""
        ...


@dataclass(frozen=True)
class TimeSlice:
    """The AGVs on the move around one moment of the incumbent."""

    name: str = "time_slice"

    def available(self, context: Context) -> bool:
        return True

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        start, end = context.span[rng.choice(list(context.span))]
        return nearest_in_time(context, rng.randint(start, end), size, rng)


@dataclass(frozen=True)
class Zones:
    """The AGVs passing one zone, or two adjacent ones, around one of its visits."""

    name: str = "zones"

    def available(self, context: Context) -> bool:
        return True

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        inst, s = context.instance, context.incumbent
        busy = [zone for zone, ids in inst.agvs_at.items() if len(ids) > 1]
        zone = rng.choices(busy, weights=[len(inst.agvs_at[z]) for z in busy])[0]
        zones = [zone]
        neighbours = sorted(
            {
                lane.to_zone if lane.from_zone == zone else lane.from_zone
                for lane in inst.lanes
                if zone in (lane.from_zone, lane.to_zone)
            }
        )
        if neighbours and rng.random() < 0.5:
            zones.append(rng.choice(neighbours))
        pivot = s.enter[(rng.choice(inst.agvs_at[zone]), zone)]
        visits: dict[AgvId, int] = {}
        for z in zones:
            for agv_id in inst.agvs_at[z]:
                gap = abs(s.enter[(agv_id, z)] - pivot)
                visits[agv_id] = min(gap, visits.get(agv_id, gap))
        return sorted(visits, key=lambda a: (visits[a], rng.random()))[:size]


@dataclass(frozen=True)
class CostliestDelays:
    """One of the most delayed AGVs (by weighted delay) and the AGVs around it in time."""

    name: str = "delays"

    def available(self, context: Context) -> bool:
        return any(cost > 0 for cost in context.delay_cost.values())

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        ranked = sorted(context.delay_cost, key=lambda a: -context.delay_cost[a])
        top = ranked[: max(1, len(ranked) // 10)]
        seed = rng.choices(top, weights=[context.delay_cost[a] + 1e-9 for a in top])[0]
        start, end = context.span[seed]
        return [seed, *[a for a in nearest_in_time(context, (start + end) // 2, size, rng) if a != seed]][
            :size
        ]


@dataclass(frozen=True)
class UncertainPairs:
    """The AGVs of order pairs the proposer was least sure of, and those around them in time."""

    name: str = "uncertain"

    def available(self, context: Context) -> bool:
        return any(value < 1.0 for value in context.confidence.values())

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        doubtful = sorted((v, pair) for pair, v in context.confidence.items() if v < 1.0)[:50]
        _, (first, second, zone) = rng.choice(doubtful)
        pivot = context.incumbent.enter[(first, zone)]
        around = nearest_in_time(context, pivot, size, rng)
        return list(dict.fromkeys([first, second, *around]))[:size]


@dataclass(frozen=True)
class RandomAgvs:
    """Any AGVs at all: the control every other kind must beat."""

    name: str = "random"

    def available(self, context: Context) -> bool:
        return True

    def choose(self, context: Context, size: int, rng: random.Random) -> list[AgvId]:
        ids = list(context.span)
        return rng.sample(ids, min(size, len(ids)))


def default_neighbourhoods() -> tuple[Neighbourhood, ...]:
    return (TimeSlice(), Zones(), CostliestDelays(), UncertainPairs(), RandomAgvs())


KINDS = tuple(kind.name for kind in default_neighbourhoods())
