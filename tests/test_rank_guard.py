"""The ranked guard (``@rankguard``): an overruled choice is followed by the policy's runner-ups."""

import numpy as np
import pytest

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.generators import generate
from agv_rl.policies import make_policy, rollout
from agv_rl.policies.base import ranked_choices
from agv_rl.policies.guard import RUNNER_UPS
from agv_rl.policies.ppo import load_bundle
from agv_rl.proposers import ProposerSpec, rollout_result
from training.dagger import label_rollout


@pytest.fixture(scope="module")
def policy():
    return load_bundle()


def test_rankguard_names_parse_for_policies_and_rules():
    assert ProposerSpec.parse("ppo@rankguard") == ProposerSpec("ppo", True, None, RUNNER_UPS)
    assert ProposerSpec.parse("rule:least_slack@rankguard") == ProposerSpec("rule:least_slack", True, None, 2)
    assert (
        ProposerSpec.parse("ppo@guard").runner_ups
        == ProposerSpec.parse("rule:least_slack@guard").runner_ups
        == 0
    )
    assert ProposerSpec.parse("rule:least_slack") == ProposerSpec(
        "rule:least_slack", False
    )  # the classic rule


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("name", ["ppo", "rule:least_slack", "rule:shortest_remaining", "rule:random"])
def test_a_rank_guarded_rollout_is_valid_and_never_worse_than_fcfs(name, seed):
    instance = generate("line" if seed % 2 == 0 else "factory", 24 + 4 * seed, 300 + seed, window_slack=1.0)
    fcfs = rollout(make_policy("fcfs"), instance)
    result = rollout_result(instance, f"{name}@rankguard", seed=seed).checked()
    assert result.schedule is not None and result.schedule.violations() == []
    if fcfs.window_excess == 0:
        assert result.objective <= fcfs.objective + 1e-9


def test_the_rank_guarded_policy_carries_out_the_labels_dagger_teaches(policy):
    # the labels of imitation.dagger_alternatives = 2 are what @rankguard does, state by state
    instance = generate("factory", 30, 0, window_slack=1.0)
    labelled = label_rollout(
        policy, instance, Encoder(64), alternatives=2, beta=1.0, beta_rng=np.random.default_rng(0)
    )
    ranked = rollout(policy, instance, max_agvs=64, guard=True, runner_ups=2)
    assert ranked.actions == tuple(labelled.followed)
    plain = rollout(policy, instance, max_agvs=64, guard=True)
    assert ranked.actions != plain.actions  # here some runner-up stands where plain takes FCFS's
    assert ranked.objective < plain.objective  # and it pays (90.29 against 91.31)
    assert ranked.overruled == int(np.sum(labelled.labels != labelled.raw))


@pytest.mark.parametrize("rule", ["least_slack", "highest_weight", "shortest_remaining", "earliest_release"])
def test_a_rules_ranking_starts_with_its_choice_and_covers_every_candidate(rule):
    instance = generate("factory", 25, 3, window_slack=1.0)
    policy, process = make_policy(rule), DispatchProcess(instance, bounds=False)
    while not process.done:
        ranking = policy.rank(process)
        assert ranking[0] == policy.choose(process)
        assert sorted(ranking) == list(range(len(process.decision.candidates)))
        process.dispatch(ranking[-1])  # off the rule's own path too


def test_random_runner_ups_are_the_other_legal_actions_in_a_seeded_order():
    instance = generate("line", 20, 2, window_slack=1.0)
    encoder, process = Encoder(64), DispatchProcess(instance)
    mask = encoder.encode(process)["action_mask"].astype(bool)
    first = ranked_choices(make_policy("random", seed=4), process, mask, 0, None)
    again = ranked_choices(make_policy("random", seed=4), process, mask, 0, None)
    assert first == again and first[0] == 0 and sorted(first) == list(np.flatnonzero(mask))
