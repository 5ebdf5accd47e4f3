"""How a policy guard's standing completion is kept, and rules' completions run compiled.

A :class:`Completion` is an outcome and the way to reach it from the state it was found in: the
actions to take at each decision, then first come, first served, or, for a completion the
compiled kernel of :mod:`agv_rl.rule_completion_jit` made, the passages it makes at each zone
(:class:`ZonePassages`), from which each decision's action is read off when the process gets
there: following a completion costs nothing, however it was found.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agv_rl.dispatch import DispatchPlan, DispatchProcess
from agv_rl.encoding import FEATURE_LIMIT
from agv_rl.errors import InputError
from agv_rl.policies.base import Policy
from agv_rl.policies.guard import FIRST_COME, Outcome

USE_COMPILED = True  # rules' completions run compiled where they can (the tests switch it off)


@dataclass(frozen=True)
class ZonePassages:
    """The passages a completion makes at each zone, in order, from a given state on."""

    zone_ids: Mapping[str, int]
    agvs: np.ndarray  # AGV indices, grouped by zone: zone z's are agvs[ptr[z]:ptr[z + 1]]
    ptr: np.ndarray
    start: np.ndarray  # per zone, the passages made there before the completion began

    @classmethod
    def of(cls, process: DispatchProcess, agvs: np.ndarray, zones: np.ndarray) -> ZonePassages:
        zone_ids = process.plan.first_come_tables.zone_ids
        order = np.argsort(zones, kind="stable")
        counts = np.bincount(zones, minlength=len(zone_ids))
        names = sorted(zone_ids, key=zone_ids.__getitem__)
        return cls(
            zone_ids,
            agvs[order],
            np.concatenate(([0], np.cumsum(counts))),
            np.array([len(process.orders[name]) for name in names], dtype=np.int64),
        )

    def action(self, process: DispatchProcess) -> int:
        """The action that lets the completion's next passage through the decision's zone."""
        decision = process.decision
        if decision is None:
            raise ValueError("the process is finished: there is nothing to choose")
        zone = self.zone_ids[decision.zone]
        agv = self.agvs[self.ptr[zone] + len(process.orders[decision.zone]) - self.start[zone]]
        for rank, candidate in enumerate(decision.candidates):
            if candidate.index == agv:
                return rank
        raise AssertionError(
            f"AGV {agv} is not a candidate at zone {decision.zone}: the process left the completion"
        )


@dataclass
class Completion:
    """How a state can be finished: its outcome and the actions that reach it, in order; once
    they run out, the passages of ``passages`` if given, else first come, first served (so an
    FCFS completion lists no actions at all)."""

    outcome: Outcome
    actions: deque[int]
    passages: ZonePassages | None = field(default=None)

    def next_action(self, process: DispatchProcess) -> int:
        if self.actions:
            return self.actions[0]
        if self.passages is not None:
            return self.passages.action(process)
        return FIRST_COME

    def advance(self) -> None:
        if self.actions:
            self.actions.popleft()


def compiles(policy: Policy, process: DispatchProcess) -> bool:
    """Whether :func:`compiled_rule_completion` can finish ``process`` with ``policy``: a rule
    whose column the kernel computes, numba there, and the instance large enough that loading
    the kernel pays (as for the first-come completion, :mod:`agv_rl.first_come`)."""
    from agv_rl import first_come
    from agv_rl.policies.rules import RulePolicy
    from agv_rl.rule_completion_jit import FEATURES, available

    return (
        USE_COMPILED
        and first_come.USE_COMPILED
        and isinstance(policy, RulePolicy)
        and policy.feature in FEATURES
        and available()
        and process.plan.total_passages >= first_come.COMPILED_FROM_PASSAGES
    )


def compiled_rule_completion(
    rule: Any, process: DispatchProcess, give_up_above: float = float("inf")
) -> Completion | None:
    """The rule's first-come-guarded completion of ``process`` (left untouched), as
    :func:`agv_rl.policies.policy_guard.finish_with_policy` finds it, through the compiled
    kernel; None once its window excess passes ``give_up_above``. Only where :func:`compiles`."""
    return compiled_rule_completions((rule,), process, give_up_above)[0]


def compiled_rule_completions(
    rules: Sequence[Any], process: DispatchProcess, give_up_above: float = float("inf")
) -> list[Completion | None]:
    """:func:`compiled_rule_completion` of each of ``rules`` (each one where :func:`compiles`),
    in order: one snapshot of the state for all, the kernels side by side on up to
    :data:`LOOK_AHEAD_THREADS` threads (the same completions as one after the other)."""
    from agv_rl.rule_completion_jit import FEATURES, finish_with_rules_compiled

    found = finish_with_rules_compiled(
        process.plan.first_come_tables.arrays,
        process.first_come_snapshot(),
        [(FEATURES.index(rule.feature), rule.per_cost, rule.highest_first) for rule in rules],
        _agv_columns(process.plan),
        give_up_above,
        _pool(len(rules)),
    )
    return [
        None
        if each is None
        else Completion(Outcome(each[0], each[1]), deque(), ZonePassages.of(process, each[2], each[3]))
        for each in found
    ]


def _threads() -> int:
    """``AGV_RL_THREADS`` if set, else the CPUs this process may run on."""
    given = os.environ.get("AGV_RL_THREADS", "").strip()
    if given:
        try:
            return max(1, int(given))
        except ValueError:
            raise InputError("AGV_RL_THREADS", given, "must be a whole number >= 1") from None
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# Threads for the compiled look-aheads of one state (several rules finishing it at once); 1 runs
# them one after the other; None: AGV_RL_THREADS if set, else the CPUs this process may run on.
LOOK_AHEAD_THREADS: int | None = None
_POOL: tuple[tuple[int, int], ThreadPoolExecutor] | None = None  # with its process and size


def _pool(jobs: int) -> ThreadPoolExecutor | None:
    """The look-ahead threads, or None where one thread would do. A forked child makes its own:
    it inherits the pool but not its threads."""
    global _POOL
    threads = LOOK_AHEAD_THREADS if LOOK_AHEAD_THREADS is not None else _threads()
    if jobs < 2 or threads < 2:
        return None
    key = (os.getpid(), threads)
    if _POOL is None or _POOL[0] != key:
        _POOL = (key, ThreadPoolExecutor(threads, thread_name_prefix="agv-rl-look-ahead"))
    return _POOL[1]


_COLUMNS: dict[int, tuple[DispatchPlan, tuple[Any, ...]]] = {}


def _agv_columns(plan: DispatchPlan) -> tuple[Any, ...]:
    """What the rules' columns read of each AGV, as arrays, kept for the last few plans."""
    kept = _COLUMNS.get(id(plan))
    if kept is not None and kept[0] is plan:
        return kept[1]
    columns = (
        np.array([agv.release for agv in plan.agvs], dtype=np.int64),
        np.array([agv.weight for agv in plan.agvs], dtype=np.float64),
        plan.time_scale,
        plan.max_weight,
        plan.max_cost,
        FEATURE_LIMIT,
    )
    if len(_COLUMNS) >= 8:
        _COLUMNS.clear()
    _COLUMNS[id(plan)] = (plan, columns)
    return columns
