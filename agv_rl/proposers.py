"""Proposers: a rule or a PPO bundle rolled out on an instance, as a warm-start Proposal.

``rule:NAME`` runs a dispatching rule; ``ppo`` the shipped PPO bundle and ``ppo:PATH`` another
one. A PPO proposal is the greedy rollout (``samples=1``) or the best of one greedy and
``samples - 1`` sampled rollouts (seeded). Each order pair carries a confidence: for a pair the
policy decided (the earlier AGV was chosen while the later one was a candidate too), the
probability the policy gave that choice; for a pair that no decision contested, 1.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from functools import cache
from itertools import combinations
from typing import Any

import numpy as np

from agv_rl.errors import InputError
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.policies.base import Policy, Rollout, rollout
from agv_rl.policies.base import rollout_result as as_result
from agv_rl.policies.rules import make_policy
from agv_rl.result import Result
from agv_rl.warmstart import Proposal


def best_rollout(policy: Policy, instance: Instance, *, max_agvs: int, samples: int, seed: int) -> Rollout:
    """The greedy rollout, or the best of it and ``samples - 1`` seeded sampled ones."""
    rollouts = [rollout(policy, instance, max_agvs=max_agvs or None)]
    rng = np.random.default_rng(seed)
    if hasattr(policy, "probabilities"):
        rollouts += [
            rollout(policy, instance, max_agvs=max_agvs or None, rng=rng) for _ in range(samples - 1)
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


def resolve(spec: str) -> tuple[Policy, int]:
    """The policy named by ``spec`` and the ``max_agvs`` its encoding needs."""
    if spec.startswith("rule:"):
        return make_policy(spec.removeprefix("rule:")), 0
    if spec == "ppo" or spec.startswith("ppo:"):
        path = spec.removeprefix("ppo").removeprefix(":") or None
        policy = _ppo(path)
        return policy, policy.max_agvs
    raise InputError("warm_start", spec, "must be rule:NAME, ppo or ppo:PATH")


def propose(spec: str, instance: Instance, *, seed: int = 0, samples: int = 1) -> Proposal:
    """Roll the named proposer out on ``instance`` as a warm-start proposal."""
    if samples < 1:
        raise InputError("samples", samples, "must be at least 1")
    policy, max_agvs = resolve(spec)  # loading a bundle is a one-off cost, not the proposal's
    start = time.perf_counter()
    best = best_rollout(policy, instance, max_agvs=max_agvs, samples=samples, seed=seed)
    orders = best.schedule.zone_orders
    return Proposal(spec, orders, _confidence(orders, best.chosen), time.perf_counter() - start)


def rollout_result(instance: Instance, spec: str, *, seed: int = 0, samples: int = 1) -> Result:
    """The proposer's own timetable as a Result: feasible, or infeasible with no timetable."""
    policy, max_agvs = resolve(spec)
    start = time.perf_counter()
    best = best_rollout(policy, instance, max_agvs=max_agvs, samples=samples, seed=seed)
    return as_result(best, spec, time.perf_counter() - start)
