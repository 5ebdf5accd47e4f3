"""Dispatching rules: classic priority rules behind the same ``predict`` as learned policies.

Each rule ranks the candidates of a decision by one column of the observation's candidate
features (:data:`agv_rl.encoding.CANDIDATE_FEATURES`), or by a value computed from such columns
(``weighted_shortest``), and lets the best one pass; ties go to the candidate that arrived
first. Rules never wait.

=====================  ==========================================================
``fcfs``               first come, first served: earliest arrival at the zone
``earliest_release``   the AGV released first
``highest_weight``     the AGV with the largest weight
``least_slack``        the AGV closest to the end of its window
``shortest_remaining`` the AGV with the least undisturbed time left on its route
``weighted_shortest``  the least time to its finish (its wait to arrive, then its undisturbed
                       time left) per unit of objective cost, weight / window: Smith's rule,
                       weighted shortest processing time first
=====================  ==========================================================

``random`` (uniform among all legal actions, waiting included; ``seed`` option) is there for
tests and as a floor, not as a rule. ``lookahead`` lets each candidate pass in turn, finishes
first come, first served from there, and takes the best completion (the pilot method:
:mod:`agv_rl.policies.lookahead`); it ranks by look-ahead, not by a feature, so it is not in the
table above either. ``weighted_shortest_sampled`` is Smith's rule as a distribution: greedy, the
rule itself; sampled (``--samples K``), draws near its choices
(:class:`agv_rl.policies.rule_prior.SampledSmith`), the search control of a sampled policy.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from agv_rl.dispatch import Candidate, DispatchProcess
from agv_rl.encoding import CANDIDATE_FEATURES, FEATURE_LIMIT
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.policies.base import Policy, Progress, rollout, rollout_result
from agv_rl.policies.guard import GUARD_SUFFIXES, LOOK_AHEAD_GUARD, split_guard_suffix
from agv_rl.result import Result


@dataclass(frozen=True)
class RulePolicy:
    """Let the candidate with the lowest (or highest) value of one feature pass first."""

    name: str
    feature: str
    highest_first: bool = False
    # rank by the feature divided by the candidate's objective cost (weight / window): with
    # time_left, the weighted shortest processing time first (Smith's rule, optimal for
    # weighted completion on one machine), at each zone
    per_cost: bool = False

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        candidates = np.asarray(observation["candidates"])
        mask = np.asarray(observation["action_mask"] if action_masks is None else action_masks)
        column = self.keys(candidates)
        if self.highest_first:
            column = -column
        legal = mask[..., : column.shape[-1]].astype(bool)  # the wait action is never taken
        choice = np.argmin(np.where(legal, column, np.inf), axis=-1)  # first of equals
        return (int(choice) if choice.ndim == 0 else choice), state

    def keys(self, candidates: np.ndarray) -> np.ndarray:
        """The value this rule ranks by, per row of an observation's candidate table."""
        column = _observed(candidates, self.feature)
        return _per_cost(column, _observed(candidates, "cost")) if self.per_cost else column

    def choose(self, process: DispatchProcess) -> int:
        """The action :meth:`predict` takes on ``process``'s observation, read off the candidates
        alone (no observation is built: that is most of a rollout's time on large fleets).

        Each value is computed as :class:`agv_rl.encoding.Encoder` computes its column, clipped
        and rounded to float32 alike, so that ties fall the same way (tests compare the two).
        """
        decision = process.decision
        if decision is None:
            raise ValueError("the process is finished: there is nothing to choose")
        column = self._column(process)
        return int(np.argmin(-column if self.highest_first else column))  # first of equals

    def _column(self, process: DispatchProcess) -> np.ndarray:
        column = _encoded(process, self.feature)
        return _per_cost(column, _encoded(process, "cost")) if self.per_cost else column

    def rank(self, process: DispatchProcess, mask: np.ndarray | None = None) -> list[int]:
        """Every candidate, best first by this rule (first of equals first): :meth:`choose`'s
        choice, then the runner-ups the ranked guard tries (``@rankguard``)."""
        column = self._column(process)
        return [int(a) for a in np.argsort(-column if self.highest_first else column, kind="stable")]


def _observed(candidates: np.ndarray, feature: str) -> np.ndarray:
    """The candidates' ``feature`` column read off an observation's candidate rows."""
    derived = _DERIVED.get(feature)
    if derived is not None:
        return derived(lambda name: _observed(candidates, name))
    return candidates[..., CANDIDATE_FEATURES.index(feature)].astype(np.float64)


def _encoded(process: DispatchProcess, feature: str) -> np.ndarray:
    """The candidates' ``feature`` column as the encoder computes it (clipped, float32), or a
    derived one (``_DERIVED``) from such columns, as :func:`_observed` reads it."""
    derived = _DERIVED.get(feature)
    if derived is not None:
        return derived(lambda name: _encoded(process, name))
    decision = process.decision
    value = _CANDIDATE_VALUES[feature]
    now, scale = decision.time, process.plan.time_scale
    column = np.array([value(process, c, now, scale) for c in decision.candidates], dtype=np.float64)
    return np.clip(column, -FEATURE_LIMIT, FEATURE_LIMIT).astype(np.float32).astype(np.float64)


def _per_cost(column: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """``column`` per unit of cost (a weight is > 0, so a cost is; padding rows may be 0)."""
    return column / np.maximum(cost, np.finfo(np.float32).tiny)


# The candidate features the rules rank by, as Encoder._candidate_rows computes them.
_CANDIDATE_VALUES = {
    "arrival": lambda p, c, now, scale: (c.arrival - now) / scale,
    "release": lambda p, c, now, scale: (p.plan.agvs[c.index].release - now) / scale,
    "weight": lambda p, c, now, scale: p.plan.agvs[c.index].weight / p.plan.max_weight,
    "slack": lambda p, c, now, scale: _slack(p, c) / scale,
    "remaining_time": lambda p, c, now, scale: p.plan.agvs[c.index].remaining[c.position] / scale,
    "cost": lambda p, c, now, scale: p.plan.agvs[c.index].cost / p.plan.max_cost,
}
# Features the rules rank by that the encoding does not carry, from the columns it does.
# time_left: the time until the candidate could be done, undisturbed from now (a candidate may
# still be on its way to the zone: its wait to arrive counts, as a job's release does)
_DERIVED = {
    "time_left": lambda column: np.maximum(column("arrival"), 0.0) + column("remaining_time"),
}


def _slack(process: DispatchProcess, candidate: Candidate) -> int:
    agv = process.plan.agvs[candidate.index]
    return agv.enter_low[candidate.position] + agv.window - candidate.enter


@dataclass(frozen=True)
class RandomPolicy:
    """Uniform among the legal actions, waiting included (a floor and a test driver).

    It draws from its own stream, seeded once: each rollout of one instance of it is another
    draw, which is how a best-of-K proposal samples it (``samples_itself``)."""

    samples_itself: ClassVar[bool] = True
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        mask = np.asarray(observation["action_mask"] if action_masks is None else action_masks)
        if mask.ndim == 1:
            return int(self._rng.choice(np.flatnonzero(mask))), state
        return np.array([self._rng.choice(np.flatnonzero(row)) for row in mask]), state

    def rank(self, process: DispatchProcess, mask: np.ndarray | None = None) -> list[int]:
        """The legal actions in a random order: random runner-ups for the ranked guard, the
        control that says what the policy's own ranking is worth there."""
        if mask is None:
            raise ValueError("a random ranking needs the action mask")
        return [int(a) for a in self._rng.permutation(np.flatnonzero(mask))]


LOOKAHEAD = "lookahead"  # agv_rl.policies.lookahead: chooses by look-ahead, not by a feature
SAMPLED_SMITH = "weighted_shortest_sampled"  # agv_rl.policies.rule_prior.SampledSmith
RANDOM = "random"
WEIGHTED_SHORTEST = RulePolicy("weighted_shortest", "time_left", per_cost=True)  # Smith's rule


def _rules() -> dict[str, RulePolicy]:
    return {
        rule.name: rule
        for rule in (
            RulePolicy("fcfs", "arrival"),
            RulePolicy("earliest_release", "release"),
            RulePolicy("highest_weight", "weight", highest_first=True),
            RulePolicy("least_slack", "slack"),
            RulePolicy("shortest_remaining", "remaining_time"),
            WEIGHTED_SHORTEST,
        )
    }


def weighted_shortest_keys(candidates: np.ndarray) -> np.ndarray:
    """Smith's rule's key per row of a candidate table: time left per unit of cost."""
    return WEIGHTED_SHORTEST.keys(candidates)


def is_sampled_rule(solver: str) -> bool:
    """Whether ``solver`` (``rule:NAME``, any guard suffix) names a rule with draws of its own to
    take the best of (``--samples K``): ``rule:random`` and ``rule:weighted_shortest_sampled``."""
    rule = solver.partition("@")[0]  # every guard suffix starts at its "@"
    if not rule.startswith("rule:"):
        return False
    return _rule_key(rule.removeprefix("rule:")) in (RANDOM, SAMPLED_SMITH)


def _rule_key(name: str) -> str:
    """A rule's name as :func:`make_policy` reads it (``least-slack`` and ``least_slack`` alike)."""
    return name.strip().lower().replace("-", "_")


def rule_names() -> list[str]:
    """The dispatching rules, in the order of the table above."""
    return list(_rules())


def make_policy(name: str, *, seed: int = 0) -> Policy:
    """A rule by name (``least-slack`` and ``least_slack`` alike), or ``random``."""
    key = _rule_key(name)
    if key == RANDOM:
        return RandomPolicy(seed)
    if key == LOOKAHEAD:
        from agv_rl.policies.lookahead import LookaheadPolicy

        return LookaheadPolicy()
    if key == SAMPLED_SMITH:
        from agv_rl.policies.rule_prior import SampledSmith

        return SampledSmith()
    rules = _rules()
    if key not in rules:
        choices = ", ".join(f"rule:{rule}" for rule in [*rules, LOOKAHEAD, SAMPLED_SMITH, RANDOM])
        raise InputError("solver", f"rule:{name}", f"unknown rule; choose from {choices}")
    return rules[key]


def solve_with_rule(
    instance: Instance,
    name: str,
    *,
    seed: int = 0,
    time_limit: float | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
) -> Result:
    """Dispatch ``instance`` with a rule; a timetable is returned only if it is feasible.

    The rule's orders are always conflict-free; when they push an AGV past its window the
    result is ``infeasible`` with no timetable and ``info["reason"]`` says which window.
    ``NAME@guard`` runs the rule under the first-come guard (:mod:`agv_rl.policies.guard`),
    ``@rankguard`` and ``@lookguard`` under the ranked and the look-ahead guard, and
    ``@selfguard``, ``@bestguard``, ``@autoguard`` and ``@fullguard`` under the guards that look
    ahead with the rule itself (:mod:`agv_rl.policies.policy_guard`; ``@autoguard`` is ``ppo``'s
    default guard, so ``rule:weighted_shortest@autoguard`` is the policy's control, and
    ``rule:weighted_shortest@fullguard`` that of ``ppo@fullguard``). ``workers`` is accepted so
    that one set of options fits every solver, and changes nothing (a rule runs on one thread).
    Nor does ``time_limit``, except under those last four guards, whose look-aheads take seconds
    on large fleets: once it has passed, the rollout follows its best completion so far.
    ``progress``: under those four, called with the share of passages made (a progress bar).
    """
    if time_limit is not None and not time_limit > 0:
        raise InputError("time_limit", time_limit, "must be a positive number of seconds")
    if workers is not None and workers < 1:
        raise InputError("workers", workers, "must be at least 1")
    rule, guard, runner_ups = split_guard_suffix(name)
    if "@" in rule:
        return _policy_guarded(instance, name, seed, time_limit, progress)
    policy = make_policy(rule, seed=seed)
    start = time.perf_counter()
    look_ahead = name.endswith(LOOK_AHEAD_GUARD)
    outcome = rollout(policy, instance, guard=bool(guard), runner_ups=runner_ups, look_ahead=look_ahead)
    return rollout_result(outcome, f"rule:{name}", time.perf_counter() - start)


def _policy_guarded(
    instance: Instance, name: str, seed: int, time_limit: float | None, progress: Progress | None
) -> Result:
    """``NAME@selfguard``, ``@bestguard``, ``@autoguard`` or ``@fullguard``; any other suffix is
    refused by name, with the ones a rule takes (not as an unknown rule)."""
    from agv_rl.policies.policy_guard import SUFFIXES, guarded_rollout  # it builds on this module

    rule, at, suffix = name.partition("@")
    base = SUFFIXES.get(at + suffix)
    if base is None:
        *most, last = (*GUARD_SUFFIXES, *SUFFIXES)
        taken = f"{', '.join(most)} or {last}"
        raise InputError("solver", f"rule:{name}", f"a rule takes {taken}, not {at + suffix}")
    policy = make_policy(rule, seed=seed)
    start = time.perf_counter()
    stop_at = None if time_limit is None else start + time_limit
    outcome = guarded_rollout(policy, instance, base, stop_at=stop_at, progress=progress)
    return rollout_result(outcome, f"rule:{name}", time.perf_counter() - start)
