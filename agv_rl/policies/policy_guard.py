"""Guards whose look-ahead completes with the policy itself, not only first come, first served.

The first-come guard (:mod:`agv_rl.policies.guard`) finishes every look-ahead FCFS: a choice
stands if FCFS can finish it at least as well as the standing completion. That judges the
policy's choice by what FCFS would make of it, not by what the policy itself would. The two
guards here judge it by the policy's own continuation, its greedy choices, each of them vetted
by the first-come guard (the policy as it is meant to run; ``guarded_look_ahead=False`` uses
the raw policy's choices instead, see "measured" below):

``self`` (proposer suffix ``@selfguard``): the rollout algorithm with the policy as base
    heuristic (Bertsekas). At each decision two choices are weighed, the driving policy's (its
    greedy or sampled choice) and FCFS's; each is finished by the policy. A choice stands if
    that completion is at least as good as the standing one (FCFS's choice only if strictly
    better, so that a tie keeps the policy's).
``best`` (suffix ``@bestguard``): the driving policy's choice is finished both FCFS and by the
    policy; it stands if the better of the two is at least as good as the standing one.
``auto`` (suffix ``@autoguard``, ``ppo`` as a solver of its own): the better of the
    look-ahead-guard rollout (``@lookguard``: the ranked guard, with the one-step look-ahead where
    FCFS's choice would pass) and the ranked-guard rollout (``@rankguard``), then, on instances of
    at most ``RULE_LOOK_AHEAD_AGVS`` AGVs, the ``best`` guard with both rollouts as standing
    completions to start from, so never worse than either; each look-ahead is finished by several
    heuristics, the best completion counting (a rollout with several base heuristics): by the
    policy up to ``LOOK_AHEAD_AGVS`` AGVs, by each of five rules up to ``ALL_RULES_AGVS``, by
    two of them above (:func:`auto_look_aheads`). (Until the nineteenth stop its first
    rollout was the ranked guard's alone, until the twentieth the look-ahead guard's alone; see
    "measured".)

The standing completion starts as the better of the FCFS completion and the policy's
completion of the whole instance (with the guarded look-ahead that one *is* the first-come
guarded rollout, ``ppo@guard``; with the raw one, that rollout is added as a third start), and
is kept as a list of actions (FCFS once they run out), so that following it costs nothing.

What that guarantees (the rollout argument, as for the first-come guard). The state after a
choice is determined by the choices so far, so following the standing completion's next
action keeps the standing outcome, and a choice that deviates replaces it only by a completion
at least as good. The standing outcome therefore never gets worse, and the rollout ends on it.
In the lexicographic order, window excess first and objective second, the rollout is hence
never worse than plain FCFS, than the policy's raw greedy rollout (raw look-ahead) and than
the first-come guarded rollout: its window excess is no higher than any of theirs, and when it
equals FCFS's (in particular whenever FCFS keeps every window) its objective is no higher than
FCFS's. Where FCFS breaks windows the guard may trade objective for less excess, as the
first-come guard does.

What it costs. A policy look-ahead is a guarded rollout of the rest of the instance, far more
than an FCFS completion. ``budget`` caps the policy look-aheads of one rollout (the one from
the root not counted); once spent, look-aheads finish FCFS only, which keeps the guarantee
(every replacement is still compared with the standing outcome) and the first-come guard's cost.
A look-ahead gives up as soon as its window excess passes the standing one's (excess only grows).

Measured (benchmarks/learning.py, README "Where learning helps"). The ``auto`` guard against
the ranked guard alone: on the benchmark's 11 held-out generated instances of at most 40 AGVs
strictly better on 8, 0.9963 of its objective, 0.50 s a rollout against 0.10 s; on paper-21agv
17.625 against 17.675 in 0.35 s. Tried on all 19 of at most 80 AGVs (a throwaway script):
better on 12, 0.9955, but 2.5 to 5.5 s a rollout at 66 to 75 AGVs. Hence the threshold of 40.
With the raw policy as the look-ahead both guards gave the first-come guarded rollout back on
every generated and loop instance (the raw policy breaks windows on 9 of 10 of them, so its
completions give up), at 4 to 18 times its time; hence the guarded look-ahead is the default.

Why the ``auto`` guard starts from the look-ahead guard (the nineteenth stop). Under the look-ahead
guard the greedy policy was the best method without search on the held-out instances of
benchmarks/learning.py (1.0049 of the best of twenty heuristics against 1.0092 for the auto guard
of then, on the loop family 1.0042 against 1.0119), but worse where the auto guard's policy
look-ahead runs (validation, 16 instances of 20 to 64 AGVs: 1.0063 of its objective; paper-21agv
17.65 against 17.6). Starting the auto guard from it instead was chosen on instances apart from
the held-out ones: 30 selection instances (seeds 13,000,000 on, 20 to 200 AGVs) 0.9972 of the old
auto guard's objective (better on 16, worse on 12), validation 1.0001 (better on 9, worse on 4),
paper-21agv 17.575 against 17.6; paper-7agv, -12agv and -15agv unchanged.

Why it takes the better of both guards' rollouts (the twentieth stop). Neither guard's rollout
is the better one everywhere: on a held-out factory instance of 428 AGVs the look-ahead guard's
was 19% worse than the ranked guard's. On the 30 selection instances (20 to 200 AGVs) the better
of the two was 0.9964 of the look-ahead guard's alone (the ranked guard's better on 12: 5 of 10 at
41-100 AGVs, 7 of 18 at 101-200), on the 16 validation instances 0.9974 (better on 3), on six
selection instances of 300 to 500 AGVs never better; paper instances unchanged. It costs the
ranked guard's rollout on top: 1.25 s a rollout against 0.75 s on the selection instances, 2.0
to 3.4 s at 200 AGVs against 1.1 to 1.9 s, 10.8 s against 7.8 s at 300 to 500. Under a time limit
the ranked guard's rollout only starts if the first one finished in time, and is finished first
come, first served where the limit cuts it.

Why it looks ahead with Smith's rule from 41 to 200 AGVs (the twenty-first stop). Until then the
policy guard ran up to 40 AGVs only. With the policy's own look-aheads it gained little above
that: on the 10 selection instances of 41 to 100 AGVs 0.9976 of the two rollouts' better with
16 look-aheads (the budget went on the first disagreements), 0.9955 with 48 but at 3.8 s a
rollout against 0.3 s; on 6 of 101 to 200 AGVs 0.9987 with 96, at 25 s. Cut after 25 or 50
decisions (then FCFS), they lost the gain. Finished by Smith's rule (``rule:weighted_shortest``,
each choice first-come guarded; unguarded it breaks windows and the look-aheads give up), a
look-ahead costs a fraction of the network's, so 150 fit. On the 30 selection instances that
gave 0.9972 of the old auto guard (better on 18, worse on none; at 41 to 100 AGVs 0.9950, 1.6 s a
rollout against 0.3 s; at 101 to 200 0.9981, 6.9 s against 1.1 s), against 0.9981 with 48; on
the 16 validation instances (20 to 64 AGVs) 0.9966 (better on 6, worse on none), against 0.9979
for the policy's own 48. Up to 40 AGVs the policy's own look-ahead stays: on paper-21agv Smith's
gives 17.65 against its 17.575. Least slack as the finisher instead was worse (1.0006 of Smith's on
the 28 selection instances above 40 AGVs, better on 8 and worse on 14; 1.0065 on the 8 validation
ones), shortest remaining too (1.0016 on 14), and a second pass of the policy guard, starting from
the first one's rollout, changed none of 14. The same guard with Smith's rule driving as well
(``rule:weighted_shortest@autoguard``) is the control of what the policy's choices add.

Why five rules finish the look-aheads up to 100 AGVs (the twenty-second stop). Each look-ahead is
now finished by every heuristic of :func:`auto_look_aheads` and the best completion counts, as in
a rollout with several base heuristics: a choice stands if any of them finishes it at least as
well as the standing completion. Up to 40 AGVs the policy's own look-ahead (16) comes first, then
Smith's rule, least slack, shortest remaining, highest weight and earliest release (150 each); up
to 100 the five rules. Against the auto guard before (the policy's look-ahead alone up to 40,
Smith's rule alone above): on 48 selection instances of 20 to 40 AGVs (seeds 13,500,000 and
13,700,000) 0.9965 and 0.9967 of its objective (better on 13 and 11 of 24, worse on 1 and 2), on
22 of 41 to 100 (the 10 of the 30 selection instances, seeds 13,000,000, and 12 of 13,600,000)
0.9974 (better on 7, worse on none) and 0.9992 (6 and 3), on the 16 validation instances 0.9994
up to 40 (1 and 0) and 0.9988 above (4 and 0); paper-15agv 10.975 (the optimum) against 11.225,
the others unchanged (17.575 on paper-21agv). It costs about 1.5 times the time up to 40 AGVs
and twice from 41 to 100. Tried on the first 24 of 20 to 40 AGVs: Smith's rule as a second pass
after the policy's look-aheads (0.9979), or before them (0.9975), more passes in turn (no more
gain), the policy with Smith's rule (0.9979) and with least slack too (0.9972). Smith's rule and
least slack without the policy's look-ahead gave 0.9971 in 0.29 s against 0.83 s: at this size
the rules' completions, not the policy's, find most of the gain; the policy still drives. On the
12 of 41 to 100, Smith's and least slack 0.9997, with shortest remaining 0.9995.
From 101 to 200 AGVs, where a rule's look-ahead costs most, Smith's rule and least slack finish
them, 300 each: on the 18 selection instances of that size (seeds 13,000,000) 0.9977 of Smith's
rule alone with 150 (better on 14, worse on none), at 1.9 times its time (8.5 s a rollout against
4.4 s, two runs at a time on this machine); Smith's alone with 300 gave 0.9996 (better on 6: the
budget ran out on factory instances), the two with 150 each 0.9983 (8), all five with 150 0.9978
(8) at 3.4 times the time. ``benchmarks/look_aheads.py`` runs these comparisons again (its
defaults: the 30 selection instances, the look-aheads before against these).

Why the rules' look-aheads run compiled (the twenty-third stop). A rule's guarded completion
(:func:`finish_with_policy` with a rule) runs in :mod:`agv_rl.rule_completion_jit` where numba is
installed: the same completion to the last bit, the same actions (``tests/test_rule_completion.py``),
so every rollout is unchanged, action for action. It is 5 to 12 times faster a completion at 150
to 300 AGVs, and the auto guard's rollout 3.1 times faster on the 30 selection instances: 1.02 s
against 4.09 s at 41 to 100 AGVs, 3.74 s against 12.58 s at 101 to 200
(``benchmarks/rule_completion_speed.py``, which asserts that both give the same rollout).
What the freed time was tried on (``benchmarks/look_aheads.py``, selection instances only), none
of it kept: from 101 to 200 AGVs the budgets do not bind (Smith's rule and least slack with 600
each gave every one of the 18 instances' rollouts unchanged; all five rules with 300 each 0.9995,
better on 2, worse on 1, at 1.5 times the time); above 200 AGVs the policy guard with the two
rules (300 each) gave 0.9988 of the two rollouts' better on 8 instances of 221 to 483 AGVs (seeds
13,800,000, sizes by seed 13: better on 2, both line layouts), at 4.3 times the time (51 s against
12 s a rollout), and with 100 each nothing at all; looking ahead from the policy's runner-up at
every decision as well (``runner_ups=1``, taken only where it finishes strictly better) was worse
on the first 8 instances of 41 to 200 AGVs (1.0008 of the auto guard, worse on 5, better on 2, up
to 1.0046), as its look-aheads spend the budgets early.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.instance import Instance, OrderPair
from agv_rl.policies.base import (
    Policy,
    Progress,
    Rollout,
    out_of_time,
    ranked_by_probability,
    record_choice,
    rollout,
    rollout_encoder,
)
from agv_rl.policies.completion import (
    Completion,
    compiled_rule_completion,
    compiled_rule_completions,
    compiles,
)
from agv_rl.policies.guard import FIRST_COME, RUNNER_UPS, TOLERANCE, FirstComeGuard, Outcome
from agv_rl.policies.rules import make_policy

BASES = ("self", "best")
# proposer and solver suffix -> the guard it names (agv_rl.proposers, solve_with_rule)
SUFFIXES = {"@selfguard": "self", "@bestguard": "best", "@autoguard": "auto", "@fullguard": "full"}
DEFAULT_BUDGET = 16  # policy completions per rollout; see the module docstring
# runner_ups of policy_guarded_rollout: every other legal action (agv_rl.policies.full_guard)
EVERY_ACTION = -1
# the largest instance on which the default guard (@autoguard) also runs the policy guard with the
# policy's own look-ahead...
LOOK_AHEAD_AGVS = 40
# ...and on which, above that, it runs it with look-aheads that rules finish (module docstring,
# "the twenty-first stop" and "the twenty-second")
RULE_LOOK_AHEAD_AGVS = 200
RULE_LOOK_AHEAD_BUDGET = 150  # look-aheads per rule and rollout up to ALL_RULES_AGVS AGVs...
LARGE_RULE_LOOK_AHEAD_BUDGET = 300  # ...and above
# the rules that finish its look-aheads, strongest first (a tie keeps the earlier): all five on
# instances of at most ALL_RULES_AGVS AGVs, the first LARGE_RULES above; FCFS is not among them,
# it finishes every look-ahead
ALL_RULES_AGVS = 100
LARGE_RULES = 2
FINISHING_RULES = tuple(
    make_policy(name)
    for name in (
        "weighted_shortest",
        "least_slack",
        "shortest_remaining",
        "highest_weight",
        "earliest_release",
    )
)


@dataclass(frozen=True)
class LookAhead:
    """What finishes a policy guard's look-aheads (its greedy choices, each first-come guarded),
    and how many of them it may run in one rollout (the one from the root not counted)."""

    policy: Policy
    budget: int


def _greedy(policy: Policy, encoder: Encoder, process: DispatchProcess) -> tuple[int, np.ndarray | None]:
    """The policy's greedy action, and its probabilities when it offers them."""
    choose = getattr(policy, "choose", None)
    if choose is not None:
        return int(choose(process)), None
    observation = encoder.encode(process)
    mask = observation["action_mask"].astype(bool)
    probabilities = getattr(policy, "probabilities", None)
    if probabilities is None:
        action, _ = policy.predict(observation, deterministic=True, action_masks=mask)
        return int(np.asarray(action).reshape(-1)[0]), None
    probs = probabilities(observation, mask)
    return int(np.argmax(probs)), probs


def _reads_bounds(policy: Policy) -> bool:
    """Whether the policy reads observations (which hold finish bounds), not the process itself."""
    return getattr(policy, "choose", None) is None


def finish_first_come_from(process: DispatchProcess, standing: Outcome | None = None) -> Completion | None:
    """FCFS completion of ``process`` (left untouched); None once it is sure to lose to
    ``standing``: its window excess passes the standing one, or equals it and its objective
    exceeds the standing one's by more than twice the tolerance. Twice: so that a completion
    given up would also have lost to any policy completion that :meth:`PolicyGuard._try` weighs
    against it and that is at least as good as ``standing`` (the tolerance does not chain)."""
    if standing is None:
        found = process.first_come_outcome()
    else:
        found = process.first_come_outcome(
            excess_above=standing.window_excess,
            excess_floor=standing.window_excess,
            objective_above=standing.objective + 2 * TOLERANCE,
        )
    return None if found is None else Completion(Outcome(*found), deque())


def finish_with_policy(
    policy: Policy,
    encoder: Encoder,
    process: DispatchProcess,
    give_up_above: float = float("inf"),
    *,
    guarded: bool = True,
) -> Completion | None:
    """The policy's greedy completion of a copy of ``process``, with its actions; None once its
    window excess passes ``give_up_above``. ``guarded``: each of those greedy choices passes the
    first-come guard (the policy as it is meant to run), so the completion is never worse than
    the FCFS completion of the same state; unguarded, the raw policy's choices. A rule's guarded
    completion runs compiled where it can (:mod:`agv_rl.rule_completion_jit`): the same one."""
    if guarded and compiles(policy, process):
        return compiled_rule_completion(policy, process, give_up_above)
    twin = process.clone(bounds=_reads_bounds(policy))
    vetting = FirstComeGuard(twin, encoder) if guarded else None
    if vetting is not None and vetting.standing.window_excess > give_up_above + TOLERANCE:
        return None  # the guarded completion ends on its standing one, never below it
    actions: deque[int] = deque()
    while not twin.done:
        action, _ = _greedy(policy, encoder, twin)
        if vetting is not None:
            action = vetting.vet(twin, action)
        encoder.apply(twin, action)
        actions.append(action)
        if twin.window_excess > give_up_above + TOLERANCE:
            return None
    return Completion(Outcome(twin.window_excess, twin.objective()), actions)


def finish_with_each(
    policies: Sequence[Policy],
    encoder: Encoder,
    process: DispatchProcess,
    give_up_above: float = float("inf"),
    *,
    guarded: bool = True,
) -> list[Completion | None]:
    """:func:`finish_with_policy` of each of ``policies`` from ``process``, in order; the rules'
    compiled completions together (one snapshot, side by side on threads: the same completions)."""

    def alone(policy: Policy) -> Completion | None:
        return finish_with_policy(policy, encoder, process, give_up_above, guarded=guarded)

    batched = [k for k, policy in enumerate(policies) if guarded and compiles(policy, process)]
    if len(batched) < 2:
        return [alone(policy) for policy in policies]
    together = compiled_rule_completions([policies[k] for k in batched], process, give_up_above)
    found = dict(zip(batched, together, strict=True))
    return [found[k] if k in found else alone(policy) for k, policy in enumerate(policies)]


def _better(first: Completion | None, second: Completion | None) -> Completion | None:
    if first is None:
        return second
    if second is None:
        return first
    return first if first.outcome.at_least_as_good_as(second.outcome) else second


class PolicyGuard:
    """Vets each choice of one rollout against a standing completion that one of ``look_aheads``
    can make (usually the policy driving the rollout alone; the auto guard's: several)."""

    def __init__(
        self,
        process: DispatchProcess,
        encoder: Encoder,
        look_aheads: Sequence[LookAhead],
        *,
        base: str,
        starts: Sequence[Completion] = (),
        guarded_look_ahead: bool = True,
    ) -> None:
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, not {base!r}")
        if not look_aheads:
            raise ValueError("a policy guard needs at least one look-ahead")
        self._encoder, self.look_aheads, self.base = encoder, tuple(look_aheads), base
        self._guarded_look_ahead = guarded_look_ahead
        # the look-aheads keep finish bounds if any finisher reads them in its observation
        self._bounds = any(_reads_bounds(look.policy) for look in self.look_aheads)
        standing = finish_first_come_from(process)
        policies = [look.policy for look in self.look_aheads]
        for completion in finish_with_each(policies, encoder, process, guarded=guarded_look_ahead):
            standing = _better(standing, completion)
        for start in starts:
            standing = _better(standing, start)
        assert standing is not None  # neither completion gives up without a limit
        self.standing = standing
        self.checks = 0  # look-aheads run
        self.policy_checks = [0] * len(self.look_aheads)  # per look-ahead, against its budget
        self.overruled = 0  # driving choices not carried out

    def vet(self, process: DispatchProcess, action: int, alternatives: Sequence[int] = ()) -> int:
        """The action to carry out (the standing completion then follows from it). Each of
        ``alternatives`` (the driving policy's runner-ups) replaces the choice only if its
        look-ahead finishes strictly better than the standing completion."""
        standing_next = self.standing.next_action(process)
        if action == standing_next or self._try(process, action):
            chosen = action
        else:
            self.overruled += 1
            chosen = standing_next
        for alternative in alternatives:
            if alternative != chosen and self._try(process, alternative, strictly=True):
                chosen = alternative
        # the rollout algorithm weighs FCFS's choice too; it replaces the chosen one only if the
        # policy finishes it strictly better (a tie keeps the driving policy's choice)
        if self.base == "self" and chosen != FIRST_COME and self._try(process, FIRST_COME, strictly=True):
            chosen = FIRST_COME
        self.standing.advance()
        return chosen

    def follow(self, process: DispatchProcess) -> int:
        """The standing completion's next action, carried out without a look-ahead (out of time)."""
        action = self.standing.next_action(process)
        self.standing.advance()
        return action

    def _try(self, process: DispatchProcess, action: int, *, strictly: bool = False) -> bool:
        """Whether ``action`` can be finished at least as well as the standing completion (better,
        with ``strictly``); if so, that completion (``action`` first) becomes the standing one."""
        twin = process.clone(bounds=self._bounds)
        self._encoder.apply(twin, action)
        limit = self.standing.outcome.window_excess
        left = [k for k, look in enumerate(self.look_aheads) if self.policy_checks[k] < look.budget]
        found: Completion | None = None
        if self.base == "best" or not left:
            found = finish_first_come_from(twin, self.standing.outcome)
            self.checks += 1
        policies = [self.look_aheads[k].policy for k in left]
        completions = finish_with_each(policies, self._encoder, twin, limit, guarded=self._guarded_look_ahead)
        for k, completion in zip(left, completions, strict=True):
            found = _better(found, completion)
            self.checks += 1
            self.policy_checks[k] += 1
        if found is None or not found.outcome.at_least_as_good_as(self.standing.outcome):
            return False
        if strictly and self.standing.outcome.at_least_as_good_as(found.outcome):
            return False
        found.actions.appendleft(action)
        self.standing = found
        return True


def policy_guarded_rollout(
    policy: Policy,
    instance: Instance,
    *,
    base: str,
    max_agvs: int | None = None,
    rng: np.random.Generator | None = None,
    budget: int = DEFAULT_BUDGET,
    guarded_look_ahead: bool = True,
    also_from: Sequence[Rollout] = (),
    started: float | None = None,
    stop_at: float | None = None,
    look_aheads: Sequence[LookAhead] | None = None,
    progress: Progress | None = None,
    runner_ups: int = 0,
) -> Rollout:
    """``policy`` rolled out under a :class:`PolicyGuard` (greedy, or sampled with ``rng``).

    The look-aheads always finish greedily, by each of ``look_aheads`` while its budget lasts,
    the best completion counting (default: the policy's own, ``budget`` of them; the auto
    guard's: :func:`auto_look_aheads`); ``rng`` only samples the driving choices, so that a
    best-of-K proposal explores around the policy while every rollout keeps the guarantee.
    ``also_from``: finished rollouts of ``instance`` the guard starts from too, so that this one
    is never worse than any of them (:func:`auto_guarded_rollout`); ``started``: the
    ``perf_counter()`` its seconds count from (default: now). ``stop_at`` (a ``perf_counter()``
    value): once it has passed, the rest follows the standing completion, no look-ahead run
    (``Rollout.cut_after`` says where), so the guarantee holds and the rest costs next to nothing.
    ``progress``: called after each decision with the share of passages made. ``runner_ups``:
    at each decision the policy's next so many preferences (by probability) are looked ahead
    from too, each taken only if it finishes strictly better (:meth:`PolicyGuard.vet`);
    :data:`EVERY_ACTION`: every other legal action (a rule's too, in action order).
    """
    encoder = rollout_encoder(policy, instance, max_agvs)
    start = time.perf_counter() if started is None else started
    process = DispatchProcess(instance, bounds=_reads_bounds(policy))
    starts = [_as_completion(done) for done in also_from]
    if not guarded_look_ahead:
        # today's first-come-guarded rollout is one more standing completion to start from, so
        # that this rollout is never worse than it either (a guarded look-ahead from the root
        # is that rollout already)
        starts.append(_as_completion(rollout(policy, instance, max_agvs=max_agvs, guard=True)))
    guard = PolicyGuard(
        process,
        encoder,
        (LookAhead(policy, budget),) if look_aheads is None else look_aheads,
        base=base,
        starts=starts,
        guarded_look_ahead=guarded_look_ahead,
    )
    actions: list[int] = []
    chosen: dict[OrderPair, float] = {}
    cut_after = None
    while not process.done:
        decision = process.decision
        if cut_after is None and out_of_time(stop_at):
            cut_after = len(actions)
        if cut_after is not None:
            action, probabilities = guard.follow(process), None
        else:
            action, probabilities = _greedy(policy, encoder, process)
            if rng is not None and probabilities is not None:
                action = int(rng.choice(len(probabilities), p=probabilities))
            alternatives = _runner_ups(probabilities, action, runner_ups, encoder, process)
            action = guard.vet(process, action, alternatives)
        record_choice(chosen, decision, action, probabilities)
        encoder.apply(process, action)
        actions.append(action)
        if progress is not None:
            progress(process.passed / process.plan.total_passages)
    return Rollout.finished(process, actions, chosen, start, guard.overruled, cut_after)


def _runner_ups(
    probabilities: np.ndarray | None, action: int, count: int, encoder: Encoder, process: DispatchProcess
) -> list[int]:
    """The ``count`` likeliest actions after ``action`` (none without probabilities); with
    ``EVERY_ACTION``, every other legal one: likeliest first, or without probabilities (a rule)
    in action order, the candidates by arrival and then the wait."""
    if count == EVERY_ACTION:
        if probabilities is None:
            return [int(a) for a in np.flatnonzero(encoder.mask(process)) if a != action]
        return ranked_by_probability(action, probabilities)[1:]
    if not count or probabilities is None:
        return []
    return ranked_by_probability(action, probabilities)[1 : 1 + count]


def _as_completion(done: Rollout) -> Completion:
    """A finished rollout as a standing completion: its outcome, its actions to follow."""
    return Completion(Outcome(done.window_excess, done.objective), deque(done.actions))


def auto_guarded_rollout(
    policy: Policy,
    instance: Instance,
    *,
    max_agvs: int | None = None,
    rng: np.random.Generator | None = None,
    look_ahead_agvs: int = LOOK_AHEAD_AGVS,
    rule_look_ahead_agvs: int = RULE_LOOK_AHEAD_AGVS,
    all_rules_agvs: int = ALL_RULES_AGVS,
    stop_at: float | None = None,
    progress: Progress | None = None,
) -> Rollout:
    """The better of the look-ahead-guard rollout (``@lookguard``) and the ranked-guard rollout
    (``@rankguard``), improved by the ``best`` policy guard, which starts from both too and so
    never ends worse than either (proposer suffix ``@autoguard``: ``ppo`` as a solver of its
    own), on instances of at most ``rule_look_ahead_agvs`` AGVs, with the look-aheads of
    :func:`auto_look_aheads`; on a larger one not at all.

    Why both guards: neither is the better one everywhere, and the second rollout costs one more
    greedy pass (module docstring, "the twentieth stop"). Why the look-ahead by size: a policy
    look-ahead is a guarded rollout of the rest of the instance, so it costs what some dozens of
    rollouts cost; up to 40 AGVs that is under a second or two. Above, rules finish the
    look-aheads at a fraction of the cost, and gain as much (module docstring, "the twenty-first
    stop" and "the twenty-second"); above 200 AGVs even those would cost tens of seconds.

    ``stop_at``: the rollouts' (:func:`agv_rl.policies.base.rollout`): no ranked-guard rollout or
    policy guard after a rollout it cut, or once it has passed; a policy guard running then
    follows its standing completion to the end (:func:`policy_guarded_rollout`). ``progress``:
    the policy guard's (the two rollouts before it take a small share of the time).
    """
    start = time.perf_counter()
    ranked_guard = {
        "max_agvs": max_agvs,
        "rng": rng,
        "guard": True,
        "runner_ups": RUNNER_UPS,
        "stop_at": stop_at,
    }
    done = [rollout(policy, instance, look_ahead=True, **ranked_guard)]  # the look-ahead guard's
    if not out_of_time(stop_at):  # a cut rollout is out of time
        done.append(rollout(policy, instance, **ranked_guard))
    agvs = len(instance.agvs)
    if agvs > rule_look_ahead_agvs or len(done) == 1 or out_of_time(stop_at):
        best = min(done, key=lambda finished: finished.score)  # the look-ahead guard's on a tie
        return replace(best, seconds=time.perf_counter() - start)
    return policy_guarded_rollout(
        policy,
        instance,
        base="best",
        max_agvs=max_agvs,
        rng=rng,
        also_from=tuple(done),
        started=start,
        stop_at=stop_at,
        look_aheads=auto_look_aheads(policy, agvs, look_ahead_agvs, all_rules_agvs),
        progress=progress,
    )


def auto_look_aheads(
    policy: Policy, agvs: int, look_ahead_agvs: int = LOOK_AHEAD_AGVS, all_rules_agvs: int = ALL_RULES_AGVS
) -> tuple[LookAhead, ...]:
    """The auto guard's look-aheads on an instance of ``agvs`` AGVs: every rule of
    :data:`FINISHING_RULES` up to ``all_rules_agvs`` AGVs, each with ``RULE_LOOK_AHEAD_BUDGET``,
    above that Smith's rule and least slack, with ``LARGE_RULE_LOOK_AHEAD_BUDGET``; first the
    policy's own (``DEFAULT_BUDGET`` of them) up to ``look_ahead_agvs`` AGVs, unless the policy is
    one of those rules (the control, ``rule:weighted_shortest@autoguard``: its own look-ahead is
    there already)."""
    if agvs <= all_rules_agvs:
        rules, budget = FINISHING_RULES, RULE_LOOK_AHEAD_BUDGET
    else:
        rules, budget = FINISHING_RULES[:LARGE_RULES], LARGE_RULE_LOOK_AHEAD_BUDGET
    by_rules = tuple(LookAhead(rule, budget) for rule in rules)
    if agvs > look_ahead_agvs or policy in rules:
        return by_rules
    return (LookAhead(policy, DEFAULT_BUDGET), *by_rules)


def guarded_rollout(
    policy: Policy,
    instance: Instance,
    guard: str,
    *,
    max_agvs: int | None = None,
    rng: np.random.Generator | None = None,
    stop_at: float | None = None,
    progress: Progress | None = None,
) -> Rollout:
    """``policy`` rolled out under the guard of this module that ``guard`` names (``"self"``,
    ``"best"``, ``"auto"`` or ``"full"``, as :data:`SUFFIXES` maps them), with the default
    budgets (``"full"``: :mod:`agv_rl.policies.full_guard`)."""
    if guard == "full":
        from agv_rl.policies.full_guard import full_guarded_rollout  # it builds on this module

        return full_guarded_rollout(
            policy, instance, max_agvs=max_agvs, rng=rng, stop_at=stop_at, progress=progress
        )
    if guard == "auto":
        return auto_guarded_rollout(
            policy, instance, max_agvs=max_agvs, rng=rng, stop_at=stop_at, progress=progress
        )
    return policy_guarded_rollout(
        policy, instance, base=guard, max_agvs=max_agvs, rng=rng, stop_at=stop_at, progress=progress
    )
