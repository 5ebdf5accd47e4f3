"""The learned guard (agv_rl/policies/learned_guard.py) and its training (training/learned_guard.py)."""

import json

import numpy as np
import pytest
import torch

from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.policies.ppo import IncompatibleBundle, bundled_policy_path, load_bundle, save_learned_guard
from agv_rl.proposers import propose, rollout_result
from tests.conftest import random_walk_observations
from training.learned_guard import load, new_head

HEADLESS = "training/starts/zone-order-ppo-fcfs-gain.safetensors"  # a bundle without a learned guard


@pytest.fixture(scope="module")
def guarded_bundle(tmp_path_factory):
    """The shipped bundle with an untrained learned guard (seeded weights), threshold 0.5."""
    shipped = load_bundle()
    torch.manual_seed(0)
    head = new_head(shipped, 16)
    path = tmp_path_factory.mktemp("bundle") / "with-guard.safetensors"
    save_learned_guard(bundled_policy_path(), head, {"hidden": 16, "threshold": 0.5}, path)
    return path, head


def test_a_bundle_with_a_learned_guard_keeps_its_policy_and_masks_what_the_head_refuses(guarded_bundle):
    path, head = guarded_bundle
    shipped, loaded = load_bundle(), load_bundle(path)
    assert loaded.learned_guard is not None and loaded.learned_guard_threshold == 0.5
    assert load_bundle(HEADLESS).learned_guard is None
    instance = generate("factory", 70, 4, window_slack=1.0)
    refused = 0
    for observation in random_walk_observations(instance, shipped, 60):
        mask = observation["action_mask"].astype(bool)
        plain = loaded.probabilities(observation, mask)
        assert np.array_equal(plain, shipped.probabilities(observation, mask))  # the policy unchanged
        found = int(np.count_nonzero(observation["candidates"][:, 0]))
        with torch.no_grad():
            features = shipped.network.pi_features_extractor(
                {
                    k: torch.as_tensor(observation[k][:found] if k == "candidates" else observation[k])[None]
                    for k in ("agvs", "candidates", "globals")
                }
            )
            logits = head(
                torch.as_tensor(observation["candidates"][:found])[None],
                features[..., -shipped.network.mlp_extractor.context :],
            )[0].numpy()
        expected = mask.copy()
        expected[1:found] &= logits[1:found] > 0.5
        expected[-1] &= logits[found] > 0.5
        masked = loaded.probabilities(observation, mask, learned_guard=True)
        assert np.array_equal(masked > 0, expected & (plain > 0)) and expected[0]  # FCFS's stands
        assert np.isclose(masked.sum(), 1.0)
        refused += int((mask & ~expected).sum())
    assert refused > 0  # the untrained head does refuse some


def test_learnedguard_names_a_proposer_and_needs_a_bundle_that_has_one(guarded_bundle):
    path, _ = guarded_bundle
    instance = generate("line", 30, 2, window_slack=1.0)
    result = rollout_result(instance, f"ppo:{path}@learnedguard")
    assert result.status in ("feasible", "infeasible")
    if result.schedule is not None:
        assert not result.schedule.violations()
    with pytest.raises(InputError) as missing:
        propose(f"ppo:{HEADLESS}@learnedguard", instance)
    assert missing.value.field == "policy" and "learned guard" in missing.value.problem
    with pytest.raises(InputError) as rule:
        propose("rule:fcfs@learnedguard", instance)
    assert rule.value.field == "warm_start"


def test_a_bundle_with_foreign_tensors_is_refused(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(bundled_policy_path()), framework="pt") as handle:
        metadata = handle.metadata()
        tensors = {key: handle.get_tensor(key) for key in handle.keys()}  # noqa: SIM118
    tensors["stray.weight"] = torch.zeros(2)
    path = tmp_path / "stray.safetensors"
    save_file(tensors, str(path), metadata=metadata)
    with pytest.raises(IncompatibleBundle, match=r"stray\.weight"):
        load_bundle(path)


@pytest.mark.parametrize(
    ("text", "field"),
    [("rounds = 0", "rounds"), ("learning_rate = -1.0", "learning_rate"), ("colour = 1", "colour")],
)
def test_bad_learned_guard_configs_name_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(InputError) as caught:
        load(path)
    assert caught.value.field == field


@pytest.mark.slow  # worker processes load torch; a few seconds of rollouts
def test_a_tiny_learned_guard_run_writes_each_rounds_bundle_with_its_log(tmp_path):
    from training.learned_guard import run

    config_path = tmp_path / "tiny.toml"
    output = tmp_path / "guard.safetensors"
    config_path.write_text(
        f'output = "{output}"\nrounds = 2\ninstances = 2\nepochs = 2\n'
        'validation_config = "training/configs/tiny.toml"\n'
        '[[stages]]\nfamily = "factory"\nmin_agvs = 8\nmax_agvs = 12\nwindow_slack = 1.0\n'
    )
    written = run(load(config_path))
    assert written == output and (tmp_path / "guard-round-1.safetensors").is_file()
    policy = load_bundle(output)
    settings = json.loads(policy.metadata["learned_guard"])
    assert [entry["round"] for entry in settings["log"]] == [1, 2]
    first = settings["log"][0]
    assert 0 < first["refused"] <= first["legal_beyond_fcfs"] and first["states"] > 0
    assert first["validation"]["instances"] == 4
    assert policy.learned_guard is not None and policy.learned_guard_threshold == settings["threshold"]


def test_the_shipped_bundle_carries_its_learned_guard_and_it_keeps_windows_its_network_breaks_raw():
    from agv_rl.policies.base import rollout

    shipped = load_bundle()
    assert shipped.learned_guard is not None and shipped.learned_guard_threshold == 1.0
    instance = generate("line", 120, 4, window_slack=1.0)
    # raw, the bundle's own network breaks a window here (ppo@raw runs its raw actor instead)
    assert rollout(shipped, instance, max_agvs=shipped.max_agvs).window_excess > 0
    learned = rollout_result(instance, "ppo@learnedguard")
    assert learned.status == "feasible" and not learned.schedule.violations()


def test_the_shipped_learned_guard_configs_parse():
    from pathlib import Path

    paths = sorted(Path("training/configs/learned-guard").glob("*.toml"))
    assert len(paths) >= 2
    for path in paths:
        config = load(path)
        assert config.rounds >= 1 and config.stages
