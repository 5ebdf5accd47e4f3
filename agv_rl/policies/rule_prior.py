"""A learned policy read together with Smith's rule: the network's choice, with a prior.

Why. On held-out generated instances Smith's rule (``rule:weighted_shortest``: the least time to
finish per unit of objective cost first) under the ranked guard beat the shipped network under
the same guard (README "Where learning helps"). The network still knows things the rule does
not (it beat the rule on the held-out loop family and on the paper instances), so instead of
one or the other, the policy's log-probabilities get the rule's preference added as a prior:

    log p(a) + strength * -log(key(a) / min over the legal candidates of key)

where ``key`` is what the rule minimises (time left / cost). The prior is 0 for the rule's own
choice and for waiting (the network alone weighs waiting), and scale-free: a candidate twice
the rule's best key is down-weighted by ``2 ** -strength`` whatever the units. ``strength`` 0 is
the network alone; a large one is the rule, with the network breaking its near-ties and
ranking its runner-ups (the ranked guard's material).

How it was chosen (``python benchmarks/rule_prior.py --instances 30 --strengths 0 1 2 4 8``):
on 30 generated tuning instances (seeds 30,000,000 on, 20 to 195 AGVs, line and factory,
``window_slack`` 1; none of the benchmarks' held-out instances), greedy under the ranked guard,
as a ratio to ``rule:weighted_shortest@rankguard``: 0.9971, 0.9949, 0.9933 and 0.9963 for 1, 2,
4 and 8 (the network alone 1.0054); 4 was better than the rule on 22 of 30 and worse on 6. The
held-out figures, losses included, are in the README ("Where learning helps").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.policies.base import PredictsMostProbable
from agv_rl.policies.ppo import masked_softmax
from agv_rl.policies.rules import weighted_shortest_keys

RULE_PRIOR_STRENGTH = 4.0


@dataclass(frozen=True)
class WithRulePrior(PredictsMostProbable):
    """A PPO policy (``probabilities``) with Smith's rule as a prior on its choices; every other
    attribute (``max_agvs``, ``metadata``, the learned guard) is the policy's own."""

    policy: Any  # agv_rl.policies.ppo.PpoPolicy
    strength: float = RULE_PRIOR_STRENGTH

    def __getattr__(self, name: str) -> Any:  # only called for what this class does not define
        if name == "policy":  # not set yet (a copy or unpickling under way): no recursion
            raise AttributeError(name)
        return getattr(self.policy, name)

    def probabilities(self, observation: Any, mask: np.ndarray, **options: Any) -> np.ndarray:
        """The policy's distribution (``options``: as its own ``probabilities`` takes them) times
        the rule's prior, renormalised over the actions the policy leaves legal."""
        found = self.policy.probabilities(observation, mask, **options)
        if self.strength == 0:
            return found
        legal = found > 0
        with np.errstate(divide="ignore"):
            logits = np.log(found) + self.strength * rule_prior(observation["candidates"], legal)
        return masked_softmax(logits, legal)


# the strength of rule:weighted_shortest_sampled (see SampledSmith), chosen on 8 tuning instances
# (seeds 30,000,000 on, 22 to 173 AGVs), best of 8 under the auto guard as a ratio to the rule's
# greedy rollout under it: 0.9960, 0.9949, 0.9972 and 0.9964 for 1, 2, 4 and 8, better on 5, 6,
# 6 and 7 of 8 (``python benchmarks/rule_prior.py --guard auto --sampled 8 --instances 8 --agvs
# 20 200 --strengths 1 2 4 8``)
SAMPLED_STRENGTH = 2.0


@dataclass(frozen=True)
class SampledSmith(PredictsMostProbable):
    """Smith's rule as a distribution, the search control of a sampled policy: each legal candidate
    with probability in proportion to ``(best legal key / its key) ** strength`` (the prior above
    without a network), never waiting while a candidate is legal.

    Why. A best-of-K proposal of ``ppo`` draws its rollouts from the network's distribution, and
    the controls it was measured against drew theirs uniformly (``rule:random``), a weak search.
    This draws from the rule's own preferences: its greedy rollout is Smith's rule's (the first of
    equal keys, as the rule takes; tests check the two rollouts are the same under the guards),
    its draws stay near the rule's choices. ``rule:weighted_shortest_sampled`` names it."""

    strength: float = SAMPLED_STRENGTH

    def probabilities(self, observation: Any, mask: np.ndarray, **options: Any) -> np.ndarray:
        legal = np.asarray(mask).astype(bool)
        candidates = np.asarray(observation["candidates"])
        found = int(np.count_nonzero(candidates[:, 0]))
        moving = legal.copy()
        moving[found:] = False  # the wait action and the padding rows
        if not moving.any():  # only waiting is legal
            return legal / legal.sum()
        return masked_softmax(self.strength * rule_prior(candidates, moving), moving)


def rule_prior_batch(candidates: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:func:`rule_prior` of a batch (``candidates`` (batch, rows, features), ``mask`` (batch,
    rows + 1)), Smith's keys read as the rule reads them: PPO's rollouts and updates sample from
    the network with the prior (``ppo.rule_prior``, ``CandidateScoringPolicy.extract_features``)."""
    logs = np.log(np.maximum(weighted_shortest_keys(candidates), np.finfo(np.float64).tiny))
    present = candidates[..., 0] != 0
    contested = present & (mask[..., : candidates.shape[-2]] > 0)
    best = logs.min(axis=-1, where=contested, initial=np.inf, keepdims=True)
    prior = np.where(present & np.isfinite(best), best - logs, 0.0)
    return np.concatenate([prior, np.zeros_like(prior[..., :1])], axis=-1)  # waiting: 0


def rule_prior(candidates: np.ndarray, legal: np.ndarray) -> np.ndarray:
    """Per action (the candidates', then WAIT's): ``-log(key / best legal key)``, 0 for the
    rule's choice and for waiting, negative for the rest (``legal``: the actions that count)."""
    prior = np.zeros(len(legal))
    found = int(np.count_nonzero(candidates[:, 0]))
    if found == 0:
        return prior
    # a key is positive: a weight is, and every AGV has time left at a zone it has yet to pass
    logs = np.log(np.maximum(weighted_shortest_keys(candidates[:found]), np.finfo(np.float64).tiny))
    contested = legal[:found]
    if contested.any():
        prior[:found] = logs.min(where=contested, initial=np.inf) - logs
    return prior
