"""The first-come guard: look-ahead copies of the process, and rollouts never worse than FCFS."""

import pytest

from agv_rl.catalog import load_instance, reference
from agv_rl.dispatch import DispatchProcess
from agv_rl.errors import InputError
from agv_rl.evaluation import Method
from agv_rl.generators import generate
from agv_rl.policies import make_policy, rollout
from agv_rl.policies.guard import RUNNER_UPS, finish_first_come
from agv_rl.proposers import ProposerSpec, propose, rollout_result
from agv_rl.warmstart import evaluate_proposal


def test_a_clone_is_independent_of_its_original():
    process = DispatchProcess(load_instance("paper-12agv"))
    process.dispatch(0)
    before = (process.zone_orders(), list(process.position), process.decision, process.lower_bound())
    twin = process.clone()
    while not twin.done:
        twin.dispatch(len(twin.decision.candidates) - 1)
    assert (process.zone_orders(), list(process.position), process.decision, process.lower_bound()) == before
    process.dispatch(0)  # the original goes on by itself
    assert twin.done and not process.done


@pytest.mark.parametrize("instance", [load_instance("paper-21agv"), generate("factory", 24, 5)])
def test_the_first_come_completion_is_the_fcfs_rollout(instance):
    outcome = finish_first_come(DispatchProcess(instance))
    fcfs = rollout(make_policy("fcfs"), instance)
    assert outcome.objective == pytest.approx(fcfs.objective)
    assert outcome.window_excess == pytest.approx(fcfs.window_excess)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("rule", ["random", "least_slack", "earliest_release", "shortest_remaining"])
def test_a_guarded_rollout_is_never_worse_than_fcfs(rule, seed):
    family = "line" if seed % 2 == 0 else "factory"
    instance = generate(family, 20 + 3 * seed, 500 + seed)
    fcfs = rollout(make_policy("fcfs"), instance)
    assert fcfs.window_excess == 0  # the generators size windows so that FCFS keeps them
    guarded = rollout(make_policy(rule, seed=seed), instance, guard=True)
    assert guarded.guarded and guarded.window_excess == 0
    assert guarded.schedule.violations() == []
    assert guarded.objective <= fcfs.objective + 1e-9


def test_the_guard_rescues_a_rollout_that_breaks_windows():
    instance = generate("line", 30, 77)
    raw = rollout(make_policy("random", seed=1), instance)
    assert raw.window_excess > 0, "the unguarded random rollout should break a window here"
    result = rollout_result(instance, "rule:random@guard").checked()
    assert result.status == "feasible" and result.schedule.violations() == []
    assert result.info["guard"]["overruled"] > 0


def test_proposer_specs_default_to_guarded_ppo_and_raw_rules():
    assert ProposerSpec.parse("ppo") == ProposerSpec("ppo", True, "auto")  # ranked, then policy guard
    assert ProposerSpec.parse("ppo@guard") == ProposerSpec("ppo", True)  # the first-come guard alone
    assert ProposerSpec.parse("ppo@raw") == ProposerSpec("ppo", False)
    bundle = "ppo:some/bundle.safetensors"
    assert ProposerSpec.parse(bundle) == ProposerSpec(bundle, True, "auto")
    assert ProposerSpec.parse("ppo@rankguard") == ProposerSpec("ppo", True, None, RUNNER_UPS)
    assert ProposerSpec.parse("rule:least_slack") == ProposerSpec("rule:least_slack", False)
    assert ProposerSpec.parse("rule:least_slack@guard") == ProposerSpec("rule:least_slack", True)
    with pytest.raises(InputError, match=r"warm_start: .*unknown suffix @maybe; .*\(got 'ppo@maybe'\)"):
        ProposerSpec.parse("ppo@maybe")
    with pytest.raises(InputError, match=r"one suffix at most.*\(got 'ppo@raw@guard'\)"):
        ProposerSpec.parse("ppo@raw@guard")
    method = Method.parse("rule:random@guard+hint")
    assert (method.proposer, method.solver, method.mode) == ("rule:random@guard", "cpsat", "hint")


def test_guarded_rule_proposals_warm_start_cpsat():
    instance = load_instance("paper-12agv")
    proposal = propose("rule:earliest_release@guard", instance)
    evaluated = evaluate_proposal(instance, proposal)
    assert evaluated.window_violations == 0  # raw earliest_release breaks a window here
    assert evaluated.schedule.objective <= rollout_result(instance, "rule:fcfs").objective + 1e-9


@pytest.mark.parametrize("name", ["paper-12agv", "paper-15agv", "paper-21agv"])
def test_the_shipped_policy_guarded_is_within_5_percent_of_cplex(name):
    result = rollout_result(load_instance(name), "ppo").checked()
    assert result.status == "feasible"
    assert result.objective <= 1.05 * reference(name)["cplex_objective"]


def test_random_proposals_follow_the_seed():
    instance = load_instance("paper-21agv")
    orders = [propose("rule:random@guard", instance, seed=seed).zone_orders for seed in (0, 1, 0)]
    assert orders[0] == orders[2] and orders[0] != orders[1]


def shrunk(instance, factor: float):
    """``instance`` with every window cut to ``factor`` of its length: FCFS no longer keeps them."""
    from dataclasses import replace

    return replace(instance, name=f"{instance.name}-shrunk", d_max=max(1, int(instance.d_max * factor)))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("rule", ["random", "least_slack", "shortest_remaining"])
def test_where_fcfs_breaks_windows_the_guard_keeps_its_lexicographic_promise(rule, seed):
    family = "line" if seed % 2 == 0 else "factory"
    instance = shrunk(generate(family, 20 + 2 * seed, 900 + seed), 0.3)
    fcfs = rollout(make_policy("fcfs"), instance)
    assert fcfs.window_excess > 0, "shrunk windows should make FCFS late"
    guarded = rollout(make_policy(rule, seed=seed), instance, guard=True)
    assert guarded.window_excess <= fcfs.window_excess + 1e-9
    if abs(guarded.window_excess - fcfs.window_excess) <= 1e-9:
        assert guarded.objective <= fcfs.objective + 1e-9
