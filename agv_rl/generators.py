"""Seeded instance generators: the paper's line with N AGVs, and random factory layouts.

Generators only make data; the dynamics live in :mod:`agv_rl.dispatch`. The same family,
number of AGVs and seed always give the same instance.

* ``line``: the paper's seven zones ``s0 .. s6`` with its lanes (lengths, headways, the single
  track ``s5-s6``), read from the bundled ``paper-21agv``. Each AGV takes the route of an AGV
  drawn from the bundled paper instances (so route shapes and directions come in the paper's
  proportions), a release drawn uniformly from ``0 .. ceil(N / 2)`` (21 AGVs in 0..10 as in
  ``paper-21agv``) and weight 1, as in every paper case.
* ``factory``: zones on a grid, joined by a random spanning tree plus some extra grid edges;
  each lane is a pair of one-way lanes or, with probability ``single_track_share``, one
  single track. Some zones are ports; every AGV drives the quickest path (lane lengths plus
  zone times, computed here with Dijkstra) between two distinct ports, released uniformly in
  ``0 .. N`` with a weight of 1, 2 or 3.

Feasibility. An instance is only useful if some timetable keeps every window. Each generated
instance is dispatched first come, first served (:mod:`agv_rl.dispatch`, which never
conflicts and never deadlocks); if that timetable leaves a window, ``d_max`` is enlarged to
the smallest multiple of 10 it keeps (never below the base ``d_max``, 40 as in the paper;
the rounding leaves the other rules a little room too). The FCFS
orders do not depend on ``d_max``, so the enlarged instance is feasible by construction; the
generator still validates that timetable before returning. ``big_m`` is set large enough for
the paper formulation to lose no schedule (latest upper bound minus earliest lower bound plus
the largest headway and the zone time).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.dispatch import DispatchProcess
from agv_rl.errors import InputError
from agv_rl.instance import Agv, AgvId, Instance, Lane
from agv_rl.timetable import earliest_timetable

FAMILIES = ("line", "factory")
BASE_D_MAX = 40  # the paper's window for every case of 6 AGVs or more
D_MAX_STEP = 10  # an enlarged window is rounded up to a multiple of this, like the paper's 10 and 40
ZONE_TIME = 2  # the paper's tau_zone

InstanceGenerator = Callable[[int], Instance]  # seed -> instance, as the environment takes


@dataclass(frozen=True)
class FactoryLayout:
    """Shape parameters of the factory family."""

    rows: int = 4
    columns: int = 4
    extra_edge_share: float = 0.3  # grid edges added beyond the spanning tree
    single_track_share: float = 0.25
    port_share: float = 0.4  # share of zones that are ports
    lengths: tuple[int, int] = (2, 8)  # lane length range, inclusive
    headways: tuple[int, int] = (1, 2)  # headway range, inclusive
    weights: tuple[float, ...] = (1, 2, 3)


def generate(family: str, agvs: int, seed: int, **options: object) -> Instance:
    """A feasible instance of ``family`` with ``agvs`` AGVs; see the module docstring."""
    if family not in FAMILIES:
        raise InputError("family", family, f"must be one of {', '.join(FAMILIES)}")
    if isinstance(agvs, bool) or not isinstance(agvs, int) or agvs < 1:
        raise InputError("agvs", agvs, "must be a whole number >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError("seed", seed, "must be a whole number >= 0")
    build = line_instance if family == "line" else factory_instance
    return build(agvs, seed, **options)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Generator:
    """``generate`` with family and size fixed: a callable from seed to instance.

    This is what the environment takes as ``instance`` for a fresh instance every episode.
    ``agvs`` may be a range ``(low, high)``, inclusive, drawn per seed.
    """

    family: str
    agvs: int | tuple[int, int]

    def __call__(self, seed: int) -> Instance:
        return generate(self.family, self._size(seed), seed)

    def _size(self, seed: int) -> int:
        if isinstance(self.agvs, int):
            return self.agvs
        low, high = self.agvs
        return int(np.random.default_rng([seed, 1]).integers(low, high + 1))


# ----- the paper's line ------------------------------------------------------------------------
def line_instance(agvs: int, seed: int, release_span: int | None = None) -> Instance:
    rng = np.random.default_rng(seed)
    paper = load_instance("paper-21agv")
    routes = _paper_routes()
    span = math.ceil(agvs / 2) if release_span is None else release_span
    fleet = tuple(
        Agv(
            id=index,
            route=routes[int(rng.integers(len(routes)))],
            release=int(rng.integers(span + 1)),
            weight=1,
        )
        for index in range(agvs)
    )
    draft = Instance(
        name=f"line-{agvs}agv-seed{seed}",
        description=f"the paper's 7-zone line with {agvs} AGVs drawn like its cases (seed {seed})",
        source="agv_rl.generators.line_instance",
        d_max=BASE_D_MAX,
        zone_time=paper.zone_time,
        lanes=paper.lanes,
        agvs=fleet,
    )
    return feasible(draft)


def _paper_routes() -> list[tuple[str, ...]]:
    """Every AGV route of the bundled paper instances (repeats kept: they are the weights)."""
    return [agv.route for name in bundled_names() for agv in load_instance(name).agvs]


# ----- random factories ------------------------------------------------------------------------
def factory_instance(agvs: int, seed: int, layout: FactoryLayout | None = None) -> Instance:
    layout = layout or FactoryLayout()
    rng = np.random.default_rng(seed)
    zones = [f"z{k}" for k in range(layout.rows * layout.columns)]
    lanes = _factory_lanes(rng, layout, zones)
    ports = _ports(rng, layout, zones)
    neighbours = _neighbours(lanes)
    fleet = []
    for index in range(agvs):
        origin, destination = (ports[int(k)] for k in rng.choice(len(ports), size=2, replace=False))
        fleet.append(
            Agv(
                id=index,
                route=quickest_path(neighbours, origin, destination),
                release=int(rng.integers(agvs + 1)),
                weight=layout.weights[int(rng.integers(len(layout.weights)))],
            )
        )
    draft = Instance(
        name=f"factory-{agvs}agv-seed{seed}",
        description=(
            f"random {layout.rows}x{layout.columns} factory layout with {len(ports)} ports and "
            f"{agvs} AGVs on quickest paths (seed {seed})"
        ),
        source="agv_rl.generators.factory_instance",
        d_max=BASE_D_MAX,
        zone_time=ZONE_TIME,
        lanes=tuple(lanes),
        agvs=tuple(fleet),
    )
    return feasible(draft)


def _factory_lanes(rng: np.random.Generator, layout: FactoryLayout, zones: Sequence[str]) -> list[Lane]:
    """A random spanning tree of the grid plus a share of its other edges, as lanes."""
    edges = _grid_edges(layout.rows, layout.columns)
    order = [edges[int(k)] for k in rng.permutation(len(edges))]
    parent = list(range(len(zones)))

    def root(node: int) -> int:
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    chosen = []
    for a, b in order:  # Kruskal on random order: a uniform-ish random spanning tree
        if root(a) != root(b):
            parent[root(a)] = root(b)
            chosen.append((a, b))
        elif rng.random() < layout.extra_edge_share:
            chosen.append((a, b))
    low_length, high_length = layout.lengths
    low_headway, high_headway = layout.headways
    return [
        Lane(
            from_zone=zones[a],
            to_zone=zones[b],
            length=int(rng.integers(low_length, high_length + 1)),
            headway=int(rng.integers(low_headway, high_headway + 1)),
            single_track=bool(rng.random() < layout.single_track_share),
        )
        for a, b in sorted(chosen)
    ]


def _grid_edges(rows: int, columns: int) -> list[tuple[int, int]]:
    edges = []
    for r in range(rows):
        for c in range(columns):
            node = r * columns + c
            if c + 1 < columns:
                edges.append((node, node + 1))
            if r + 1 < rows:
                edges.append((node, node + columns))
    return edges


def _ports(rng: np.random.Generator, layout: FactoryLayout, zones: Sequence[str]) -> list[str]:
    count = max(2, round(layout.port_share * len(zones)))
    picked = rng.choice(len(zones), size=count, replace=False)
    return [zones[int(k)] for k in sorted(picked)]


def _neighbours(lanes: Sequence[Lane]) -> dict[str, list[tuple[str, int]]]:
    """Each zone's neighbours and the time to reach them (zone time plus lane length)."""
    found: dict[str, list[tuple[str, int]]] = {}
    for lane in lanes:
        cost = ZONE_TIME + lane.length
        found.setdefault(lane.from_zone, []).append((lane.to_zone, cost))
        found.setdefault(lane.to_zone, []).append((lane.from_zone, cost))
    return found


def quickest_path(
    neighbours: dict[str, list[tuple[str, int]]], origin: str, destination: str
) -> tuple[str, ...]:
    """Dijkstra's shortest path; ties go to the lexicographically smaller zone sequence."""
    queue: list[tuple[int, tuple[str, ...]]] = [(0, (origin,))]
    settled: set[str] = set()
    while queue:
        cost, path = heapq.heappop(queue)
        zone = path[-1]
        if zone == destination:
            return path
        if zone in settled:
            continue
        settled.add(zone)
        for neighbour, step in neighbours.get(zone, ()):
            if neighbour not in settled:
                heapq.heappush(queue, (cost + step, (*path, neighbour)))
    raise InputError("route", f"{origin}->{destination}", "no path joins these zones")


# ----- feasibility -----------------------------------------------------------------------------
def feasible(draft: Instance, base_d_max: int = BASE_D_MAX) -> Instance:
    """``draft`` with ``d_max`` enlarged (if needed) so that its FCFS timetable keeps every window."""
    process = DispatchProcess(draft)
    while not process.done:
        process.dispatch(0)  # candidates come sorted by arrival: first come, first served
    schedule = process.schedule()
    lows = draft.earliest_enter
    lateness = max(
        max(schedule.enter[key] - lows[key], schedule.leave[key] - lows[key] - draft.zone_time)
        for key in schedule.enter
    )
    d_max = max(base_d_max, _round_up(lateness, D_MAX_STEP))
    instance = replace(draft, d_max=d_max, big_m=_safe_big_m(draft, d_max))
    _check_feasible(instance, process.zone_orders())
    return instance


def _round_up(value: int, step: int) -> int:
    return -(-value // step) * step


def _safe_big_m(instance: Instance, d_max: int) -> int:
    lows = instance.earliest_enter.values()
    latest = max(lows) + instance.zone_time + d_max
    headway = max((lane.headway for lane in instance.lanes), default=0)
    return latest - min(lows) + headway + instance.zone_time


def _check_feasible(instance: Instance, zone_orders: Mapping[str, Sequence[AgvId]]) -> None:
    problems = earliest_timetable(instance, zone_orders).violations()
    if problems:  # cannot happen: the FCFS times do not depend on d_max
        raise RuntimeError(f"generated instance {instance.name} is infeasible: {problems[0]}")
