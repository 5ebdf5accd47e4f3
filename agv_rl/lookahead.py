"""First-come look-aheads that stop as soon as they rejoin a known completion.

The first-come guard finishes a copy of the process first come, first served (FCFS) for every
choice it vets: on 500 AGVs that is a few thousand passages per check and most of a guarded
rollout's time. Yet a choice usually disturbs the schedule only for a while: once the delays it
caused are absorbed, the copy is in exactly the state the *standing* completion (the FCFS
completion of the choices made so far) passes through after the same number of passages, and
FCFS, being deterministic, does from there exactly what the standing completion did.

:func:`trace_first_come` runs the FCFS completion and records it as a :class:`FirstComeTrace`.
Given the trace it is to follow, it advances a *shadow* of that trace in lockstep with the copy
and keeps the set of state entries where the two differ. The state that decides what FCFS does
next is, for every AGV, its next route position and arrival time; for every zone, when it is
free; for every lane, when it is free; and the zones kept waiting (everything else, such as
lane queues and track holders, follows from the positions and arrivals, because AGVs on a lane
arrive in the order they left, strictly later each). When that set is empty and nobody waits,
the rest is the followed trace's: the outcome is then assembled from the copy's past and the
trace's future (finish times and lateness per AGV), with the same floating-point sums the full
completion would take. ``tests/test_lookahead.py`` compares both on random choices.

This module reads the process's private state on purpose: it is the process's own look-ahead,
kept apart so that :mod:`agv_rl.dispatch` stays about dispatching.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from agv_rl.dispatch import DispatchProcess

_TOLERANCE = 1e-9  # as the first-come guard compares window excess

# One passage of a completion: AGV index, its route position after, its arrival after, the
# zone, the leave time (the zone's and the lane's new free time), the lane out (or None), how
# late the passage was in windows, and whether no zone was kept waiting afterwards.
Passage = tuple[int, int, int, str, int, Any, float, bool]


@dataclass
class FirstComeTrace:
    """An FCFS completion, passage by passage, and how it ended."""

    start: int  # passages dispatched when the completion began
    log_start: int  # length of the process log then
    steps: list[Passage]
    finish: list[int]  # every AGV's final leave time
    overrun: list[float]  # every AGV's final lateness, in windows
    window_excess: float
    objective: float
    verified: int = field(default=0)  # passages confirmed to be in a process's log (see follows)

    def follows(self, process: DispatchProcess) -> bool:
        """Whether ``process`` went this completion's way since it began (so the trace is its
        FCFS completion): its log since then names the same passages, and nothing waited."""
        log = process.log
        agvs = process.plan.agvs
        new = len(log) - self.log_start
        if new < self.verified or new > len(self.steps):
            return False
        for k in range(self.verified, new):
            step, passage = log[self.log_start + k], self.steps[k]
            if step.agv is None or step.agv != agvs[passage[0]].id or step.zone != passage[3]:
                return False
        self.verified = new
        return process.passed == self.start + new


def trace_first_come(
    twin: DispatchProcess,
    *,
    base: DispatchProcess | None = None,
    follow: FirstComeTrace | None = None,
    give_up_above: float = math.inf,
) -> FirstComeTrace | None:
    """Finish ``twin`` (a copy, used up) FCFS and trace it; None once its window excess passes
    ``give_up_above`` (excess only grows).

    With ``follow``, the FCFS completion of ``base`` (``follow.follows(base)``), of which
    ``twin`` is a copy a few choices further on, the completion stops as soon as ``twin``
    rejoins ``follow``; the result is the same as without it.
    """
    start, log_start = twin.passed, len(twin.log)
    shadow = _Shadow(twin, base, follow) if follow is not None and base is not None else None
    agvs = twin.plan.agvs
    steps: list[Passage] = []
    pending = twin.decision
    twin.decision = None
    twin._start_first_come_mode()  # exact for FCFS; refused (and not needed) while a zone waits
    while pending is not None or (found := twin._next_zone()) is not None:
        if pending is not None:
            candidate, pending = pending.candidates[0], None
        else:
            candidate = min(twin._ready_at[found[0]].values(), key=_arrival_order)
        index, zone, position = candidate.index, candidate.zone, candidate.position
        late = twin._pass(candidate, decided=False, logged=False)
        if late > 0.0 and twin.window_excess > give_up_above + _TOLERANCE:
            return None
        route = agvs[index].route
        leg = (zone, route[position + 1]) if position + 1 < len(route) else None
        steps.append(
            (index, position + 1, twin.arrival[index], zone, candidate.leave, leg, late, not twin._deferred)
        )
        if shadow is not None and shadow.step(steps[-1]):
            return shadow.joined(start, log_start, steps, give_up_above)
    return FirstComeTrace(
        start=start,
        log_start=log_start,
        steps=steps,
        finish=[leaves[-1] for leaves in twin.leave],
        overrun=list(twin._overrun),
        window_excess=twin.window_excess,
        objective=twin.objective(),
    )


def _arrival_order(candidate: Any) -> tuple[int, int]:
    return candidate.arrival, candidate.index


_MISSING = object()


class _Shadow:
    """``follow`` replayed in lockstep with ``twin``, and the state entries where they differ.

    Keys: an AGV index (its position and arrival), a zone name (its free time), a lane
    ``(from, to)`` (its free time). Values the shadow has not changed are ``base``'s.
    """

    def __init__(self, twin: DispatchProcess, base: DispatchProcess, follow: FirstComeTrace) -> None:
        self.twin, self.base, self.follow = twin, base, follow
        self.values: dict[Any, Any] = {}
        self.differ: set[Any] = set()
        self.next = base.passed - follow.start  # the trace's passage that takes the count on
        touched: set[Any] = set()
        index_of = {plan.id: plan.index for plan in base.plan.agvs}
        for step in twin.log[len(base.log) :]:  # the vetted choice and the passes it forced
            if step.agv is not None:
                index = index_of[step.agv]
                route = base.plan.agvs[index].route
                for position in range(len(route)):  # a route could pass a zone twice
                    if route[position] == step.zone:
                        touched.update(self._keys(index, step.zone, route, position))
        for _ in range(twin.passed - base.passed):
            touched.update(self._advance())
        self._compare(touched)

    @staticmethod
    def _keys(index: int, zone: str, route: tuple[str, ...], position: int) -> list[Any]:
        keys: list[Any] = [index, zone]
        if position + 1 < len(route):
            keys.append((zone, route[position + 1]))
        return keys

    def _advance(self) -> list[Any]:
        """Apply the followed trace's next passage to the shadow; the keys it changed."""
        index, position, arrival, zone, leave, leg, _, _ = self.follow.steps[self.next]
        self.next += 1
        self.values[index] = (position, arrival)
        self.values[zone] = leave
        if leg is None:
            return [index, zone]
        self.values[leg] = leave
        return [index, zone, leg]

    def _compare(self, keys: Any) -> None:
        twin, base, values = self.twin, self.base, self.values
        for key in keys:
            if isinstance(key, int):
                mine = (twin.position[key], twin.arrival[key])
                theirs = values.get(key, _MISSING)
                if theirs is _MISSING:
                    theirs = (base.position[key], base.arrival[key])
            else:
                source = twin._zone_free if isinstance(key, str) else twin._lane_free
                mine = source.get(key)
                theirs = values.get(key, _MISSING)
                if theirs is _MISSING:
                    theirs = (base._zone_free if isinstance(key, str) else base._lane_free).get(key)
            if mine == theirs:
                self.differ.discard(key)
            else:
                self.differ.add(key)

    def step(self, passage: Passage) -> bool:
        """Take both one passage on; whether the twin has rejoined the followed trace."""
        index, _, _, zone, _, leg, _, calm = passage
        keys = self._advance()
        keys.append(index)
        keys.append(zone)
        if leg is not None:
            keys.append(leg)
        self._compare(keys)
        return not self.differ and calm and self.follow.steps[self.next - 1][7]

    def joined(
        self, start: int, log_start: int, steps: list[Passage], give_up_above: float
    ) -> FirstComeTrace | None:
        """The twin's completion: its own passages so far, then the followed trace's."""
        twin, follow = self.twin, self.follow
        rest = follow.steps[self.next :]
        overrun = list(twin._overrun)
        for index, *_, late, _ in rest:
            if late > overrun[index]:
                overrun[index] = late
        excess = sum(overrun)
        if excess > give_up_above + _TOLERANCE:
            return None
        agvs = twin.plan.agvs
        finish = [
            twin.leave[plan.index][-1]
            if twin.position[plan.index] == len(plan.route)
            else follow.finish[plan.index]
            for plan in agvs
        ]
        return FirstComeTrace(
            start=start,
            log_start=log_start,
            steps=steps + rest,
            finish=finish,
            overrun=overrun,
            window_excess=excess,
            objective=sum(plan.cost * float(finish[plan.index]) for plan in agvs),
        )
