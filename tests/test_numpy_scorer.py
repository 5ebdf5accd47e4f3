"""The network's scores in numpy (agv_rl/policies/numpy_scorer.py) against torch's."""

import dataclasses

import numpy as np
import pytest
import torch

from agv_rl.generators import generate
from agv_rl.policies.base import rollout
from agv_rl.policies.ppo import PpoPolicy, _network, load_bundle
from tests.conftest import random_walk_observations


def _torch_probabilities(policy, observations, monkeypatch):
    with monkeypatch.context() as patched:
        patched.setattr(PpoPolicy, "numpy_scorer", lambda self: None)
        return [policy.probabilities(o, o["action_mask"]) for o in observations]


def _numpy_probabilities(policy, observations):
    assert policy.numpy_scorer() is not None
    return [policy.probabilities(o, o["action_mask"]) for o in observations]


def _assert_same(first, second):
    for one, other in zip(first, second, strict=True):
        np.testing.assert_allclose(one, other, atol=1e-5)
        assert one.argmax() == other.argmax()


@pytest.mark.parametrize(("family", "agvs"), [("factory", 30), ("line", 90), ("loop", 70)])
def test_the_shipped_network_scores_the_same_in_numpy(family, agvs, monkeypatch):
    policy = load_bundle()
    observations = list(random_walk_observations(generate(family, agvs, 3, window_slack=1.0), policy, 60))
    assert max(int(o["candidates"][:, 0].sum()) for o in observations) > 1
    in_torch = _torch_probabilities(policy, observations, monkeypatch)
    _assert_same(_numpy_probabilities(policy, observations), in_torch)


def test_a_mean_max_network_scores_the_same_in_numpy(monkeypatch):
    shipped = load_bundle()
    torch.manual_seed(0)
    network = _network({**shipped.metadata["network"], "pooling": "mean_max"}, shipped.max_agvs)
    network.set_training_mode(False)
    policy = PpoPolicy(network, shipped.metadata, "(mean_max)")
    observations = list(random_walk_observations(generate("factory", 40, 5, window_slack=1.0), shipped, 40))
    in_torch = _torch_probabilities(policy, observations, monkeypatch)
    _assert_same(_numpy_probabilities(policy, observations), in_torch)


def test_an_attention_network_stays_on_torch():
    shipped = load_bundle()
    network = _network({**shipped.metadata["network"], "pooling": "attention"}, shipped.max_agvs)
    assert PpoPolicy(network, shipped.metadata, "(attention)").numpy_scorer() is None


def test_the_scorer_follows_weights_that_change_and_networks_that_are_swapped(monkeypatch):
    policy = load_bundle()
    observations = list(random_walk_observations(generate("factory", 30, 4, window_slack=1.0), policy, 20))
    before = _numpy_probabilities(policy, observations)
    # a training step changes the weights in place: the next probabilities read the new ones
    first_layer = policy.network.features_extractor.candidate_net[0]
    with torch.no_grad():
        first_layer.weight.mul_(3.0)
    stepped = _numpy_probabilities(policy, observations)
    assert any(not np.allclose(one, other, atol=1e-4) for one, other in zip(before, stepped, strict=True))
    _assert_same(stepped, _torch_probabilities(policy, observations, monkeypatch))
    # a copy of the policy with another network (training/shared_baseline.py does this)
    swapped = dataclasses.replace(policy, network=load_bundle().network)
    swapped._scored_parameters, swapped._scorer = policy._scored_parameters, policy._scorer  # as copy.copy
    _assert_same(_numpy_probabilities(swapped, observations), before)


@pytest.mark.parametrize("seed", [None, 7])
def test_rollouts_make_the_same_choices_in_numpy_and_torch(seed, monkeypatch):
    policy = load_bundle()
    instance = generate("factory", 50, 6, window_slack=1.0)

    def rolled() -> list[int]:
        rng = None if seed is None else np.random.default_rng(seed)
        return rollout(policy, instance, guard=True, rng=rng).actions

    in_numpy = rolled()
    with monkeypatch.context() as patched:
        patched.setattr(PpoPolicy, "numpy_scorer", lambda self: None)
        in_torch = rolled()
    assert in_numpy == in_torch


def test_alike_candidates_tie_exactly_so_the_first_in_action_order_wins():
    policy = load_bundle()
    observations = random_walk_observations(generate("line", 100, 7, window_slack=1.0), policy, 400)
    observation = next(o for o in observations if o["candidates"][:, 0].sum() >= 9)
    alike = dict(observation, candidates=observation["candidates"].copy())
    found = int(alike["candidates"][:, 0].sum())
    alike["candidates"][1:found] = alike["candidates"][0]  # every candidate the same AGV, as it were
    probabilities = policy.probabilities(alike, alike["action_mask"])
    assert len(set(probabilities[:found].tolist())) == 1
    assert int(np.argmax(probabilities[:found])) == 0


def test_loading_a_bundle_limits_blas_to_one_thread():
    # the scorer's products must not leave BLAS threads spinning on the look-aheads' cores
    # (agv_rl/policies/blas.py)
    threadpoolctl = pytest.importorskip("threadpoolctl")
    threadpoolctl.threadpool_limits(limits=2, user_api="blas")
    load_bundle()
    found = [pool["num_threads"] for pool in threadpoolctl.threadpool_info() if pool["user_api"] == "blas"]
    assert found and set(found) == {1}


def test_the_agv_networks_mean_is_the_mean_of_its_outputs():
    # Mlp.mean applies the last (linear) layer once, to the mean of its inputs
    from agv_rl.policies.numpy_scorer import Mlp

    agv_net = Mlp.of(load_bundle().network.pi_features_extractor.agv_net)
    rows = np.random.default_rng(5).normal(size=(150, agv_net.layers[0][0].shape[0])).astype(np.float32)
    np.testing.assert_allclose(agv_net.mean(rows), agv_net(rows).mean(axis=0), atol=1e-5)
    assert agv_net.mean(rows).dtype == np.float32
    assert not agv_net.mean(rows[:0]).any()  # no rows pool to 0, as in the network
