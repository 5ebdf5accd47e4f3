"""The ``attention`` network (agv_rl/policies/network.py): candidates attend to each other and to
the AGVs, a zero-initialised correction to their scores."""

import numpy as np
import pytest
import torch

from agv_rl.generators import generate
from agv_rl.policies.network import CandidateAttention
from agv_rl.policies.ppo import _network, load_bundle, save_bundle
from tests.conftest import random_walk_observations


def _probabilities(policy, observations):
    return [policy.probabilities(o, o["action_mask"].astype(bool)) for o in observations]


@pytest.fixture(scope="module")
def attending_bundle(tmp_path_factory):
    """The shipped network with an attention correction, its new weights seeded at random."""
    shipped = load_bundle()
    settings = {**shipped.metadata["network"], "pooling": "attention"}
    torch.manual_seed(0)
    network = _network(settings, shipped.max_agvs)
    actor = {k: v for k, v in shipped.network.state_dict().items() if "value_net" not in k}
    missing, unexpected = network.load_state_dict(actor, strict=False)
    assert not unexpected and all("attention" in k or "value_net" in k for k in missing)
    path = tmp_path_factory.mktemp("attention") / "attention.safetensors"
    save_bundle(
        network, path, max_agvs=shipped.max_agvs, network=settings, config={}, training_steps=0, evaluation={}
    )
    return path


def test_an_attending_network_starts_as_the_policy_it_was_loaded_from(attending_bundle):
    shipped, attending = load_bundle(), load_bundle(attending_bundle)
    assert attending.metadata["network"]["pooling"] == "attention"
    observations = list(random_walk_observations(generate("factory", 30, 2, window_slack=1.0), shipped, 40))
    before = _probabilities(shipped, observations)
    for first, second in zip(before, _probabilities(attending, observations), strict=True):
        np.testing.assert_allclose(first, second, atol=1e-6)
    # the correction is read once its last layer has weight: the policy changes
    last = attending.network.features_extractor.attention.correction[-1]
    with torch.no_grad():
        last.weight.normal_()
    changed = [
        not np.allclose(first, second, atol=1e-4)
        for first, second in zip(before, _probabilities(attending, observations), strict=True)
    ]
    assert sum(changed) > len(changed) // 2


def test_the_correction_sees_the_other_candidates_but_not_the_padding():
    torch.manual_seed(1)
    attention = CandidateAttention(inputs=5, hidden=8, heads=2)
    torch.nn.init.normal_(attention.correction[-1].weight)
    scored = torch.randn(1, 4, 5)
    agvs = torch.randn(1, 6, 8)
    present = torch.tensor([[True, True, True, False]])
    agv_present = torch.tensor([[True, True, True, True, False, False]])
    base = attention(scored, present, agvs, agv_present)
    assert base.shape == (1, 4)
    # what sits in padding rows, of candidates or AGVs, changes no present candidate's correction
    padded = scored.clone()
    padded[0, 3] = 100.0
    other_agvs = agvs.clone()
    other_agvs[0, 4:] = -50.0
    torch.testing.assert_close(attention(padded, present, other_agvs, agv_present)[0, :3], base[0, :3])
    # another present candidate does change it
    moved = scored.clone()
    moved[0, 2] += 1.0
    assert not torch.allclose(attention(moved, present, agvs, agv_present)[0, :2], base[0, :2])
    # a row with nothing present is still a number (its scores are masked out by the caller)
    assert torch.isfinite(attention(scored, torch.zeros(1, 4, dtype=torch.bool), agvs, agv_present)).all()


def test_cloning_the_attention_alone_leaves_every_other_weight_as_it_was():
    from types import SimpleNamespace

    from gymnasium import spaces

    from agv_rl.encoding import Encoder
    from agv_rl.policies.network import CandidateScoringPolicy
    from training.imitation import Demonstrations, clone
    from training.train import _cloned_parameters

    torch.manual_seed(0)
    encoder = Encoder(30)
    policy = CandidateScoringPolicy(
        encoder.observation_space(), spaces.Discrete(encoder.actions), lambda _: 1e-3, pooling="attention"
    )
    walk = list(
        random_walk_observations(generate("line", 30, 1, window_slack=1.0), SimpleNamespace(max_agvs=30), 30)
    )
    observations = {key: np.stack([o[key] for o in walk]).astype(np.float32) for key in walk[0]}
    masks = observations["action_mask"].astype(bool)
    best = np.zeros_like(masks)
    best[np.arange(len(walk)), masks.shape[1] - 1 - np.argmax(masks[:, ::-1], axis=1)] = (
        True  # the last legal
    )
    data = Demonstrations(observations, np.argmax(best, axis=1), 1, best_sets=best)
    before = {name: value.clone() for name, value in policy.state_dict().items()}
    with _cloned_parameters(SimpleNamespace(policy=policy), "attention"):
        clone(policy, data, epochs=2, batch_size=16, seed=0, log=None)
    after = policy.state_dict()
    moved = {name for name in before if not torch.equal(before[name], after[name])}
    assert moved and all(".attention." in name for name in moved)
    assert all(p.requires_grad for p in policy.parameters())  # every parameter trains again after
