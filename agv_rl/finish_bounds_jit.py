"""The process's finish bounds refreshed over arrays by a compiled kernel, where numba is installed.

Why. A policy reads every AGV's finish bound at every decision, so the process refreshes them
after every passage (:meth:`agv_rl.dispatch.DispatchProcess._refresh_bounds`): the moved AGV's
and those of the AGVs still to pass the zone it left. At 450 AGVs that is about 150 short
recurrences a passage, 520,000 Python calls in one rollout of ``ppo`` on a line layout and as
much of its time as the network's forward passes (cProfile, line-450: 1.8 s of 8.4 s profiled).
Here the same recurrences run compiled, over array mirrors of what they read. cProfile
overstated it: unprofiled, a rollout at 450 AGVs is about 8% faster (``docs/proposal-speed.md``).

What it computes. Exactly :meth:`DispatchProcess._bound_finish` for the same AGVs after the same
passage: the same resumption at the zone that changed, the same early stop where the recurrence
meets its last arrivals, integer times throughout and ``float`` of the last leave, so every
bound is equal to the last bit (``tests/test_fast_paths.py`` compares both with the full
recurrence). A zone or lane not yet used holds :data:`agv_rl.first_come_jit.NONE_TIME`, far
below every time, as a missing dictionary entry does in the reference.

The process keeps the mirrors (:class:`BoundArrays`) only where they pay: numba installed, the
switch :data:`USE_COMPILED` on, and at least
:data:`agv_rl.dispatch.COMPILED_BOUNDS_FROM_AGVS` AGVs (below that the Python refresh touches a
handful of AGVs and costs less than a kernel call).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.jit import NUMBA as _NUMBA
from agv_rl.jit import compiled as _compiled

USE_COMPILED = True  # the tests switch it off to run the Python refresh on the same instances


@dataclass
class BoundArrays:
    """What the finish-bound recurrence reads and writes, as arrays (one process's; copied with it),
    with the plan's tables it reads them by."""

    tables: Any  # agv_rl.first_come_jit.ArrayTables of the plan: shared, never written
    zone_free: np.ndarray  # leave time of the last AGV through each zone
    lane_free: np.ndarray  # leave time of the last AGV onto each lane
    position: np.ndarray  # next route position of each AGV
    arrival: np.ndarray  # when each AGV can reach its next zone
    arrivals: np.ndarray  # (agvs, width): each position's arrival in the AGV's last recurrence
    known: np.ndarray  # bool per AGV: whether it has had a recurrence (its arrivals row is set)
    finish: np.ndarray  # float64 per AGV: the finish bound

    @classmethod
    def start(cls, tables: Any, releases: list[int], finish_low: list[float]) -> BoundArrays:
        """The mirrors of a process before its first passage (``tables``:
        :class:`agv_rl.first_come_jit.ArrayTables`)."""
        from agv_rl.first_come_jit import NONE_TIME

        agvs, width = tables.route.shape
        return cls(
            tables=tables,
            zone_free=np.full(len(tables.zone_lane_ptr) - 1, NONE_TIME, dtype=np.int64),
            lane_free=np.full(len(tables.queue_ptr) - 1, NONE_TIME, dtype=np.int64),
            position=np.zeros(agvs, dtype=np.int64),
            arrival=np.array(releases, dtype=np.int64),
            arrivals=np.zeros((agvs, width), dtype=np.int64),
            known=np.zeros(agvs, dtype=np.bool_),
            finish=np.array(finish_low, dtype=np.float64),
        )

    def copy(self) -> BoundArrays:
        return BoundArrays(self.tables, *(array.copy() for array in self.arrays()))

    def passed(self, moved: int, leave: int, others: Collection[int]) -> None:
        """Mirror the passage of AGV ``moved`` through its next zone, leaving at ``leave``, and
        refresh the bounds of ``moved`` and of ``others`` (the AGVs still to pass that zone), as
        :meth:`agv_rl.dispatch.DispatchProcess._refresh_bounds` does."""
        tables = self.tables
        _pass_and_refresh(
            tables.zone_time,
            tables.route,
            tables.route_len,
            tables.lane_out,
            tables.lane_in,
            tables.headway_out,
            *self.arrays(),
            moved,
            leave,
            np.fromiter(others, dtype=np.int64, count=len(others)),
        )

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The mirrors in the kernel's order."""
        return (
            self.zone_free,
            self.lane_free,
            self.position,
            self.arrival,
            self.arrivals,
            self.known,
            self.finish,
        )


def start_arrays(plan: Any) -> BoundArrays | None:
    """The mirrors for a new process of ``plan`` (:class:`agv_rl.dispatch.DispatchPlan`), or
    None where the Python refresh runs instead (see the module docstring)."""
    if _NUMBA is None or not USE_COMPILED:
        return None
    tables = plan.first_come_tables.arrays
    return BoundArrays.start(
        tables, [agv.release for agv in plan.agvs], [float(agv.finish_low) for agv in plan.agvs]
    )


@_compiled
def _bound(  # type: ignore[no-untyped-def]
    i, changed, zone_time, route, route_len, lane_out, lane_in, headway_out, zone_free, lane_free,
    position, arrival, arrivals, known, finish,
):  # fmt: skip
    """DispatchProcess._bound_finish of AGV ``i`` (``changed`` < 0: the AGV itself moved); the AGV
    has a next zone."""
    start = position[i]
    was_known = known[i]
    known[i] = True
    if was_known and changed > start:
        k, enter = changed, arrivals[i, changed]
    else:
        k, enter = start, arrival[i]
    first, last = k, route_len[i] - 1
    while True:
        if was_known and k > first and arrivals[i, k] == enter:
            return finish[i]
        arrivals[i, k] = enter
        zone = route[i, k]
        enter = max(enter, zone_free[zone])
        leave = enter + zone_time
        if k == last:
            return float(leave)
        leave = max(leave, lane_free[lane_out[i, k]] + headway_out[i, k])
        enter = leave + lane_in[i, k + 1]
        k += 1


@_compiled
def _pass_and_refresh(  # type: ignore[no-untyped-def]
    zone_time, route, route_len, lane_out, lane_in, headway_out,
    zone_free, lane_free, position, arrival, arrivals, known, finish,
    moved, leave, others,
):  # fmt: skip
    p = position[moved]
    zone = route[moved, p]
    zone_free[zone] = leave
    position[moved] = p + 1
    if p + 1 < route_len[moved]:
        lane_free[lane_out[moved, p]] = leave
        arrival[moved] = leave + lane_in[moved, p + 1]
        finish[moved] = _bound(
            moved, -1, zone_time, route, route_len, lane_out, lane_in, headway_out, zone_free,
            lane_free, position, arrival, arrivals, known, finish,
        )  # fmt: skip
    else:
        finish[moved] = float(leave)
    for j in range(len(others)):
        i = others[j]
        changed = 0
        while route[i, changed] != zone:  # the zone's first position on the route, as route.index
            changed += 1
        finish[i] = _bound(
            i, changed, zone_time, route, route_len, lane_out, lane_in, headway_out, zone_free,
            lane_free, position, arrival, arrivals, known, finish,
        )  # fmt: skip


def kernel() -> Any:
    """The compiled refresh, or None when numba is not installed or ``AGV_RL_NO_JIT`` is set."""
    return None if _NUMBA is None else _pass_and_refresh
