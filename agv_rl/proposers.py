"""Proposers: a rule or a PPO bundle rolled out on an instance, as a warm-start Proposal.

``rule:NAME`` runs a dispatching rule; ``ppo`` the shipped PPO bundle and ``ppo:PATH`` another
one. A PPO proposal is the greedy rollout (``samples=1``) or the best of one greedy and
``samples - 1`` sampled rollouts (seeded). Each order pair carries a confidence: for a pair the
policy decided (the earlier AGV was chosen while the later one was a candidate too), the
probability the policy gave that choice; for a pair that no decision contested, 1.

A suffix chooses whether the rollout runs under the first-come guard
(:mod:`agv_rl.policies.guard`): ``@guard`` or ``@raw``. PPO proposals are guarded unless they
say ``@raw``, since that is how the shipped policy is meant to be used; rules are raw unless they
say ``@guard``, since a rule's name promises the classic rule (the baselines stay baselines).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from itertools import combinations
from typing import Any

import numpy as np

from agv_rl.errors import InputError
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.policies.base import Policy, Rollout, rollout
from agv_rl.policies.base import rollout_result as as_result
from agv_rl.policies.guard import split_guard_suffix
from agv_rl.policies.rules import make_policy
from agv_rl.result import Result
from agv_rl.warmstart import Proposal


@dataclass(frozen=True)
class ProposerSpec:
    """A parsed proposer name: the policy it names and whether it runs guarded."""

    source: str  # rule:NAME, ppo or ppo:PATH
    guard: bool

    @classmethod
    def parse(cls, spec: str) -> ProposerSpec:
        if not isinstance(spec, str):
            raise InputError("warm_start", spec, "must be a string such as ppo or rule:NAME")
        source, guard = split_guard_suffix(spec)
        if not _names_a_policy(source):
            raise InputError(
                "warm_start", spec, "must be rule:NAME, ppo or ppo:PATH, optionally with @guard or @raw"
            )
        if source.startswith("rule:"):
            try:  # an unknown rule is the warm start's fault here, not the solver's
                make_policy(source.removeprefix("rule:"))
            except InputError as error:
                raise InputError("warm_start", spec, error.problem) from None
        if guard is None:
            guard = not source.startswith("rule:")
        return cls(source, guard)


def is_proposer(text: str) -> bool:
    """Whether ``text`` names a proposer (its guard suffix, if any, removed)."""
    return _names_a_policy(split_guard_suffix(text)[0])


def _names_a_policy(source: str) -> bool:
    return source.startswith("rule:") or source == "ppo" or source.startswith("ppo:")


def best_rollout(
    policy: Policy, instance: Instance, *, max_agvs: int, samples: int, seed: int, guard: bool = False
) -> Rollout:
    """The greedy rollout, or the best of it and ``samples - 1`` seeded sampled ones."""
    limit = max_agvs or None
    rollouts = [rollout(policy, instance, max_agvs=limit, guard=guard)]
    rng = np.random.default_rng(seed)
    if hasattr(policy, "probabilities"):
        rollouts += [
            rollout(policy, instance, max_agvs=limit, rng=rng, guard=guard) for _ in range(samples - 1)
        ]
    return min(rollouts, key=lambda r: r.score)


def _confidence(
    orders: Mapping[str, list[AgvId]], chosen: Mapping[OrderPair, float]
) -> dict[OrderPair, float]:
    return {
        (first, second, zone): chosen.get((first, second, zone), 1.0)
        for zone, order in orders.items()
        for first, second in combinations(order, 2)
    }


@cache
def _ppo(path: str | None) -> Any:
    from agv_rl.policies.ppo import load_bundle

    return load_bundle(path)


def resolve(spec: str, *, seed: int = 0) -> tuple[Policy, int]:
    """The policy named by ``spec`` and the ``max_agvs`` its encoding needs (``seed`` seeds
    ``rule:random``, the one rule with randomness)."""
    source = ProposerSpec.parse(spec).source
    if source.startswith("rule:"):
        return make_policy(source.removeprefix("rule:"), seed=seed), 0
    path = source.removeprefix("ppo").removeprefix(":") or None
    policy = _ppo(path)
    return policy, policy.max_agvs


def propose(spec: str, instance: Instance, *, seed: int = 0, samples: int = 1) -> Proposal:
    """Roll the named proposer out on ``instance`` as a warm-start proposal."""
    if samples < 1:
        raise InputError("samples", samples, "must be at least 1")
    best, seconds = _timed_best_rollout(spec, instance, seed=seed, samples=samples)
    orders = best.schedule.zone_orders
    return Proposal(spec, orders, _confidence(orders, best.chosen), seconds)


def rollout_result(instance: Instance, spec: str, *, seed: int = 0, samples: int = 1) -> Result:
    """The proposer's own timetable as a Result: feasible, or infeasible with no timetable."""
    best, seconds = _timed_best_rollout(spec, instance, seed=seed, samples=samples)
    return as_result(best, spec, seconds)


def _timed_best_rollout(spec: str, instance: Instance, *, seed: int, samples: int) -> tuple[Rollout, float]:
    """The named proposer's best rollout, and the seconds it took (not counting loading a bundle,
    a one-off cost, not the proposal's)."""
    guard = ProposerSpec.parse(spec).guard
    policy, max_agvs = resolve(spec, seed=seed)
    start = time.perf_counter()
    best = best_rollout(policy, instance, max_agvs=max_agvs, samples=samples, seed=seed, guard=guard)
    return best, time.perf_counter() - start
