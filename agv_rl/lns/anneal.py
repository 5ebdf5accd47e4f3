"""Simulated annealing on the zone orders: order moves that may also make the timetable worse.

Why. Order moves that keep only improvements (:mod:`agv_rl.lns.order_moves`) stall in a local
optimum: at 200 AGVs on the factory layout, 100,000 moves from the policy's start end at 277.5
and 282.7 on seeds 2 and 3, while the best known are 262.0 and 266.9 (issue 11). Taking a worse
move now and then, less and less often, gets out of such optima: the same moves, a million of
them annealed over 37 s, ended at 259.3 on seed 2 (below the best known) and at 270.4 on seed 3.
Runs vary by about 5% with their seed (seed 2, 24 s each: 260.5 to 272.2 over four seeds), and
a longer run is not reliably better (271.7 after 120 s): which basin a run falls into matters
more than its length (measured in the fourteenth stop; README, "Annealing first").

A move is the one :mod:`agv_rl.lns.order_moves` draws, costed the same way (the earliest
timetable of the new orders). It is taken when that timetable exists, keeps every window, and is
no worse, or else with probability ``exp(-worse / temperature)``. The temperature falls
geometrically from the first of ``temperatures`` to the second over the run, each a share of the
start's mean cost per AGV (its objective over its AGVs), so one setting suits instances whose
objectives differ in scale. What comes back is the best timetable the run passed through,
rebuilt by the reference earliest timetable and checked by our validator (else the start).

A run is given either a number of moves (reproducible from its seed) or a number of seconds
(the temperature then follows the wall clock, as the LNS it runs in does).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.jit import compiled
from agv_rl.lns.order_moves import MoveTables, _levels, _move_value, better_than
from agv_rl.schedule import Schedule
from agv_rl.timetable_jit import tables_of

# shares of the mean cost per AGV; chosen on factory-200 seeds 2 and 3, 300,000 moves from the
# policy's start: (0.2, 0.002) 270.5 / 273.9, (0.07, 0.0007) 271.0 / 274.0, (0.02, 0.0002)
# 271.3 / 276.8, (0.7, 0.02) 277.7 / 279.5 (objectives at 1 million moves in the module docstring)
TEMPERATURES = (0.2, 0.002)
FIRST_CHUNK = 2000  # moves before the rate is known (seconds-driven runs)
CHUNK_MOVES = 50_000  # moves per chunk of a run given its number of moves
CHUNK_S = 0.05  # seconds of moves between two looks at the clock


@dataclass(frozen=True)
class AnnealOutcome:
    """What an annealing run did: the best timetable it passed through (or the start), and counts."""

    schedule: Schedule
    trials: int  # moves tried
    accepted: int  # moves taken, worse ones included
    improved: int  # times the best so far improved
    seconds: float


def anneal_orders(
    instance: Instance,
    start: Schedule,
    *,
    trials: int | None = None,
    seconds: float | None = None,
    temperatures: tuple[float, float] = TEMPERATURES,
    reach: int = 128,
    seed: int = 0,
    on_better: Callable[[float, np.ndarray], None] | None = None,
) -> AnnealOutcome:
    """Anneal ``start``'s zone orders for ``trials`` moves or for ``seconds`` (exactly one).

    The answer is never worse than ``start`` and always passes our validator. ``on_better``, if
    given, is called between chunks of moves (20 times a second) whenever the best so far
    improved, with its objective (by the compiled kernel) and a copy of its orders as visits,
    zone by zone at the offsets :meth:`agv_rl.timetable_jit.VisitTables.ordered_visits` gives
    for any orders of the instance: whoever runs the annealing in a thread may take that before
    the run ends, once checked (:func:`agv_rl.lns.order_moves.better_than`)."""
    began = time.perf_counter()
    _check(trials, seconds, temperatures, reach)
    tables = tables_of(instance)
    offsets, visits = tables.ordered_visits(start.zone_orders)
    moves = MoveTables.of(instance, tables, offsets, visits)
    if trials == 0 or moves.movable.size == 0 or start.objective <= 0:
        return AnnealOutcome(start, 0, 0, 0, time.perf_counter() - began)
    scale = start.objective / len(instance.agvs)
    hot, cold = temperatures[0] * scale, temperatures[1] * scale
    state = _State(visits.copy(), visits.copy(), start.objective, start.objective)
    rng = np.random.default_rng(seed)
    static = tables.kernel_arguments()
    done = accepted = improved = 0
    while (chunk := _next_chunk(trials, seconds, done, time.perf_counter() - began)) is not None:
        count, share_from, share_to = chunk
        draws = rng.integers(0, 2**31 - 1, size=(count, 3), dtype=np.int64)
        chances = rng.random(count)
        state.current, state.best, taken, better = _anneal(
            offsets,
            state.visits,
            state.best_visits,
            state.current,
            state.best,
            moves.arguments(),
            draws,
            chances,
            reach,
            hot * (cold / hot) ** share_from,
            hot * (cold / hot) ** share_to,
            static,
        )
        done += count
        accepted += taken
        improved += better
        if better and on_better is not None:
            on_better(state.best, state.best_visits.copy())
    found = better_than(instance, start, offsets, state.best_visits) if improved else None
    return AnnealOutcome(
        found or start, done, accepted, improved if found else 0, time.perf_counter() - began
    )


@dataclass
class _State:
    visits: np.ndarray  # the orders now
    best_visits: np.ndarray  # the best orders so far
    current: float
    best: float


def _check(trials: int | None, seconds: float | None, temperatures: tuple[float, float], reach: int) -> None:
    if (trials is None) == (seconds is None):
        raise InputError("trials", trials, "give either trials or seconds, not both or neither")
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 0):
        raise InputError("trials", trials, "must be a whole number >= 0")
    if seconds is not None and (
        isinstance(seconds, bool) or not isinstance(seconds, int | float) or not seconds > 0
    ):
        raise InputError("seconds", seconds, "must be a positive number of seconds")
    if isinstance(reach, bool) or not isinstance(reach, int) or reach < 1:
        raise InputError("reach", reach, "must be a whole number >= 1")
    checked_temperatures("temperatures", temperatures)


def checked_temperatures(name: str, value: object) -> tuple[float, float]:
    """``value`` as a first and a last temperature, if it is two positive shares, the first the
    larger; else an InputError naming ``name``."""
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(t, int | float) and not isinstance(t, bool) for t in value)
        or not 0 < value[1] <= value[0]
    ):
        raise InputError(name, value, "must be two positive shares, the first the larger")
    return float(value[0]), float(value[1])


def _next_chunk(
    trials: int | None, seconds: float | None, done: int, elapsed: float
) -> tuple[int, float, float] | None:
    """The next chunk of moves between two looks at the clock: how many, and the shares of the
    run at its start and end (the temperature's schedule); None when the run is over."""
    if trials is not None:
        if done >= trials:
            return None
        count = min(trials - done, CHUNK_MOVES)
        return count, done / trials, (done + count) / trials
    assert seconds is not None
    if elapsed >= seconds:
        return None
    if done == 0:  # the rate is not known yet: a short chunk at the first temperature
        return FIRST_CHUNK, 0.0, 0.0
    rate = done / elapsed
    count = max(1, int(rate * CHUNK_S))
    return count, elapsed / seconds, min(1.0, (elapsed + count / rate) / seconds)


@compiled
def _anneal(
    offsets,
    visits,
    best_visits,
    current,
    best,
    moves,  # MoveTables.arguments()
    draws,
    chances,
    reach,
    hot,
    cold,
    static,  # VisitTables.kernel_arguments()
):  # type: ignore[no-untyped-def]
    """One chunk of annealing from ``visits`` (the orders now, of objective ``current``), the
    temperature falling from ``hot`` to ``cold``; ``visits`` and ``best_visits`` are updated in
    place. Returns the objective now, the best, the moves taken and the times the best improved."""
    position = np.empty(visits.shape[0], dtype=np.int64)
    for k in range(visits.shape[0]):
        position[visits[k]] = k
    levels = _levels(reach)
    trial = visits.copy()
    trial_position = position.copy()
    count = draws.shape[0]
    taken = 0
    improved = 0
    for t in range(count):
        value = _move_value(
            trial, trial_position, visits, position, offsets, moves, static, draws[t], reach, levels
        )
        if value == np.inf:
            continue
        temperature = hot * (cold / hot) ** (t / count)
        if value <= current or chances[t] < math.exp((current - value) / temperature):
            current = value
            visits[:] = trial
            position[:] = trial_position
            taken += 1
            if current < best - 1e-9 * max(1.0, abs(best)):
                best = current
                best_visits[:] = visits
                improved += 1
    return current, best, taken, improved
