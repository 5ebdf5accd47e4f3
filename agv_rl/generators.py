"""Seeded instance generators: the paper's line with N AGVs, random factory layouts, a loop with
spurs and a warehouse of aisles.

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
* ``loop``: a ring of zones joined by two-way lanes, with single-track spurs (one or two
  tracks) off some ring zones to stations at their ends. Every AGV drives the quickest path
  between two distinct stations (round the ring either way), released uniformly in ``0 .. N``
  with a weight of 1, 2 or 3. Single-track spurs make AGVs meet head-on at the stations, which
  neither the line nor the factory family does much; the family is kept out of training so
  that the benchmarks have a layout family the policy never saw.
* ``aisles``: a warehouse. Parallel aisles, each a single track through one or two pick zones,
  join a top and a bottom cross-aisle of two-way lanes. Every AGV drives the quickest path
  between two distinct stations (the pick zones and the four corners of the cross-aisles),
  released uniformly in ``0 .. N`` with a weight of 1, 2 or 3. AGVs meet head-on inside the
  aisles, as on the loop's spurs, but the aisles are also through-routes between the
  cross-aisles, which the spurs are not: a second layout with single tracks, for training on
  more than the two families above while the loop stays held out.

Windows (``window_slack``). By default one window ``d_max`` serves every AGV, sized so that
first come, first served (FCFS) just keeps it (below): such instances favour FCFS, since
almost any other choice breaks a window. With ``window_slack=s`` every AGV gets its own window
instead, ``max(ceil(s * route time), its lateness under FCFS, its lateness under a seeded
random dispatch)``, where the route time is the AGV's undisturbed time from release to leaving
its last zone. Both reference timetables keep every window by construction, so FCFS no longer
just fits: an AGV that random dispatch delays more than FCFS has room FCFS does not use, and
the slack gives every AGV room in proportion to its trip. Each window is then rounded up to
the next ``5 * 2**k`` or ``15 * 2**k`` (5, 10, 15, 20, 30, 40, 60, ...), so that CP-SAT's exact
objective keeps a small common denominator. (Windows from one random dispatch
alone were tried: then nothing but that dispatch and CP-SAT kept them on 60 AGVs, since the
guard completes first come, first served.) The objective divides each
AGV's completion by its own window (MODEL.md), so these instances also reward telling the AGVs
apart, which FCFS does not.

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
from functools import partial

import numpy as np

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.dispatch import DispatchProcess
from agv_rl.errors import InputError
from agv_rl.instance import Agv, AgvId, Instance, Lane
from agv_rl.timetable import earliest_timetable

FAMILIES = ("line", "factory", "loop", "aisles")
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


def generate(
    family: str, agvs: int, seed: int, *, window_slack: float | None = None, **options: object
) -> Instance:
    """A feasible instance of ``family`` with ``agvs`` AGVs; see the module docstring.

    ``window_slack`` (a number >= 0) gives every AGV its own window (module docstring);
    None keeps one window sized to FCFS."""
    if family not in FAMILIES:
        raise InputError("family", family, f"must be one of {', '.join(FAMILIES)}")
    if isinstance(agvs, bool) or not isinstance(agvs, int) or agvs < 1:
        raise InputError("agvs", agvs, "must be a whole number >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError("seed", seed, "must be a whole number >= 0")
    if window_slack is not None and (
        isinstance(window_slack, bool) or not isinstance(window_slack, int | float) or not window_slack >= 0
    ):
        raise InputError("window_slack", window_slack, "must be a number >= 0")
    build = {
        "line": line_instance,
        "factory": factory_instance,
        "loop": loop_instance,
        "aisles": aisles_instance,
    }[family]
    instance = build(agvs, seed, **options)  # type: ignore[operator]
    if window_slack is None:
        return instance
    return slack_windows(instance, float(window_slack), seed)


@dataclass(frozen=True)
class Generator:
    """``generate`` with family and size fixed: a callable from seed to instance.

    This is what the environment takes as ``instance`` for a fresh instance every episode.
    ``agvs`` may be a range ``(low, high)``, inclusive, drawn per seed.
    """

    family: str
    agvs: int | tuple[int, int]
    window_slack: float | None = None

    def __call__(self, seed: int) -> Instance:
        return generate(self.family, self._size(seed), seed, window_slack=self.window_slack)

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
    layout_text = f"random {layout.rows}x{layout.columns} factory layout with {len(ports)} ports"
    return _between_ends(rng, "factory", agvs, seed, lanes, ports, layout.weights, layout_text)


def _between_ends(
    rng: np.random.Generator,
    family: str,
    agvs: int,
    seed: int,
    lanes: Sequence[Lane],
    ends: Sequence[str],
    weights: Sequence[float],
    layout_text: str,
) -> Instance:
    """The feasible instance of ``family`` on ``lanes`` whose AGVs drive between ``ends``
    (:func:`_fleet_on_quickest_paths`, drawn by ``rng`` after the layout); ``layout_text``
    begins its description."""
    fleet = _fleet_on_quickest_paths(rng, agvs, ends, _neighbours(lanes), weights)
    draft = Instance(
        name=f"{family}-{agvs}agv-seed{seed}",
        description=f"{layout_text} and {agvs} AGVs on quickest paths (seed {seed})",
        source=f"agv_rl.generators.{family}_instance",
        d_max=BASE_D_MAX,
        zone_time=ZONE_TIME,
        lanes=tuple(lanes),
        agvs=tuple(fleet),
    )
    return feasible(draft)


def _draw(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    """A whole number in ``bounds``, both ends included."""
    return int(rng.integers(bounds[0], bounds[1] + 1))


def _fleet_on_quickest_paths(
    rng: np.random.Generator,
    agvs: int,
    ends: Sequence[str],
    neighbours: Mapping[str, list[tuple[str, int]]],
    weights: Sequence[float],
) -> list[Agv]:
    """``agvs`` AGVs, each between two distinct ``ends`` on a quickest path, released in
    ``[0, agvs]`` with a weight drawn from ``weights`` (the draws in this order, per AGV)."""
    fleet = []
    for index in range(agvs):
        origin, destination = (ends[int(k)] for k in rng.choice(len(ends), size=2, replace=False))
        fleet.append(
            Agv(
                id=index,
                route=quickest_path(neighbours, origin, destination),
                release=int(rng.integers(agvs + 1)),
                weight=weights[int(rng.integers(len(weights)))],
            )
        )
    return fleet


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
    return [
        Lane(
            from_zone=zones[a],
            to_zone=zones[b],
            length=_draw(rng, layout.lengths),
            headway=_draw(rng, layout.headways),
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


# ----- a loop with single-track spurs ----------------------------------------------------------
@dataclass(frozen=True)
class LoopLayout:
    """Shape parameters of the loop family."""

    ring: int = 8  # zones on the ring
    spur_share: float = 0.75  # share of ring zones with a spur (at least two spurs)
    spur_tracks: tuple[int, int] = (1, 2)  # single tracks per spur, inclusive range
    ring_lengths: tuple[int, int] = (2, 6)
    spur_lengths: tuple[int, int] = (1, 4)
    headways: tuple[int, int] = (1, 2)
    weights: tuple[float, ...] = (1, 2, 3)


def loop_instance(agvs: int, seed: int, layout: LoopLayout | None = None) -> Instance:
    layout = layout or LoopLayout()
    rng = np.random.default_rng(seed)
    lanes, stations = _loop_lanes(rng, layout)
    layout_text = f"a ring of {layout.ring} zones with {len(stations)} single-track spurs to stations"
    return _between_ends(rng, "loop", agvs, seed, lanes, stations, layout.weights, layout_text)


def _loop_lanes(rng: np.random.Generator, layout: LoopLayout) -> tuple[list[Lane], list[str]]:
    """The ring's two-way lanes and each spur's single tracks; the stations at the spur ends."""
    draw = partial(_draw, rng)
    ring = [f"r{k}" for k in range(layout.ring)]
    lanes = [
        Lane(ring[k], ring[(k + 1) % layout.ring], draw(layout.ring_lengths), draw(layout.headways), False)
        for k in range(layout.ring)
    ]
    spurs = max(2, round(layout.spur_share * layout.ring))
    stations = []
    for k in sorted(int(i) for i in rng.choice(layout.ring, size=min(spurs, layout.ring), replace=False)):
        previous = ring[k]
        for depth in range(draw(layout.spur_tracks)):
            zone = f"p{k}.{depth}"
            lanes.append(Lane(previous, zone, draw(layout.spur_lengths), draw(layout.headways), True))
            previous = zone
        stations.append(previous)
    return lanes, stations


# ----- a warehouse of single-track aisles ------------------------------------------------------
@dataclass(frozen=True)
class AislesLayout:
    """Shape parameters of the aisles family."""

    aisles: tuple[int, int] = (4, 6)  # parallel aisles, inclusive range
    picks: tuple[int, int] = (1, 2)  # pick zones inside each aisle, inclusive range
    cross_lengths: tuple[int, int] = (2, 4)  # between neighbouring aisle ends
    aisle_lengths: tuple[int, int] = (1, 3)  # the single tracks inside an aisle
    headways: tuple[int, int] = (1, 2)
    weights: tuple[float, ...] = (1, 2, 3)


def aisles_instance(agvs: int, seed: int, layout: AislesLayout | None = None) -> Instance:
    layout = layout or AislesLayout()
    rng = np.random.default_rng(seed)
    lanes, stations = _aisle_lanes(rng, layout)
    aisles = sum(1 for lane in lanes if lane.single_track and lane.from_zone.startswith("t"))
    layout_text = (
        f"a warehouse of {aisles} single-track aisles between two cross-aisles, {len(stations)} stations"
    )
    return _between_ends(rng, "aisles", agvs, seed, lanes, stations, layout.weights, layout_text)


def _aisle_lanes(rng: np.random.Generator, layout: AislesLayout) -> tuple[list[Lane], list[str]]:
    """The cross-aisles' two-way lanes (zones ``t0 ..`` on top, ``b0 ..`` below), each aisle's
    single tracks from ``tK`` through its pick zones ``aK.J`` to ``bK``; the stations."""
    draw = partial(_draw, rng)
    count = max(2, draw(layout.aisles))
    lanes = [
        Lane(f"{side}{k}", f"{side}{k + 1}", draw(layout.cross_lengths), draw(layout.headways), False)
        for side in ("t", "b")
        for k in range(count - 1)
    ]
    stations = ["t0", f"t{count - 1}", "b0", f"b{count - 1}"]
    for k in range(count):
        previous = f"t{k}"
        for depth in range(max(1, draw(layout.picks))):
            zone = f"a{k}.{depth}"
            lanes.append(Lane(previous, zone, draw(layout.aisle_lengths), draw(layout.headways), True))
            stations.append(zone)
            previous = zone
        lanes.append(Lane(previous, f"b{k}", draw(layout.aisle_lengths), draw(layout.headways), True))
    return lanes, stations


# ----- per-AGV windows -------------------------------------------------------------------------
def slack_windows(instance: Instance, slack: float, seed: int) -> Instance:
    """``instance`` with every AGV's own window set from ``slack`` (see the module docstring)."""
    lows = instance.earliest_enter
    first_come = _dispatch_lateness(instance, None)
    drawn = _dispatch_lateness(instance, np.random.default_rng([seed, 7]))
    fleet = []
    for agv in instance.agvs:
        route_time = lows[(agv.id, agv.route[-1])] + instance.zone_time - agv.release
        window = window_step(max(1, math.ceil(slack * route_time), first_come[agv.id], drawn[agv.id]))
        fleet.append(replace(agv, d_max=window))
    d_max = max(agv.d_max or 1 for agv in fleet)
    shaped = replace(
        instance,
        name=f"{instance.name}-slack{slack:g}",
        description=f"{instance.description}; own windows of slack {slack:g} or a random dispatch's lateness",
        d_max=d_max,
        agvs=tuple(fleet),
    )
    shaped = replace(shaped, big_m=_safe_big_m(shaped, d_max))
    return shaped


def tightened_windows(instance: Instance, margin: float) -> Instance:
    """``instance`` with every AGV's window cut by the share ``margin`` (0 <= margin < 1), but
    never below its lateness under first come, first served, so FCFS still keeps every window.
    For judging choices with room to spare (training/dagger.py's ``dagger_window_margin``), not
    for solving: the windows are not rounded to CP-SAT's steps."""
    if not 0 <= margin < 1:
        raise InputError("margin", margin, "must lie in [0, 1)")
    first_come = _dispatch_lateness(instance, None)
    fleet = tuple(
        replace(agv, d_max=max(1, first_come[agv.id], math.floor(instance.window(agv) * (1 - margin))))
        for agv in instance.agvs
    )
    return replace(instance, name=f"{instance.name}-tightened{margin:g}", agvs=fleet)


def window_step(window: int) -> int:
    """The smallest ``5 * 2**k`` or ``15 * 2**k`` at least ``window``.

    Windows divide the weights in the objective; on so coarse a scale the weights keep a small
    common denominator (a divisor of ``15 * 2**k``), which CP-SAT's exact integer objective needs
    (a window per AGV drawn freely would make it refuse the instance)."""
    power = 1
    while 5 * power < window:
        if 15 * power // 2 >= window and power > 1:
            return 15 * power // 2  # 15 * 2**(k-1) lies between 5 * 2**(k-1) and 5 * 2**k
        power *= 2
    return 5 * power


def _dispatch_lateness(instance: Instance, rng: np.random.Generator | None) -> dict[AgvId, int]:
    """Each AGV's largest lateness (enter or leave past its lower bound) when every decision
    lets the first come pass (``rng`` None) or a uniformly drawn candidate (never waits)."""
    process = DispatchProcess(instance)
    while not process.done:
        assert process.decision is not None
        count = len(process.decision.candidates)
        process.dispatch(0 if rng is None else int(rng.integers(count)))
    schedule = process.schedule()
    lows = instance.earliest_enter
    late: dict[AgvId, int] = {agv.id: 0 for agv in instance.agvs}
    for (agv, zone), enter in schedule.enter.items():
        low = lows[(agv, zone)]
        late[agv] = max(late[agv], enter - low, schedule.leave[(agv, zone)] - low - instance.zone_time)
    return late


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
