"""Look-ahead value labels (training/look_ahead_values.py) and cloning towards their best sets."""

import numpy as np
import pytest
import torch

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.policies.guard import Outcome
from agv_rl.policies.policy_guard import FINISHING_RULES, finish_first_come_from, finish_with_policy
from training.config import config_from_dict
from training.look_ahead_values import action_values, best_set

BUNDLE = "agv_rl/data/policies/zone-order-ppo.safetensors"


def _contested(instance, encoder):
    """The process at its first decision with more than one legal action."""
    process = DispatchProcess(instance, bounds=True)
    while np.count_nonzero(encoder.mask(process)) < 2:
        encoder.apply(process, int(np.flatnonzero(encoder.mask(process))[0]))
    return process


def test_an_actions_value_is_the_best_of_fcfs_and_the_rules_completions_after_it():
    instance = generate("line", 12, seed=3, window_slack=1.0)
    encoder = Encoder(64)
    process = _contested(instance, encoder)
    passed = process.passed
    values = action_values(process, encoder, finishers=2)
    assert process.passed == passed  # the process itself is untouched
    assert sorted(values) == [int(a) for a in np.flatnonzero(encoder.mask(process))]
    for action, value in values.items():
        twin = process.clone(bounds=True)
        encoder.apply(twin, action)
        outcomes = [finish_first_come_from(twin).outcome]
        outcomes += [finish_with_policy(rule, encoder, twin).outcome for rule in FINISHING_RULES[:2]]
        best = min(outcomes, key=lambda o: (o.window_excess, o.objective))
        assert (value.window_excess, value.objective) == pytest.approx((best.window_excess, best.objective))
        assert all(value.at_least_as_good_as(o) for o in outcomes)


def test_the_best_set_holds_every_action_no_other_beats_and_moves_the_wait():
    values = {0: Outcome(0.0, 10.0), 1: Outcome(0.0, 10.0), 2: Outcome(0.0, 11.0), 5: Outcome(1.0, 9.0)}
    row = best_set(values, 8, wait_from=5, wait_to=7)
    assert row.tolist() == [True, True, False, False, False, False, False, False]
    waiting_best = best_set({0: Outcome(0.0, 12.0), 5: Outcome(0.0, 11.0)}, 8, wait_from=5, wait_to=7)
    assert np.flatnonzero(waiting_best).tolist() == [7]


def test_cloning_towards_best_sets_raises_their_probability_and_ignores_full_ties():
    from agv_rl.policies.ppo import load_bundle
    from training.imitation import Demonstrations, clone, log_distribution

    network = load_bundle(BUNDLE).network
    network.optimizer = torch.optim.Adam(network.parameters(), lr=1e-3)
    instance = generate("factory", 20, seed=4, window_slack=1.0)
    encoder = Encoder(64)
    process = _contested(instance, encoder)
    observation = encoder.encode(process)
    legal = observation["action_mask"].astype(bool)
    # one decision labelled best by its least likely legal action, one where every action ties
    with torch.no_grad():
        tensors = {key: torch.as_tensor(value[None]) for key, value in observation.items()}
        before = log_distribution(network, tensors, legal[None]).numpy()[0]
    target = int(np.flatnonzero(legal)[np.argmin(before[legal])])
    sets = np.zeros((2, len(legal)), dtype=bool)
    sets[0, target] = True
    sets[1] = legal
    observations = {key: np.stack([value, value]) for key, value in observation.items()}
    data = Demonstrations(observations, np.array([target, target]), 1, best_sets=sets)
    losses = clone(network, data, epochs=5, batch_size=2, seed=0, log=None)
    with torch.no_grad():
        after = log_distribution(network, tensors, legal[None]).numpy()[0]
    assert after[target] > before[target]
    assert losses[-1] < losses[0]
    # a decision whose every legal action is best adds nothing to the loss
    tied = Demonstrations(
        {k: v[1:] for k, v in observations.items()}, np.array([target]), 1, best_sets=sets[1:]
    )
    assert clone(network, tied, epochs=1, batch_size=1, seed=0, log=None)[0] == pytest.approx(0.0, abs=1e-5)


@pytest.mark.slow  # the labelling runs in a worker process (torch loads there)
def test_look_ahead_value_labels_lie_on_the_expert_rollouts_states():
    from training.imitation import collect, demonstration_instances

    config = config_from_dict(
        {
            "init_bundle": BUNDLE,
            "curriculum": [{"family": "line", "min_agvs": 8, "max_agvs": 10, "window_slack": 1.0}],
            "imitation": {
                "instances": 1,
                "expert": "look_ahead_values",
                "expert_guard": "autoguard",
                "expert_prior": 4.0,
                "value_finishers": 1,
            },
        }
    )
    data = collect(config, log=None)
    assert data.best_sets is not None and data.priors is not None and len(data) > 0
    legal = data.observations["action_mask"].astype(bool)
    assert (legal.sum(axis=1) > 1).all()  # contested decisions only
    assert (data.best_sets <= legal).all() and data.best_sets.any(axis=1).all()
    assert data.best_sets[np.arange(len(data)), data.actions].all()
    # the first state is the instance's first contested decision (nothing chosen before it)
    instance = demonstration_instances(config)[0]
    encoder = Encoder(config.max_agvs)
    first = encoder.encode(_contested(instance, encoder))
    assert all(np.array_equal(first[key], data.observations[key][0]) for key in first)


def test_the_look_ahead_value_expert_needs_a_start_and_a_sensible_finisher_count():
    with pytest.raises(InputError, match="needs init_bundle"):
        config_from_dict({"imitation": {"expert": "look_ahead_values"}})
    with pytest.raises(InputError, match=r"imitation\.value_finishers"):
        config_from_dict({"imitation": {"value_finishers": 6}})


@pytest.mark.slow  # the labelling runs in a worker process (torch loads there)
def test_instances_without_a_contested_decision_are_refused_by_name():
    from training.imitation import collect

    config = config_from_dict(
        {
            "init_bundle": BUNDLE,
            "curriculum": [{"family": "line", "min_agvs": 1, "max_agvs": 1}],  # one AGV: never a choice
            "imitation": {"instances": 1, "expert": "look_ahead_values", "value_finishers": 0},
        }
    )
    with pytest.raises(InputError, match=r"imitation\.instances: no instance drawn has a contested decision"):
        collect(config, log=None)
