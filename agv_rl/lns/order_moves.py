"""Order moves: local search on the zone orders themselves, each move costed by the earliest timetable.

Why. At 200 AGVs on the factory layout, two hub zones are each passed by about 160 AGVs, and
most of the order pairs that separate a 30-s LNS answer from the 300-s one are at those hubs
(issue 11). A CP-SAT sub-model re-sequences a band of a few dozen AGVs at a time; a move here
costs one earliest timetable (a longest-path pass, about 0.1 ms compiled at 200 AGVs), so
thousands of small re-sequencings are tried per second, at every zone.

A move takes one AGV at a zone and puts it some places earlier there (or one AGV some places
later): up to a power of two, itself drawn uniformly up to ``reach``, so that short moves are
tried most and long ones still often (a hub's best order can differ from a start's by dozens of
places). Where the two AGVs whose relative order changed travel the same lane
into or out of that zone, their order on that lane's other zone must change too (no
overtaking), so the move carries over along shared lanes until none is left. The earliest
timetable of the new orders (:mod:`agv_rl.timetable`) is then the best timetable for them; the
move is kept when that timetable exists, keeps every window, and is better. Head-on single
tracks and waiting cycles are left to that timetable to refuse.

What leaves here is checked: the final orders' earliest timetable is built by the reference path
of :func:`agv_rl.timetable.earliest_timetable` and must pass our validator; otherwise the start is
returned unchanged. Randomness is drawn up front from a seeded generator, so the same start and
seed give the same answer, compiled or not (``tests/test_order_moves.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agv_rl.errors import InputError, OrdersInfeasible
from agv_rl.instance import AgvId, Instance
from agv_rl.jit import compiled
from agv_rl.schedule import Schedule
from agv_rl.timetable import earliest_timetable
from agv_rl.timetable_jit import FEASIBLE, VisitTables, _earliest, kernel, tables_of

MAX_CARRIED = 256  # pairs a move may carry over along shared lanes before it is given up


@dataclass(frozen=True)
class MovesOutcome:
    """What a run of order moves did: the better timetable (or the start), and its counts."""

    schedule: Schedule
    trials: int  # moves tried
    kept: int  # moves kept (each one improved the objective)


def improve_orders(
    instance: Instance,
    start: Schedule,
    *,
    trials: int = 2000,
    reach: int = 128,
    patience: int | None = None,
    seed: int = 0,
) -> MovesOutcome:
    """Up to ``trials`` order moves from ``start``'s zone orders, keeping each that improves the
    objective; stops early after ``patience`` tried moves in a row kept none (None: never).

    The answer is never worse than ``start`` and always passes our validator."""
    for name, value, least in (("trials", trials, 0), ("reach", reach, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(name, value, f"must be a whole number >= {least}")
    if patience is not None and (isinstance(patience, bool) or not isinstance(patience, int) or patience < 1):
        raise InputError("patience", patience, "must be a whole number >= 1, or None")
    tables = tables_of(instance)
    offsets, visits = tables.ordered_visits(start.zone_orders)
    moves = MoveTables.of(instance, tables, offsets, visits)
    if trials == 0 or moves.movable.size == 0:
        return MovesOutcome(start, 0, 0)
    draws = np.random.default_rng(seed).integers(0, 2**31 - 1, size=(trials, 3), dtype=np.int64)
    found, kept, tried = _search(
        offsets,
        visits.copy(),
        moves.arguments(),
        draws,
        reach,
        patience or trials + 1,
        tables.kernel_arguments(),
    )
    better = better_than(instance, start, offsets, found) if kept else None
    if better is None:
        return MovesOutcome(start, int(tried), 0)
    return MovesOutcome(better, int(tried), int(kept))


@dataclass(frozen=True)
class MoveTables:
    """What a move needs of an instance beside the timetable's own tables (the kernels' arguments
    after the orders, in :meth:`arguments`' order)."""

    movable: np.ndarray  # every position in the orders with an AGV before it at its zone
    zone_of: np.ndarray  # each visit's zone
    previous: np.ndarray  # each visit's predecessor on its AGV's route, -1 at the first zone
    last: np.ndarray  # each AGV's last visit
    cost: np.ndarray  # each AGV's objective cost per time unit of its finish

    @classmethod
    def of(
        cls, instance: Instance, tables: VisitTables, offsets: np.ndarray, visits: np.ndarray
    ) -> MoveTables:
        return cls(
            _movable_positions(offsets),
            _zone_of(offsets, visits, len(tables.keys)),
            _previous_visits(tables),
            _last_visits(instance, tables),
            _costs(instance),
        )

    def arguments(self) -> tuple[np.ndarray, ...]:
        return (self.movable, self.zone_of, self.previous, self.last, self.cost)


def better_than(
    instance: Instance, start: Schedule, offsets: np.ndarray, found: np.ndarray
) -> Schedule | None:
    """The earliest timetable of the orders ``found`` by a kernel, by the reference path, if it
    keeps every window and is better than ``start``; else None."""
    try:
        better = earliest_timetable(instance, orders_of(instance, offsets, found), status=start.status)
    except OrdersInfeasible:  # the kernel and the reference disagree: a bug, but never shipped
        return None
    if better.violations() or better.objective >= start.objective:
        return None
    return better


def orders_of(instance: Instance, offsets: np.ndarray, visits: np.ndarray) -> dict[str, list[AgvId]]:
    """The zone orders a kernel's ``visits`` stand for (per zone, at ``offsets``)."""
    tables = tables_of(instance)
    return {
        zone: [tables.keys[v][0] for v in visits[offsets[z] : offsets[z + 1]]]
        for z, zone in enumerate(tables.zones)
        if offsets[z + 1] > offsets[z]
    }


def _movable_positions(offsets: np.ndarray) -> np.ndarray:
    """Every position in the orders that has an AGV before it at its zone."""
    return np.array(
        [k for z in range(len(offsets) - 1) for k in range(offsets[z] + 1, offsets[z + 1])], dtype=np.int64
    )


def _zone_of(offsets: np.ndarray, visits: np.ndarray, count: int) -> np.ndarray:
    zone_of = np.full(count, -1, dtype=np.int64)
    for z in range(len(offsets) - 1):
        zone_of[visits[offsets[z] : offsets[z + 1]]] = z
    return zone_of


def _previous_visits(tables: VisitTables) -> np.ndarray:
    """Each visit's predecessor on its AGV's route, -1 at the first zone."""
    previous = np.full(len(tables.keys), -1, dtype=np.int64)
    after = tables.next_visit
    previous[after[after >= 0]] = np.nonzero(after >= 0)[0]
    return previous


def _last_visits(instance: Instance, tables: VisitTables) -> np.ndarray:
    return np.array([tables.visit_of[(agv.id, agv.route[-1])] for agv in instance.agvs], dtype=np.int64)


def _costs(instance: Instance) -> np.ndarray:
    """Each AGV's objective cost per time unit of its finish (weight / window)."""
    return np.array([agv.weight / instance.window(agv) for agv in instance.agvs], dtype=np.float64)


@compiled
def _search(
    offsets,
    visits,
    moves,  # MoveTables.arguments()
    draws,
    reach,
    patience,
    static,  # VisitTables.kernel_arguments(): what _earliest takes after the orders
):  # type: ignore[no-untyped-def]
    position = np.empty(visits.shape[0], dtype=np.int64)
    for k in range(visits.shape[0]):
        position[visits[k]] = k
    status, times = _earliest(offsets, visits, *static, True)
    if status != FEASIBLE:
        return visits, 0, 0
    best = _objective(times, moves[3], moves[4])
    levels = _levels(reach)
    trial = visits.copy()
    trial_position = position.copy()
    kept = 0
    stalled = 0
    tried = 0
    for t in range(draws.shape[0]):
        tried += 1
        value = _move_value(
            trial, trial_position, visits, position, offsets, moves, static, draws[t], reach, levels
        )
        if value < best - 1e-9 * max(1.0, abs(best)):
            best = value
            visits[:] = trial
            position[:] = trial_position
            kept += 1
            stalled = 0
            continue
        stalled += 1
        if stalled >= patience:
            break
    return visits, kept, tried


@compiled
def _levels(reach):  # type: ignore[no-untyped-def]
    """How many powers of two (1, 2, 4, ...) a move's scale is drawn among, up to ``reach``."""
    levels = 1
    while 1 << levels <= reach:
        levels += 1
    return levels


@compiled
def _move_value(trial, trial_position, visits, position, offsets, moves, static, draw, reach, levels):  # type: ignore[no-untyped-def]
    """The objective of the earliest timetable after the move that ``draw`` (three random whole
    numbers) picks, left in ``trial`` (and its positions); infinity when the move cannot be
    carried over or that timetable does not exist."""
    movable, zone_of, previous, last, cost = moves
    k = movable[draw[0] % movable.shape[0]]
    zone = zone_of[visits[k]]
    # how far: uniform up to a power of two itself drawn uniformly (1, 2, 4, ... up to reach),
    # so short moves are tried most and long ones still often
    scale = min(reach, 1 << (draw[2] // 2 % levels))
    j = max(offsets[zone], k - 1 - draw[1] % scale)
    trial[:] = visits
    trial_position[:] = position
    # forward: the later AGV goes right before the earlier; else the earlier right after the later
    forward = draw[2] % 2 == 0
    if not _carried(
        trial, trial_position, visits[k], visits[j], forward, zone_of, previous, static[3], static[6]
    ):
        return np.inf
    status, times = _earliest(offsets, trial, *static, True)
    if status != FEASIBLE:
        return np.inf
    return _objective(times, last, cost)


@compiled
def _objective(times, last, cost):  # type: ignore[no-untyped-def]
    total = 0.0
    for i in range(last.shape[0]):
        total += cost[i] * times[2 * last[i] + 1]
    return total


@compiled
def _carried(visits, position, later, earlier, forward, zone_of, previous, next_visit, zone_out):  # type: ignore[no-untyped-def]
    """Put visit ``later`` before visit ``earlier`` at their zone (moving ``later`` forward, or
    ``earlier`` back), then the same along every lane the two share; False if that never ends."""
    ahead = np.empty(MAX_CARRIED, dtype=np.int64)  # pairs still to settle: ahead[i] before behind[i]
    behind = np.empty(MAX_CARRIED, dtype=np.int64)
    ahead[0], behind[0] = later, earlier
    pending = 1
    settled = 0
    while pending > 0:
        pending -= 1
        x, y = ahead[pending], behind[pending]
        px, py = position[x], position[y]
        if px < py:
            continue
        settled += 1
        if settled > MAX_CARRIED:
            return False
        if forward:  # x from px to py, the ones between one place back
            for p in range(px, py, -1):
                visits[p] = visits[p - 1]
                position[visits[p]] = p
            visits[py] = x
            position[x] = py
        else:  # y from py to px, the ones between one place forward
            for p in range(py, px):
                visits[p] = visits[p + 1]
                position[visits[p]] = p
            visits[px] = y
            position[y] = px
        if pending + 2 > MAX_CARRIED:
            return False
        if next_visit[x] >= 0 and next_visit[y] >= 0 and zone_out[x] == zone_out[y]:
            ahead[pending], behind[pending] = next_visit[x], next_visit[y]
            pending += 1
        if previous[x] >= 0 and previous[y] >= 0 and zone_of[previous[x]] == zone_of[previous[y]]:
            ahead[pending], behind[pending] = previous[x], previous[y]
            pending += 1
    return True


@dataclass(frozen=True)
class OrderMoves:
    """The search's arm of order moves (:func:`improve_orders` on the incumbent, in the pool
    beside the CP-SAT sub-models) instead of a sub-model. It frees no AGVs, since a move may
    touch any; what it changes is merged like a sub-solution when the incumbent moved on."""

    name: str = "moves"

    def available(self, context: object) -> bool:
        """Only with the compiled kernel: in plain Python a move costs a hundred times more."""
        return kernel() is not None

    def choose(self, context: object, size: int, rng: object) -> list[str]:
        return []
