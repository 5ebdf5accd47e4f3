"""Smith's rule as a prior on the shipped network's choices (agv_rl/policies/rule_prior.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agv_rl.catalog import load_instance
from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.generators import factory_instance, line_instance
from agv_rl.policies.base import rollout
from agv_rl.policies.rule_prior import SampledSmith, WithRulePrior, rule_prior
from agv_rl.policies.rules import WEIGHTED_SHORTEST
from agv_rl.proposers import resolve, rollout_result


@pytest.fixture(scope="module")
def network():
    return resolve("ppo-alone")[0]


def visited_observations(instance, count=40):
    """Observations of the states a seeded random walk through the instance visits."""
    encoder = Encoder.for_instance(instance, 64)
    process = DispatchProcess(instance)
    rng = np.random.default_rng(2)
    found = []
    while not process.done and len(found) < count:
        found.append({key: value.copy() for key, value in encoder.encode(process).items()})
        process.dispatch(int(rng.integers(len(process.decision.candidates))))
    return found


def test_the_batched_prior_is_the_one_by_one_prior_on_every_visited_state():
    from agv_rl.policies.rule_prior import rule_prior_batch

    observations = visited_observations(factory_instance(18, 4)) + visited_observations(line_instance(15, 2))
    expected = np.stack([rule_prior(o["candidates"], o["action_mask"].astype(bool)) for o in observations])
    batched = rule_prior_batch(
        np.stack([o["candidates"] for o in observations]), np.stack([o["action_mask"] for o in observations])
    )
    assert batched.shape == expected.shape and np.allclose(batched, expected)
    assert (expected < -0.1).sum() > len(observations) // 2  # it does down-weight candidates
    single = rule_prior_batch(observations[3]["candidates"][None], observations[3]["action_mask"][None])
    assert np.allclose(single[0], expected[3])


def test_strength_zero_is_the_network_and_any_strength_keeps_the_legal_actions(network):
    for observation in visited_observations(factory_instance(30, 3)):
        mask = observation["action_mask"].astype(bool)
        alone = network.probabilities(observation, mask)
        assert np.array_equal(WithRulePrior(network, 0.0).probabilities(observation, mask), alone)
        mixed = WithRulePrior(network, 4.0).probabilities(observation, mask)
        assert np.array_equal(mixed > 0, alone > 0) and mixed.sum() == pytest.approx(1.0)


def test_a_strong_prior_takes_smiths_choice_and_a_zero_prior_marks_it(network):
    agreed = 0
    for instance in (line_instance(30, 1), factory_instance(30, 2)):
        encoder = Encoder.for_instance(instance, 64)
        process = DispatchProcess(instance)
        while not process.done:
            observation = encoder.encode(process)
            mask = observation["action_mask"].astype(bool)
            smith = WEIGHTED_SHORTEST.choose(process)
            prior = rule_prior(observation["candidates"], mask)
            assert prior[smith] == 0 and prior[-1] == 0 and (prior <= 0).all()
            strong = WithRulePrior(network, 1e6).probabilities(observation, mask)
            keys = np.sort(
                WEIGHTED_SHORTEST.keys(observation["candidates"][: len(process.decision.candidates)])
            )
            if len(keys) > 1 and keys[1] > 1.01 * keys[0] and strong[-1] < 0.5:  # no near-tie, no wait
                assert int(np.argmax(strong)) == smith
                agreed += 1
            process.dispatch(smith)
    assert agreed > 20


def test_guarded_names_read_the_prior_and_the_others_the_network_alone():
    assert isinstance(resolve("ppo")[0], WithRulePrior)
    assert isinstance(resolve("ppo@rankguard")[0], WithRulePrior)
    assert isinstance(resolve("ppo@autoguard")[0], WithRulePrior)
    for spec in ("ppo-alone", "ppo-alone@rankguard", "ppo@raw", "ppo@learnedguard"):
        assert not isinstance(resolve(spec)[0], WithRulePrior), spec
    assert resolve("ppo-alone")[0] is resolve("ppo")[0].policy  # one bundle, loaded once


def test_a_guarded_proposal_with_the_prior_is_validated_and_never_worse_than_fcfs():
    instance = load_instance("paper-21agv")
    fcfs = rollout_result(instance, "rule:fcfs").objective
    for spec in ("ppo@guard", "ppo@rankguard", "ppo"):
        result = rollout_result(instance, spec)
        assert result.status == "feasible" and result.schedule.violations() == []
        assert result.objective <= fcfs


def test_the_cli_solves_with_the_network_alone_and_with_smiths_rule(tmp_path, capsys):
    from agv_rl.cli import main

    out = tmp_path / "s.json"
    assert main(["solve", "paper-12agv", "--solver", "ppo-alone@rankguard", "--out", str(out)]) == 0
    assert "feasible with solver ppo-alone@rankguard" in capsys.readouterr().out
    assert main(["validate", "paper-12agv", str(out)]) == 0
    assert main(["solve", "paper-12agv", "--solver", "rule:weighted_shortest@rankguard"]) == 0
    assert main(["solve", "paper-12agv", "--warm-start", "ppo-alone:no/such/bundle"]) == 2
    assert "no/such/bundle" in capsys.readouterr().err


def test_a_policy_with_the_prior_copies_and_pickles(network):
    import copy
    import pickle

    mixed = WithRulePrior(network, 2.0)
    assert copy.copy(mixed).strength == 2.0 and copy.copy(mixed).max_agvs == network.max_agvs
    assert pickle.loads(pickle.dumps(WithRulePrior(object(), 3.0))).strength == 3.0
    with pytest.raises(AttributeError):
        object.__new__(WithRulePrior).policy  # noqa: B018 - the attribute read is the check


# ----- Smith's rule as a distribution (rule:weighted_shortest_sampled) ------------------------
def test_sampled_smith_never_waits_while_a_candidate_is_legal_and_prefers_the_lower_keys():
    sampled = SampledSmith(4.0)
    for observation in visited_observations(factory_instance(30, 3)):
        mask = observation["action_mask"].astype(bool)
        found = int(np.count_nonzero(observation["candidates"][:, 0]))
        probabilities = sampled.probabilities(observation, mask)
        assert probabilities.sum() == pytest.approx(1.0)
        assert np.array_equal(probabilities > 0, mask & (np.arange(len(mask)) < found))
        keys = WEIGHTED_SHORTEST.keys(observation["candidates"][:found])
        order = np.argsort(keys, kind="stable")
        assert np.all(np.diff(probabilities[order]) <= 1e-12)  # a lower key is never less likely
        assert sampled.predict(observation)[0] == WEIGHTED_SHORTEST.predict(observation)[0]
    only_wait = dict(observation)
    mask = np.zeros_like(observation["action_mask"], dtype=bool)
    mask[-1] = True
    assert sampled.probabilities(only_wait, mask)[-1] == 1.0


@pytest.mark.parametrize("guard", ["@rankguard", "@lookguard", "@autoguard"])
def test_sampled_smiths_greedy_rollout_is_smiths_rule_and_its_samples_search(guard):
    instance = factory_instance(30, 3)
    rule = rollout_result(instance, f"rule:weighted_shortest{guard}").checked()
    greedy = rollout_result(instance, f"rule:weighted_shortest_sampled{guard}").checked()
    assert greedy.schedule.zone_orders == rule.schedule.zone_orders and greedy.objective == rule.objective
    best_of_4 = rollout_result(instance, f"rule:weighted_shortest_sampled{guard}", samples=4).checked()
    assert best_of_4.status == "feasible" and best_of_4.objective <= greedy.objective


def test_sampled_smiths_draws_differ_from_its_greedy_rollout():
    instance = factory_instance(30, 3)
    greedy = rollout(SampledSmith(), instance).actions
    rng = np.random.default_rng(0)
    draws = [rollout(SampledSmith(), instance, rng=rng).actions for _ in range(3)]
    assert any(draw != greedy for draw in draws)
    assert rollout(SampledSmith(), instance, rng=np.random.default_rng(0)).actions == draws[0]  # seeded


def test_the_sampled_rules_are_told_apart_whatever_their_spelling_and_guard():
    from agv_rl.policies.rules import is_sampled_rule

    for name in ("rule:random", "rule:random@guard", "rule:Weighted-Shortest-Sampled@autoguard"):
        assert is_sampled_rule(name), name
    for name in ("rule:weighted_shortest", "rule:fcfs@lookguard", "ppo", "cpsat"):
        assert not is_sampled_rule(name), name
