"""Proposers: a rule or a PPO bundle rolled out on an instance, as a warm-start Proposal.

``rule:NAME`` runs a dispatching rule; ``ppo`` the shipped PPO bundle and ``ppo:PATH`` another
one, guarded with Smith's rule as a prior on the network's choices (``rule:weighted_shortest``,
:mod:`agv_rl.policies.rule_prior`); ``ppo-alone`` and ``ppo-alone:PATH`` the network alone. A
PPO proposal is the greedy rollout (``samples=1``) or the best of one greedy and ``samples - 1``
sampled rollouts (seeded); ``ppo-race`` and ``ppo-race:PATH`` share the ``samples`` between the
policy's search (as ``ppo``'s) and Smith's rule's (``rule:weighted_shortest_sampled``), racing
them (:mod:`agv_rl.race`). Each order pair carries a confidence: for a pair the
policy decided (the earlier AGV was chosen while the later one was a candidate too), the
probability the policy gave that choice; for a pair that no decision contested, 1.

A suffix chooses the guard (:mod:`agv_rl.policies.guard`): ``@guard`` runs the rollout under the
first-come guard, ``@rankguard`` under the ranked guard (a choice the first-come guard overrules
is followed by the policy's, or rule's, next two preferences before FCFS's), ``@lookguard`` under
the ranked guard with the one-step look-ahead in FCFS's place (:mod:`agv_rl.policies.lookahead`:
where none of the tries stands, or the policy would take FCFS's choice, the candidate with the
best FCFS completion passes), ``@raw`` under none
(a PPO proposer then runs the bundle's raw actor where it carries one: :func:`resolve`).
A proposal may instead say ``@selfguard`` or ``@bestguard``: guards whose look-ahead finishes
with the policy's (or rule's) own choices (:mod:`agv_rl.policies.policy_guard`); ``@autoguard``:
the better of the look-ahead guard's (``@lookguard``) and the ranked guard's rollouts, then on
instances of at most 200 AGVs the ``best`` policy guard starting from both (never worse than
either; each look-ahead finished by several heuristics, the best counting: the policy and five
rules up to 40 AGVs, the rules up to 100, Smith's rule and least slack above;
``rule:NAME@autoguard`` is the rule's control of the same search); ``@fullguard``: the auto
guard looking ahead from every legal action at every decision up to 100 AGVs, the auto guard
above (:mod:`agv_rl.policies.full_guard`); or a PPO proposal
``@learnedguard``: no
look-ahead, the bundle's learned guard masking the choices it expects the first-come guard to
refuse (:mod:`agv_rl.policies.learned_guard`; the bundle must carry one).

A PPO proposer without a suffix runs under ``@autoguard`` as a solver of its own (``--solver
ppo``, the evaluation method ``ppo``), since that is how the shipped policy is meant to be used
(the ranked guard beat the first-come guard on held-out instances, the look-ahead guard beat the
ranked guard on most, the better of the two beat either, and the policy guard improves on it
where it is affordable: README "Where learning helps"), and under ``@rankguard`` as a warm
start (:func:`propose`), where the policy guard's time was not won back (``WARM_START_GUARD``).
A rule without one is raw, since a rule's name promises the classic rule (the baselines stay
baselines).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from functools import cache, partial
from itertools import combinations, count
from typing import Any

import numpy as np

from agv_rl.errors import InputError
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.policies.base import Policy, Progress, Rollout, out_of_time, rollout
from agv_rl.policies.base import rollout_result as as_result
from agv_rl.policies.guard import GUARD_SUFFIXES, LOOK_AHEAD_GUARD, split_guard_suffix
from agv_rl.policies.policy_guard import SUFFIXES as POLICY_GUARD_SUFFIXES
from agv_rl.policies.policy_guard import guarded_rollout
from agv_rl.policies.rule_prior import WithRulePrior
from agv_rl.policies.rules import make_policy
from agv_rl.race import Race, raced_best
from agv_rl.result import Result
from agv_rl.warmstart import Proposal

DEFAULT_POLICY_GUARD = "@autoguard"  # a PPO proposer's guard when its name has no suffix...
# ...except as a warm start: from the auto guard's better start (17.625 against 17.675 on
# paper-21agv) CP-SAT reached 17.55 later, 1.89 s against 1.14 s (median of 7, README "The auto
# guard"): the policy guard's time was not won back
WARM_START_GUARD = "@rankguard"
LEARNED_GUARD_SUFFIX = "@learnedguard"  # the network's own learned guard, no look-ahead
SUFFIXES = (*GUARD_SUFFIXES, *POLICY_GUARD_SUFFIXES, LEARNED_GUARD_SUFFIX)


def split_suffix(name: str) -> tuple[str, bool | None, str | None]:
    """``(source, guarded, policy_guard)``: ``("ppo", True, "self")`` for ``ppo@selfguard``,
    ``("rule:x", True, None)`` for ``rule:x@guard``, ``("ppo", False, "learned")`` for
    ``ppo@learnedguard`` (no look-ahead runs), ``(name, None, None)`` without a suffix."""
    if name.endswith(LEARNED_GUARD_SUFFIX):
        return name.removesuffix(LEARNED_GUARD_SUFFIX), False, "learned"
    for suffix, base in POLICY_GUARD_SUFFIXES.items():
        if name.endswith(suffix):
            return name.removesuffix(suffix), True, base
    source, guarded, _ = split_guard_suffix(name)
    return source, guarded, None


@dataclass(frozen=True)
class ProposerSpec:
    """A parsed proposer name: the policy it names and whether it runs guarded."""

    source: str  # rule:NAME, ppo, ppo-alone or ppo-race, each of the three also :PATH
    guard: bool
    # "self", "best" or "auto": agv_rl.policies.policy_guard's guards; "learned": the bundle's
    # learned guard
    policy_guard: str | None = None
    runner_ups: int = 0  # tried before FCFS's choice by the ranked guard (@rankguard)
    look_ahead: bool = False  # the look-ahead, not FCFS's choice, as the guard's fallback (@lookguard)

    @classmethod
    def parse(cls, spec: str, *, unsuffixed: str = DEFAULT_POLICY_GUARD) -> ProposerSpec:
        """``unsuffixed``: the guard suffix a PPO proposer without one runs under."""
        if not isinstance(spec, str):
            raise InputError("warm_start", spec, "must be a string such as ppo or rule:NAME")
        source, guard, policy_guard = split_suffix(spec)
        if not _names_a_policy(source):
            raise InputError("warm_start", spec, _unknown(source))
        if source.startswith("rule:"):
            if policy_guard == "learned":
                raise InputError("warm_start", spec, "@learnedguard takes ppo or ppo-alone, not a rule")
            try:  # an unknown rule is the warm start's fault here, not the solver's
                make_policy(source.removeprefix("rule:"))
            except InputError as error:
                raise InputError("warm_start", spec, error.problem) from None
        if policy_guard == "learned" and is_race(source):
            raise InputError(
                "warm_start", spec, "@learnedguard takes ppo or ppo-alone; Smith's rule has no learned guard"
            )
        runner_ups = 0 if policy_guard is not None else split_guard_suffix(spec)[2]
        if guard is None:  # no suffix: a rule is the classic rule, a policy runs as it is meant to
            if source.startswith("rule:"):
                return cls(source, False)
            return cls.parse(source + unsuffixed)
        return cls(source, guard, policy_guard, runner_ups, spec.endswith(LOOK_AHEAD_GUARD))

    def best_rollout_of(
        self,
        policy: Policy,
        instance: Instance,
        *,
        max_agvs: int,
        samples: int,
        seed: int,
        stop_at: float | None = None,
        progress: Progress | None = None,
        each: Callable[[Rollout], None] | None = None,
    ) -> Rollout:
        """:func:`best_rollout` of ``policy`` under the guard this name gives (for a policy that
        :func:`resolve` does not build, e.g. a bundle with another prior strength)."""
        return best_rollout(
            policy,
            instance,
            max_agvs=max_agvs,
            samples=samples,
            seed=seed,
            guard=self.guard,
            policy_guard=self.policy_guard,
            runner_ups=self.runner_ups,
            stop_at=stop_at,
            look_ahead=self.look_ahead,
            progress=progress,
            each=each,
        )


def _unknown(source: str) -> str:
    """Why ``source`` names no policy: an unknown suffix by name, else the forms that do."""
    forms = (
        "must be rule:NAME, ppo, ppo:PATH, ppo-alone, ppo-alone:PATH, ppo-race or ppo-race:PATH, "
        "optionally with @guard, "
        "@rankguard, @lookguard or @raw (ppo also @selfguard, @bestguard, @autoguard, @fullguard or "
        "@learnedguard)"
    )
    head, at, suffix = source.rpartition("@")
    if at and f"@{suffix}" in SUFFIXES:
        return f"takes one suffix at most, one of {', '.join(SUFFIXES)}"
    if at and _names_a_policy(head):
        return f"has an unknown suffix @{suffix}; use one of {', '.join(SUFFIXES)}"
    return forms


def is_proposer(text: str) -> bool:
    """Whether ``text`` names a proposer (its guard suffix, if any, removed)."""
    return _names_a_policy(split_suffix(text)[0])


def _names_a_policy(source: str) -> bool:
    return source.startswith("rule:") or bundle_source(source) is not None


ALONE = "ppo-alone"  # the network alone, without the rule prior (agv_rl.policies.rule_prior)
# the policy's search raced against Smith's rule's (agv_rl.race), the policy with the rule prior
RACE = "ppo-race"


def bundle_source(source: str) -> tuple[str | None, bool] | None:
    """``(bundle path or None for the shipped one, with the rule prior)`` for ``ppo``,
    ``ppo:PATH``, ``ppo-alone``, ``ppo-alone:PATH``, ``ppo-race`` and ``ppo-race:PATH``; None for
    anything else."""
    for head, prior in ((ALONE, False), (RACE, True), ("ppo", True)):
        if source == head:
            return None, prior
        if source.startswith(head + ":"):
            return source[len(head) + 1 :] or None, prior
    return None


def best_rollout(
    policy: Policy,
    instance: Instance,
    *,
    max_agvs: int,
    samples: int,
    seed: int,
    guard: bool = False,
    policy_guard: str | None = None,
    runner_ups: int = 0,
    stop_at: float | None = None,
    look_ahead: bool = False,
    progress: Progress | None = None,
    each: Callable[[Rollout], None] | None = None,
) -> Rollout:
    """The greedy rollout, or the best of it and ``samples - 1`` seeded sampled ones (for
    ``rule:random``, which has no greedy rollout, the best of ``samples`` draws); with
    ``policy_guard``, under that guard of :mod:`agv_rl.policies.policy_guard`; ``runner_ups`` and
    ``look_ahead``: see :func:`agv_rl.policies.base.rollout`. ``stop_at`` (a ``time.perf_counter()`` value):
    the rollout running then is finished first come, first served (under a policy guard, by its
    standing completion) and no more samples start. ``progress``: called with the share of the
    ``samples`` rollouts done (within a policy guard's rollout after each decision, else after
    each rollout). ``each``: called with every rollout as it finishes, in order (the best of the
    first k is then the best of k: a search's curve, ``benchmarks/search_curves.py``). A
    :class:`agv_rl.race.Race` (``ppo-race``) shares the ``samples`` between its two searches,
    each as it would run alone (:func:`agv_rl.race.raced_best`)."""
    one = partial(
        _one_rollout,
        instance=instance,
        limit=max_agvs or None,
        guard=guard,
        policy_guard=policy_guard,
        runner_ups=runner_ups,
        stop_at=stop_at,
        look_ahead=look_ahead,
    )
    if isinstance(policy, Race):
        streams = [_rollouts(runner, one, seed) for runner in policy.runners]
        return raced_best(
            streams, samples, out_of_time=lambda: out_of_time(stop_at), progress=progress, each=each
        )
    sampled = hasattr(policy, "probabilities") or getattr(policy, "samples_itself", False)
    runs = samples if sampled else 1
    rollouts: list[Rollout] = []
    for done in _rollouts(policy, one, seed, runs=runs, progress=progress):
        rollouts.append(done)
        if each is not None:
            each(done)
        if len(rollouts) == runs:
            break
        if progress is not None:
            progress(len(rollouts) / runs)
        if out_of_time(stop_at):
            break
    if progress is not None:
        progress(1.0)
    return min(rollouts, key=lambda r: r.score)


def _one_rollout(
    policy: Policy,
    rng: np.random.Generator | None,
    *,
    instance: Instance,
    limit: int | None,
    guard: bool,
    policy_guard: str | None,
    runner_ups: int,
    stop_at: float | None,
    look_ahead: bool,
    progress: Progress | None = None,
) -> Rollout:
    """One rollout of ``policy`` under the named guard, greedy or sampled with ``rng``."""
    if policy_guard == "learned":
        from agv_rl.policies.learned_guard import LearnedGuarded

        return rollout(LearnedGuarded(policy), instance, max_agvs=limit, rng=rng, stop_at=stop_at)
    if policy_guard is not None:
        return guarded_rollout(
            policy, instance, policy_guard, max_agvs=limit, rng=rng, stop_at=stop_at, progress=progress
        )
    return rollout(
        policy,
        instance,
        max_agvs=limit,
        rng=rng,
        guard=guard,
        runner_ups=runner_ups,
        stop_at=stop_at,
        look_ahead=look_ahead,
    )


def _rollouts(
    policy: Policy, one: Callable[..., Rollout], seed: int, *, runs: int = 1, progress: Progress | None = None
) -> Iterator[Rollout]:
    """``policy``'s rollouts as a search makes them, alone or in a race: the greedy one, then
    sampled ones from one generator seeded with ``seed`` (``rule:random``'s next draws need no
    generator of ours), as many as are asked for; ``progress``: rollout k's own share of ``runs``
    is mapped onto it (:func:`_share_of`)."""
    sampler = hasattr(policy, "probabilities")
    rng = np.random.default_rng(seed)
    for index in count():
        within = None if progress is None else _share_of(progress, index, runs)
        yield one(policy, rng if sampler and index else None, progress=within)


def _share_of(progress: Progress, index: int, runs: int) -> Progress:
    """``progress`` for rollout ``index`` of ``runs``: its own share mapped onto the whole."""
    return lambda share: progress((index + share) / runs)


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
    ``rule:random``, the one rule with randomness). A guarded PPO proposer reads its bundle with
    Smith's rule as a prior (:mod:`agv_rl.policies.rule_prior`), unless it says ``ppo-alone``;
    ``@raw`` and ``@learnedguard``, which have no look-ahead to repair what the prior breaks,
    read the network alone (with the prior, raw greedy kept every window on 6 of 50 held-out
    instances, against 16 alone). ``@raw`` reads the bundle's raw actor when it carries one: a
    network trained to keep windows itself, which no guard would then repair
    (:func:`agv_rl.policies.ppo.save_raw_actor`)."""
    parsed = ProposerSpec.parse(spec)
    source = parsed.source
    if source.startswith("rule:"):
        return make_policy(source.removeprefix("rule:"), seed=seed), 0
    path, prior = bundle_source(source) or (None, True)
    policy = _ppo(path)
    read = _as_read(policy, parsed, prior)
    if is_race(source):  # the rule's own search beside it, under the same guard
        from agv_rl.policies.rule_prior import SampledSmith

        return Race((read, SampledSmith())), policy.max_agvs
    return read, policy.max_agvs


def read_as(policy: Any, spec: str) -> tuple[Policy, ProposerSpec]:
    """``policy`` (a loaded bundle, or the network being trained) read as the PPO proposer
    ``spec`` reads its own bundle, and the parsed name, whose ``best_rollout_of`` searches it."""
    parsed = ProposerSpec.parse(spec)
    _, prior = bundle_source(parsed.source) or (None, True)
    return _as_read(policy, parsed, prior), parsed


def _as_read(policy: Any, parsed: ProposerSpec, prior: bool) -> Policy:
    """The loaded bundle as ``parsed`` reads it: with the rule prior, its raw actor, or alone."""
    if prior and parsed.guard and parsed.policy_guard != "learned":
        return WithRulePrior(policy)
    if not parsed.guard and parsed.policy_guard is None and policy.raw_actor is not None:
        return policy.raw_actor
    return policy


def is_race(source: str) -> bool:
    """Whether ``source`` (no suffix) names the raced search: ``ppo-race`` or ``ppo-race:PATH``."""
    return source == RACE or source.startswith(RACE + ":")


FALLBACK = "rule:fcfs"  # the quickest proposer: 0.1 s at 200 AGVs, 0.45 s at 500
# A warm start under a time limit gives its proposal this share of it: once spent, the rollout
# finishes first come, first served and the solver has the rest. Only large fleets reach it (a
# guarded policy proposal takes 1.2 to 1.6 s at 200 AGVs, 4 to 12 s at 500); there a policy
# decision gains more than the same time of search (README "Large fleets", "Time limits").
PROPOSAL_SHARE = 0.8


def proposal_budget(time_limit: float) -> float:
    """The seconds a warm start's proposal may take under ``time_limit`` (``PROPOSAL_SHARE``)."""
    return PROPOSAL_SHARE * time_limit


def propose(
    spec: str,
    instance: Instance,
    *,
    seed: int = 0,
    samples: int = 1,
    fallback: bool = False,
    time_budget: float | None = None,
) -> Proposal:
    """Roll the named proposer out on ``instance`` as a warm-start proposal (``fallback``: see
    :func:`with_fallback`; a ``rule:fcfs`` proposer needs none).

    ``time_budget`` (seconds, the fallback's included, loading a bundle not, as in
    ``Proposal.seconds``): when it runs out, the rollout finishes the instance first come, first
    served (:func:`agv_rl.policies.base.rollout`'s ``stop_at``), so a proposal for a large fleet
    fits a time limit; ``Proposal.cut_after`` then says how many decisions the proposer made
    itself (the policy guards ``@selfguard`` and ``@bestguard`` run to their end). Without it, as
    a wall clock does not, the proposal depends only on its inputs."""
    if samples < 1:
        raise InputError("samples", samples, "must be at least 1")
    _check_budget(time_budget)
    began = time.perf_counter()

    def main() -> Proposal:
        left = None if time_budget is None else max(0.0, time_budget - (time.perf_counter() - began))
        return _proposal(spec, instance, seed, samples, left)

    if fallback and ProposerSpec.parse(spec) != ProposerSpec.parse(FALLBACK):
        return with_fallback(main, instance)
    return main()


def _proposal(spec: str, instance: Instance, seed: int, samples: int, time_budget: float | None) -> Proposal:
    best, seconds = _timed_best_rollout(
        spec, instance, seed=seed, samples=samples, unsuffixed=WARM_START_GUARD, time_budget=time_budget
    )
    orders = best.schedule.zone_orders
    return Proposal(spec, orders, _confidence(orders, best.chosen), seconds, cut_after=best.cut_after)


def with_fallback(make: Callable[[], Proposal], instance: Instance) -> Proposal:
    """``make()``'s proposal, made after a ``rule:fcfs`` one that it keeps as its ``fallback``:
    a timetable then exists within a second however long ``make`` takes (the LNS starts from
    the better of the two). The returned ``seconds`` count both."""
    quick = propose(FALLBACK, instance)
    main = make()
    return replace(main, seconds=quick.seconds + main.seconds, fallback=quick)


def rollout_result(
    instance: Instance,
    spec: str,
    *,
    seed: int = 0,
    samples: int = 1,
    time_budget: float | None = None,
    progress: Progress | None = None,
) -> Result:
    """The proposer's own timetable as a Result: feasible, or infeasible with no timetable.
    ``time_budget``: as :func:`propose`'s (``info["cut_after"]`` when it ran out); ``progress``:
    :func:`best_rollout`'s (``agv-rl solve --solver ppo`` draws a bar with it)."""
    _check_budget(time_budget)
    best, seconds = _timed_best_rollout(
        spec, instance, seed=seed, samples=samples, time_budget=time_budget, progress=progress
    )
    return as_result(best, spec, seconds)


def _check_budget(time_budget: float | None) -> None:
    if time_budget is not None and not time_budget >= 0:
        raise InputError("time_budget", time_budget, "must be a number of seconds, at least 0")


def _timed_best_rollout(
    spec: str,
    instance: Instance,
    *,
    seed: int,
    samples: int,
    unsuffixed: str = DEFAULT_POLICY_GUARD,
    time_budget: float | None = None,
    progress: Progress | None = None,
) -> tuple[Rollout, float]:
    """The named proposer's best rollout, and the seconds it took (not counting loading a bundle,
    a one-off cost, not the proposal's); ``unsuffixed``: see :meth:`ProposerSpec.parse`;
    ``time_budget``: counted from the rollout's start, as those seconds are."""
    parsed = ProposerSpec.parse(spec, unsuffixed=unsuffixed)
    policy, max_agvs = resolve(spec, seed=seed)
    start = time.perf_counter()
    stop_at = None if time_budget is None else start + time_budget
    best = parsed.best_rollout_of(
        policy, instance, max_agvs=max_agvs, samples=samples, seed=seed, stop_at=stop_at, progress=progress
    )
    return best, time.perf_counter() - start
