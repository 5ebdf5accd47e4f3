"""rule:lookahead: each candidate finished first come, first served, the best completion taken."""

from dataclasses import replace

import pytest

from agv_rl.catalog import load_instance
from agv_rl.dispatch import DispatchProcess
from agv_rl.generators import generate
from agv_rl.policies import make_policy, rollout
from agv_rl.policies.guard import TOLERANCE, Outcome
from agv_rl.policies.lookahead import LookaheadPolicy
from agv_rl.proposers import propose
from agv_rl.solvers import solve
from agv_rl.warmstart import evaluate_proposal


def _completions(process: DispatchProcess) -> list[Outcome]:
    return [Outcome(*process.first_come_outcome(i)) for i in range(len(process.decision.candidates))]


def _key(outcome: Outcome) -> tuple[float, float]:
    return outcome.window_excess, outcome.objective


@pytest.mark.parametrize("instance", [generate("line", 16, 3), generate("factory", 18, 4)])
def test_every_choice_is_the_first_candidate_with_the_best_first_come_completion(instance):
    policy = LookaheadPolicy()
    process = DispatchProcess(instance)
    decisions = 0
    while not process.done:
        completions = _completions(process)
        best = min(completions, key=_key)
        chosen = policy.choose(process)
        assert completions[chosen].at_least_as_good_as(best) and best.at_least_as_good_as(completions[chosen])
        assert all(not c.at_least_as_good_as(best) for c in completions[:chosen])  # earlier: worse
        ranked = policy.rank(process)
        assert sorted(ranked) == list(range(len(completions)))
        assert [_key(completions[i]) for i in ranked] == sorted(map(_key, completions))
        process.dispatch(chosen)
        decisions += 1
    assert decisions > 20


def _shrunk(instance, factor):
    return replace(instance, name=f"{instance.name}-shrunk", d_max=max(1, int(instance.d_max * factor)))


@pytest.mark.parametrize("seed", range(4))
def test_it_is_never_worse_than_fcfs_without_a_guard(seed):
    family = "line" if seed % 2 == 0 else "factory"
    kept = generate(family, 20 + 3 * seed, 500 + seed)
    late = _shrunk(generate(family, 20 + 2 * seed, 900 + seed), 0.3)  # FCFS breaks windows here
    for instance in (kept, late):
        fcfs = rollout(make_policy("fcfs"), instance)
        ahead = rollout(make_policy("lookahead"), instance)
        assert ahead.window_excess <= fcfs.window_excess + TOLERANCE
        if abs(ahead.window_excess - fcfs.window_excess) <= TOLERANCE:
            assert ahead.objective <= fcfs.objective + TOLERANCE
    assert rollout(make_policy("fcfs"), late).window_excess > 0  # the late instance is late


def test_it_beats_fcfs_on_paper_21agv_and_solves_like_a_rule():
    result = solve(load_instance("paper-21agv"), solver="rule:lookahead")
    fcfs = solve(load_instance("paper-21agv"), solver="rule:fcfs")
    assert result.status == "feasible" and result.schedule.violations() == []
    assert result.objective < fcfs.objective


def test_it_warm_starts_like_any_rule_and_under_the_ranked_guard():
    instance = load_instance("paper-15agv")
    plain = evaluate_proposal(instance, propose("rule:lookahead", instance))
    ranked = evaluate_proposal(instance, propose("rule:lookahead@rankguard", instance))
    fcfs = evaluate_proposal(instance, propose("rule:fcfs", instance))
    assert plain.window_violations == 0 and ranked.window_violations == 0
    assert plain.objective <= fcfs.objective and ranked.objective <= fcfs.objective


def test_predict_on_an_observation_alone_says_how_to_run_it():
    with pytest.raises(TypeError, match="roll it out"):
        LookaheadPolicy().predict({})


def test_under_the_look_ahead_guard_fcfs_defers_every_decision_to_the_look_ahead():
    """FCFS always prefers its own choice, which @lookguard hands to the look-ahead: the same rollout."""
    for instance in (generate("line", 30, 8), generate("factory", 26, 9), load_instance("paper-21agv")):
        deferred = solve(instance, solver="rule:fcfs@lookguard")
        assert deferred.schedule.zone_orders == solve(instance, solver="rule:lookahead").schedule.zone_orders


@pytest.mark.parametrize(
    "spec", ["ppo@lookguard", "rule:weighted_shortest@lookguard", "rule:random@lookguard"]
)
def test_the_look_ahead_guard_is_never_worse_than_fcfs(spec):
    from agv_rl.proposers import resolve

    policy, max_agvs = resolve(spec, seed=1)
    for seed in range(3):
        kept = generate("line" if seed % 2 else "factory", 22 + 4 * seed, 700 + seed)
        late = _shrunk(generate("line" if seed % 2 == 0 else "factory", 20 + 2 * seed, 900 + seed), 0.3)
        for instance in (kept, late):
            fcfs = rollout(make_policy("fcfs"), instance)
            guarded = rollout(
                policy, instance, max_agvs=max_agvs or None, guard=True, runner_ups=2, look_ahead=True
            )
            assert guarded.window_excess <= fcfs.window_excess + TOLERANCE
            if abs(guarded.window_excess - fcfs.window_excess) <= TOLERANCE:
                assert guarded.objective <= fcfs.objective + TOLERANCE
            assert guarded.schedule.violations() == [] or fcfs.window_excess > 0


def test_the_look_ahead_guard_is_parsed_as_the_ranked_guard_with_the_look_ahead():
    from agv_rl.policies.guard import RUNNER_UPS
    from agv_rl.proposers import ProposerSpec

    parsed = ProposerSpec.parse("ppo@lookguard")
    assert (parsed.guard, parsed.runner_ups, parsed.look_ahead, parsed.policy_guard) == (
        True,
        RUNNER_UPS,
        True,
        None,
    )
    assert not ProposerSpec.parse("ppo@rankguard").look_ahead


@pytest.mark.parametrize("spec", ["ppo@lookguard", "rule:weighted_shortest@lookguard"])
def test_finish_from_the_start_is_the_rollout_and_from_a_midway_state_no_worse_than_fcfs_from_it(spec):
    from agv_rl.policies.base import finish, rollout_encoder
    from agv_rl.proposers import resolve

    policy, max_agvs = resolve(spec)
    instance = generate("factory", 26, 9)
    guarded = {"guard": True, "runner_ups": 2, "look_ahead": True}
    whole = rollout(policy, instance, max_agvs=max_agvs or None, **guarded)
    encoder = rollout_encoder(policy, instance, max_agvs or None)
    bounds = getattr(policy, "choose", None) is None
    fresh = DispatchProcess(instance, bounds=bounds)
    assert tuple(finish(policy, fresh, encoder, **guarded)) == whole.actions
    midway = DispatchProcess(instance, bounds=bounds)
    for action in whole.actions[: len(whole.actions) // 2]:
        encoder.apply(midway, action)
    fcfs = Outcome(*midway.first_come_outcome())
    finish(policy, midway, encoder, **guarded)
    assert midway.done and Outcome(midway.window_excess, midway.objective()).at_least_as_good_as(fcfs)
