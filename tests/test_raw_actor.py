"""A bundle's raw actor (agv_rl/policies/ppo.py: what ``ppo@raw`` runs) and the ``mean_max``
network it may be (agv_rl/policies/network.py)."""

import json

import numpy as np
import pytest
import torch

from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.policies.network import widened
from agv_rl.policies.ppo import (
    _network,
    bundled_policy_path,
    load_bundle,
    save_bundle,
    save_learned_guard,
    save_raw_actor,
)
from agv_rl.policies.rule_prior import WithRulePrior
from agv_rl.proposers import _ppo, resolve, rollout_result
from tests.conftest import random_walk_observations
from training.learned_guard import new_head

OTHER = "training/starts/zone-order-ppo-fcfs-gain.safetensors"  # another network of the same inputs


def _same_policy(first, second, instance, count=40):
    for observation in random_walk_observations(instance, first, count):
        mask = observation["action_mask"].astype(bool)
        if not np.allclose(
            first.probabilities(observation, mask), second.probabilities(observation, mask), atol=1e-5
        ):
            return False
    return True


@pytest.fixture(scope="module")
def widened_bundle(tmp_path_factory):
    """The shipped network widened to ``mean_max``, its new weights seeded at random."""
    shipped = load_bundle()
    settings = {**shipped.metadata["network"], "pooling": "mean_max"}
    torch.manual_seed(0)
    wide = _network(settings, shipped.max_agvs)  # as load_bundle builds it, untrained
    narrow = {k: v for k, v in shipped.network.state_dict().items() if "value_net" not in k}
    missing, unexpected = wide.load_state_dict(widened(narrow, wide.state_dict()), strict=False)
    assert not unexpected and all("candidate_embedding" in k or "value_net" in k for k in missing)
    path = tmp_path_factory.mktemp("wide") / "wide.safetensors"
    save_bundle(
        wide,
        path,
        max_agvs=shipped.max_agvs,
        network=settings,
        config={},
        training_steps=0,
        evaluation={},
    )
    return path


def test_a_widened_network_is_the_same_policy_until_it_is_trained(widened_bundle):
    shipped, wide = load_bundle(), load_bundle(widened_bundle)
    assert wide.metadata["network"]["pooling"] == "mean_max"
    assert wide.network.mlp_extractor.context == shipped.network.mlp_extractor.context + 2 * 64
    instance = generate("factory", 30, 2, window_slack=1.0)
    assert _same_policy(shipped, wide, instance)
    # the new columns are read once they have weight: the policy changes
    first_layer = wide.network.features_extractor.candidate_net[0].weight
    with torch.no_grad():
        first_layer[:, -64:] = 1.0
    assert not _same_policy(shipped, wide, instance)


def test_a_bundle_with_a_raw_actor_runs_it_raw_and_its_own_network_under_every_guard(tmp_path):
    path = save_raw_actor(bundled_policy_path(), OTHER, {"source": OTHER}, tmp_path / "with-raw.safetensors")
    bundle, other, shipped = load_bundle(path), load_bundle(OTHER), load_bundle()
    assert bundle.raw_actor is not None and load_bundle(OTHER).raw_actor is None
    assert bundle.learned_guard is not None  # the shipped bundle's learned guard came along
    instance = generate("line", 25, 3, window_slack=1.0)
    assert _same_policy(bundle.raw_actor, other, instance)
    assert _same_policy(bundle, shipped, instance)
    assert not _same_policy(other, shipped, instance)
    for spec in (f"ppo:{path}@raw", f"ppo-alone:{path}@raw"):
        assert resolve(spec)[0] is _ppo(str(path)).raw_actor
    guarded, _ = resolve(f"ppo:{path}@rankguard")
    assert isinstance(guarded, WithRulePrior) and guarded.policy is _ppo(str(path))
    for spec in (f"ppo-alone:{path}@guard", f"ppo:{path}@learnedguard", f"ppo-alone:{path}@autoguard"):
        assert resolve(spec)[0] is _ppo(str(path))
    raw = rollout_result(instance, f"ppo-alone:{path}@raw")
    assert raw.objective == rollout_result(instance, f"ppo-alone:{OTHER}@raw").objective


def test_a_learned_guard_saved_onto_a_bundle_keeps_its_raw_actor(tmp_path):
    with_raw = save_raw_actor(bundled_policy_path(), OTHER, {}, tmp_path / "with-raw.safetensors")
    torch.manual_seed(0)
    head = new_head(load_bundle(), 16)
    both = save_learned_guard(with_raw, head, {"hidden": 16, "threshold": 0.5}, tmp_path / "both.safetensors")
    loaded = load_bundle(both)
    assert loaded.raw_actor is not None and loaded.learned_guard is not None
    assert loaded.learned_guard_threshold == 0.5
    again = save_raw_actor(both, bundled_policy_path(), {}, tmp_path / "again.safetensors")  # replaces it
    instance = generate("factory", 20, 1, window_slack=1.0)
    assert _same_policy(load_bundle(again).raw_actor, load_bundle(), instance)


def test_a_raw_actor_of_other_rows_is_refused_by_name(tmp_path):
    shipped = load_bundle()
    other_rows = tmp_path / "rows.safetensors"
    save_bundle(
        shipped.network,
        other_rows,
        max_agvs=32,
        network=shipped.metadata["network"],
        config={},
        training_steps=0,
        evaluation={},
    )
    with pytest.raises(InputError, match=r"raw.*max_agvs 32"):
        save_raw_actor(bundled_policy_path(), other_rows, {}, tmp_path / "out.safetensors")


def test_the_raw_actor_script_writes_a_bundle_and_refuses_a_missing_one_in_one_line(tmp_path, capsys):
    from training.raw_actor import main

    out = tmp_path / "with-raw.safetensors"
    main(["--raw", OTHER, "--source", "a test", "--out", str(out)])
    loaded = load_bundle(out)
    assert loaded.raw_actor is not None
    assert json.loads(loaded.metadata["raw_actor"])["source"] == "a test"
    with pytest.raises(SystemExit) as caught:
        main(["--raw", str(tmp_path / "missing.safetensors"), "--source", "x", "--out", str(out)])
    assert caught.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "error: raw: no such policy bundle" in error


def test_the_shipped_raw_actor_keeps_the_windows_its_guarded_network_breaks_raw():
    from agv_rl.policies.base import rollout

    shipped = load_bundle()
    assert shipped.raw_actor is not None and shipped.learned_guard is not None
    settings = json.loads(shipped.metadata["raw_actor"])
    assert settings["network"]["pooling"] == "mean" and settings["first_come_weight"] == 6.0
    assert shipped.raw_actor.first_come_weight == 6.0 and shipped.first_come_weight == 1.0
    instance = generate("line", 120, 4, window_slack=1.0)
    assert rollout(shipped, instance, max_agvs=shipped.max_agvs).window_excess > 0  # its own network
    raw = rollout_result(instance, "ppo@raw")
    assert raw.status == "feasible" and not raw.schedule.violations()


def test_a_first_come_weight_makes_fcfs_choice_that_much_more_likely_and_greedy_follows_it(tmp_path):
    plain = load_bundle(save_raw_actor(bundled_policy_path(), OTHER, {}, tmp_path / "plain.safetensors"))
    weighted_path = save_raw_actor(
        bundled_policy_path(), OTHER, {}, tmp_path / "w.safetensors", first_come_weight=6.0
    )
    weighted = load_bundle(weighted_path).raw_actor
    assert plain.raw_actor.first_come_weight == 1.0 and weighted.first_come_weight == 6.0
    instance = generate("factory", 40, 3, window_slack=1.0)
    flipped = 0
    for observation in random_walk_observations(instance, weighted, 60):
        mask = observation["action_mask"].astype(bool)
        before, after = (
            plain.raw_actor.probabilities(observation, mask),
            weighted.probabilities(observation, mask),
        )
        assert after.sum() == pytest.approx(1.0) and np.array_equal(after > 0, before > 0)
        others = np.flatnonzero(mask)[1:] if mask[0] else []
        for action in others:  # odds against FCFS's choice six times as long
            assert after[0] / after[action] == pytest.approx(6.0 * before[0] / before[action], rel=1e-4)
        action, _ = weighted.predict(observation, action_masks=mask)
        assert action == int(np.argmax(after))
        flipped += int(np.argmax(before)) != action
    assert flipped > 0  # the weight changes some greedy choices here
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(InputError) as caught:
            save_raw_actor(
                bundled_policy_path(), OTHER, {}, tmp_path / "bad.safetensors", first_come_weight=bad
            )
        assert caught.value.field == "first_come_weight"
