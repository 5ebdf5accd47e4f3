"""Training configs, a tiny training run, and policy bundles."""

import dataclasses
import json
from pathlib import Path

import pytest
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError
from agv_rl.policies.ppo import IncompatibleBundle, load_bundle, read_metadata
from agv_rl.proposers import rollout_result
from training.config import config_from_dict, load_config
from training.train import train


@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    config = dataclasses.replace(load_config("training/configs/tiny.toml"), output_dir=str(out))
    return train(config, progress_bar=False)


def test_a_tiny_training_run_gives_a_loadable_bundle(tiny_bundle):
    policy = load_bundle(tiny_bundle)
    log = json.loads((tiny_bundle.parent / "evaluations.json").read_text())["log"]
    assert log[-1]["steps"] >= 256  # the whole budget ran, and the final policy was scored
    # the bundle holds the best-scored policy, and says when it was taken
    assert policy.metadata["training_steps"] in {entry["steps"] for entry in log}
    assert policy.metadata["config"]["name"] == "tiny"
    evaluation = policy.metadata["evaluation"]
    names = set(evaluation["objectives"])
    assert {"paper-4agv", "paper-7agv"} <= names
    assert len([n for n in names if n.startswith("line-")]) == 2  # generated validation instances
    result = rollout_result(load_instance("paper-7agv"), f"ppo:{tiny_bundle}").checked()
    assert result.status in ("feasible", "infeasible")
    if result.schedule is not None:
        assert result.schedule.violations() == []
    checkpoints = list((tiny_bundle.parent / "checkpoints").glob("*.zip"))
    assert checkpoints, "checkpoints are written for --resume"


def test_bundles_with_another_observation_spec_are_refused(tiny_bundle, tmp_path):
    tensors = load_file(str(tiny_bundle))
    with safe_open(str(tiny_bundle), framework="pt") as handle:
        metadata = dict(handle.metadata())
    spec = json.loads(metadata["observation_spec"])
    spec["agv_features"] = [*spec["agv_features"][:-1], "something_else"]
    metadata["observation_spec"] = json.dumps(spec)
    changed = tmp_path / "changed.safetensors"
    save_file(tensors, str(changed), metadata=metadata)
    with pytest.raises(IncompatibleBundle, match=r"observation 'agv_features'.*retrain"):
        load_bundle(changed)


def test_non_bundles_are_refused(tmp_path):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a bundle")
    with pytest.raises(IncompatibleBundle, match="not a policy bundle"):
        read_metadata(junk)
    with pytest.raises(InputError, match="no such policy bundle"):
        load_bundle(tmp_path / "missing.safetensors")


def test_resume_continues_from_a_checkpoint(tiny_bundle, tmp_path):
    checkpoint = sorted((tiny_bundle.parent / "checkpoints").glob("*.zip"))[-1]
    config = dataclasses.replace(
        load_config("training/configs/tiny.toml"), output_dir=str(tmp_path), total_timesteps=384
    )
    bundle = train(config, resume=checkpoint, progress_bar=False)
    log = json.loads((bundle.parent / "evaluations.json").read_text())["log"]
    assert log[-1]["steps"] >= 384
    assert read_metadata(bundle)["training_steps"] > 0


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"total_timesteps": "many"}, "total_timesteps"),
        ({"ppo": {"learning_rat": 0.1}}, "ppo.learning_rat"),
        ({"curriculum": [{"family": "maze"}]}, "curriculum[0].family"),
        ({"curriculum": [{"min_agvs": 9, "max_agvs": 3}]}, "curriculum[0].max_agvs"),
        ({"n_envs": 0}, "n_envs"),
        ({"evaluation": {"instances": "paper-7agv"}}, "evaluation.instances"),
        ({"evaluation": {"generated_agvs": [5]}}, "evaluation.generated_agvs"),
        ({"window_penalty": -1.0}, "window_penalty"),
        ({"guard": "yes"}, "guard"),
    ],
)
def test_bad_configs_name_the_field(data, field):
    with pytest.raises(InputError) as caught:
        config_from_dict(data)
    assert caught.value.field == field


def test_the_shipped_configs_parse():
    from pathlib import Path

    for path in sorted(Path("training/configs").glob("*.toml")):
        config = load_config(path)
        assert config.total_timesteps > 0 and config.curriculum


def test_the_shipped_bundle_was_trained_by_the_shipped_config():
    shipped = read_metadata(Path("agv_rl/data/policies/zone-order-ppo.safetensors"))
    assert shipped["config"] == load_config("training/configs/bundled.toml").to_dict()


def test_the_shipped_config_is_the_raw_one_under_the_guard_with_generated_validation():
    raw = load_config("training/configs/raw.toml")
    shipped = load_config("training/configs/bundled.toml")
    assert shipped.guard and not raw.guard
    assert shipped.evaluation.instances == () and shipped.evaluation.generated > 0  # paper held out
    same = dataclasses.replace(
        shipped, guard=False, name=raw.name, output_dir=raw.output_dir, evaluation=raw.evaluation
    )
    assert same == raw


@pytest.mark.slow
def test_ppo_from_a_bundle_refits_the_critic_first_and_records_explained_variance(tmp_path):
    from safetensors.torch import load_file

    start = "training/starts/zone-order-bc.safetensors"
    config = config_from_dict(
        {
            "name": "from-bundle",
            "n_envs": 1,
            "total_timesteps": 192,
            "critic_warmup_steps": 128,
            "init_bundle": start,
            "reward": "fcfs_gain",
            "guard": True,
            "mix_stages": True,
            "output_dir": str(tmp_path),
            "checkpoint_every_steps": 1000,
            "curriculum": [
                {"family": "line", "min_agvs": 4, "max_agvs": 6},
                {"family": "factory", "min_agvs": 4, "max_agvs": 6, "window_slack": 1.0},
            ],
            "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "critic_globals": True},
            "evaluation": {"every_steps": 128, "instances": [], "generated": 2, "generated_agvs": [4, 6]},
        }
    )
    bundle = train(config, progress_bar=False)
    report = json.loads((tmp_path / "evaluations.json").read_text())
    first, after_warmup = report["log"][0], report["log"][1]
    assert first["steps"] == 0 and first["start"] == start and first["actor_steps"] == 0
    # the actor is frozen while the critic warms up: the same greedy choices, the same scores
    assert after_warmup["steps"] == 128 and after_warmup["objectives"] == first["objectives"]
    assert report["explained_variance"]["updates"] >= 2
    assert all(-1e9 < h["explained_variance"] <= 1 for h in report["explained_variance_history"])
    metadata = read_metadata(bundle)
    assert metadata["network"]["critic_globals"] is True
    loaded, source = load_file(str(bundle)), load_file(start)
    if metadata["training_steps"] == 0:  # nothing beat the start: the bundle is the start's actor
        assert (
            loaded["features_extractor.candidate_net.0.weight"]
            == source["features_extractor.candidate_net.0.weight"]
        ).all()
    rollout_result(load_instance("paper-7agv"), f"ppo:{bundle}").checked()


def test_new_config_fields_are_checked():
    with pytest.raises(InputError) as error:
        config_from_dict({"reward": "profit"})
    assert error.value.field == "reward"
    with pytest.raises(InputError) as error:
        config_from_dict({"init_bundle": "no/such.safetensors"})
    assert error.value.field == "init_bundle"
    assert (
        config_from_dict({"curriculum": [{"family": "loop", "window_slack": 0.5}]}).curriculum[0].family
        == "loop"
    )
