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
    # guarded, the tiny policy is never worse than FCFS, which keeps paper-7agv's windows
    result = rollout_result(load_instance("paper-7agv"), f"ppo:{tiny_bundle}@guard").checked()
    fcfs = rollout_result(load_instance("paper-7agv"), "rule:fcfs")
    assert result.status == "feasible" and result.schedule.violations() == []
    assert result.objective <= fcfs.objective + 1e-9
    checkpoints = list((tiny_bundle.parent / "checkpoints").glob("*.zip"))
    assert checkpoints, "checkpoints are written for --resume"


def test_loading_the_shipped_bundle_builds_no_optimizer():
    """Torch's Adam imports torch._dynamo (about 1 s a process); a loaded bundle only runs."""
    import subprocess
    import sys

    script = (
        "import sys; from agv_rl.policies.ppo import load_bundle; policy = load_bundle(); "
        "print('torch._dynamo' in sys.modules, type(policy.network.optimizer).__name__)"
    )
    found = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert found.stdout.split() == ["False", "InferenceOnly"]
    with pytest.raises(RuntimeError, match="for inference"):
        load_bundle().network.optimizer.step()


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


def test_a_checkpoint_is_written_as_a_bundle_that_reads_as_ppo(tiny_bundle, tmp_path, capsys):
    from training.checkpoint_bundle import main

    checkpoint = sorted((tiny_bundle.parent / "checkpoints").glob("*.zip"))[0]
    out = tmp_path / "checkpoint.safetensors"
    assert main(["training/configs/tiny.toml", str(checkpoint), str(out)]) == 0
    metadata = read_metadata(out)
    steps = int(checkpoint.stem.split("_")[1])
    assert metadata["training_steps"] == steps and metadata["config"]["name"] == "tiny"
    result = rollout_result(load_instance("paper-7agv"), f"ppo:{out}@guard").checked()
    assert result.status == "feasible"
    for argv in (
        ["training/configs/tiny.toml", str(tmp_path / "missing.zip"), str(out)],
        ["training/configs/tiny.toml", str(out), str(tmp_path / "again.safetensors")],  # not a zip
    ):
        with pytest.raises(SystemExit) as exited:
            main(argv)
        assert exited.value.code == 2
    assert "no such file" in capsys.readouterr().err


def test_resume_continues_from_a_checkpoint(tiny_bundle, tmp_path):
    checkpoint = sorted((tiny_bundle.parent / "checkpoints").glob("*.zip"))[-1]
    config = dataclasses.replace(
        load_config("training/configs/tiny.toml"), output_dir=str(tmp_path), total_timesteps=384
    )
    bundle = train(config, resume=checkpoint, progress_bar=False)
    log = json.loads((bundle.parent / "evaluations.json").read_text())["log"]
    assert log[-1]["steps"] >= 384
    assert read_metadata(bundle)["training_steps"] > 0


ATTENTION_DAGGER = {
    "ppo": {"pooling": "attention"},
    "imitation": {"trained": "attention", "expert": "guard_dagger"},
}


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
        ({"ppo": {"pooling": "sum"}}, "ppo.pooling"),
        ({"imitation": {"trained": "head"}}, "imitation.trained"),
        ({"imitation": {"trained": "attention"}}, "imitation.trained"),  # a network without attention
        (ATTENTION_DAGGER, "imitation.trained"),  # DAgger's rounds clone every weight
        ({"imitation": {"expert": "oracle"}}, "imitation.expert"),
        ({"imitation": {"expert": "rollout"}}, "imitation.expert"),  # no init_bundle to roll out
        ({"imitation": {"expert_samples": 0}}, "imitation.expert_samples"),
        ({"imitation": {"dagger_iterations": 0}}, "imitation.dagger_iterations"),
        ({"imitation": {"dagger_beta": 1.5}}, "imitation.dagger_beta"),
        ({"imitation": {"dagger_target": "fcfs"}}, "imitation.dagger_target"),
        ({"imitation": {"dagger_stages": [{"family": "maze"}]}}, "imitation.dagger_stages[0].family"),
        ({"imitation": {"dagger_stages": [{"max_agvs": 501}]}}, "imitation.dagger_stages[0].max_agvs"),
        ({"evaluation": {"samples": 0}}, "evaluation.samples"),
        ({"evaluation": {"samples": 8}}, "evaluation.samples"),  # a sampled read names its proposer
        ({"evaluation": {"proposer": "rule:fcfs@guard"}}, "evaluation.proposer"),  # not the network
        ({"evaluation": {"proposer": "ppo:other.safetensors"}}, "evaluation.proposer"),  # another one
        ({"evaluation": {"proposer": "ppo@learnedguard"}}, "evaluation.proposer"),  # no head in training
        ({"evaluation": {"proposer": "ppo@nowhere"}}, "evaluation.proposer"),
    ],
)
def test_bad_configs_name_the_field(data, field):
    with pytest.raises(InputError) as caught:
        config_from_dict(data)
    assert caught.value.field == field


def test_dagger_stages_may_exceed_the_envs_rows_and_curriculum_stages_may_not():
    large = {"family": "factory", "min_agvs": 40, "max_agvs": 200}
    config = config_from_dict({"imitation": {"dagger_stages": [large]}})
    assert config.imitation.dagger_stages[0].max_agvs == 200 > config.max_agvs
    with pytest.raises(InputError, match="max_agvs"):
        config_from_dict({"curriculum": [large]})


def test_the_shipped_configs_parse():
    from pathlib import Path

    for path in sorted(Path("training/configs").glob("*.toml")):
        config = load_config(path)
        assert config.total_timesteps > 0 and config.curriculum


def test_the_shipped_bundle_was_trained_by_the_shipped_config():
    shipped = read_metadata(Path("agv_rl/data/policies/zone-order-ppo.safetensors"))
    # read back as a config today: fields added since then take their defaults
    trained = config_from_dict(shipped["config"]).to_dict()
    assert trained == load_config("training/configs/bundled.toml").to_dict()


def test_the_behaviour_cloned_start_is_the_raw_config_under_the_guard_with_generated_validation():
    raw = load_config("training/configs/raw.toml")
    cloned = load_config("training/configs/bc-guarded.toml")
    assert cloned.guard and not raw.guard
    assert cloned.evaluation.instances == () and cloned.evaluation.generated > 0  # paper held out
    same = dataclasses.replace(
        cloned, guard=False, name=raw.name, output_dir=raw.output_dir, evaluation=raw.evaluation
    )
    assert same == raw
    start = read_metadata(Path("training/starts/zone-order-bc.safetensors"))
    assert start["training_steps"] == 0 and config_from_dict(start["config"]) == cloned  # new keys: defaults


def test_the_three_family_clone_saw_the_aisles_and_never_the_held_out_loop():
    from agv_rl.generators import generate

    path = "training/starts/zone-order-look-ahead-values-aisles.safetensors"
    start = read_metadata(Path(path))
    config = load_config("training/configs/look-ahead-values-aisles.toml")
    assert config_from_dict(start["config"]) == config  # written from this config's checkpoint
    stages = (*config.curriculum, *config.imitation.dagger_stages)
    assert {stage.family for stage in stages} == {"line", "factory", "aisles"}
    result = rollout_result(generate("aisles", 30, 11_500_000, window_slack=1), f"ppo:{path}").checked()
    assert result.status == "feasible"


def test_validation_yardsticks_are_matched_by_content(tmp_path):
    from training.train import validation_instances

    data = load_instance("paper-21agv").to_dict()
    data["agvs"][3]["release"] += 1  # still called paper-21agv, but another problem
    edited = tmp_path / "paper-21agv.json"
    edited.write_text(json.dumps(data))
    base = load_config("training/configs/tiny.toml")
    evaluation = dataclasses.replace(base.evaluation, instances=("paper-21agv", str(edited)), generated=0)
    pairs = validation_instances(dataclasses.replace(base, evaluation=evaluation))
    (original, published), (changed, yardstick) = pairs
    assert original.name == changed.name == "paper-21agv"
    assert published == 17.625
    # no published figure for the edited problem: FCFS's objective on it, as for generated ones
    assert yardstick == rollout_result(changed, "rule:fcfs").objective != 17.625


@pytest.mark.slow
def test_the_shipped_bundle_is_ppo_after_dagger_and_beats_its_start_on_validation():
    """The chain of bundled.toml's header: cloned start -> PPO -> DAgger on the guard -> PPO."""
    from training.train import score_policy, validation_instances

    shipped = read_metadata(Path("agv_rl/data/policies/zone-order-ppo.safetensors"))
    config = load_config("training/configs/bundled.toml")
    dagger = load_config("training/configs/dagger-guard-lr.toml")
    before = load_config("training/configs/ppo-fcfs-gain.toml")
    assert config.init_bundle == "training/starts/zone-order-dagger-guard.safetensors"
    assert dagger.imitation.expert == "guard_dagger"
    assert dagger.init_bundle == "training/starts/zone-order-ppo-fcfs-gain.safetensors"
    assert before.init_bundle == "training/starts/zone-order-bc.safetensors"
    assert shipped["training_steps"] > 0 and shipped["evaluation"]["actor_steps"] > 0
    # scored here on the config's validation instances, as training scores them
    validation = validation_instances(config)

    def score(path):
        model = dataclasses.make_dataclass("View", ["policy"])(load_bundle(path).network)
        return score_policy(model, config, 0, validation).mean_ratio

    assert score("agv_rl/data/policies/zone-order-ppo.safetensors") < score(config.init_bundle)


def test_validation_through_a_proposer_reads_the_network_as_that_proposer_reads_a_bundle():
    """``evaluation.proposer`` scores the network exactly as ``rollout_result`` with that name
    scores the same bundle: the prior, the guard and the best of ``samples``."""
    from agv_rl.generators import generate
    from training.train import score_policy

    instance = generate("factory", 24, 3, window_slack=1.0)
    fcfs = rollout_result(instance, "rule:fcfs").objective
    model = dataclasses.make_dataclass("View", ["policy"])(load_bundle(None).network)
    for proposer, samples in (("ppo@autoguard", 3), ("ppo-alone@lookguard", 1)):
        config = config_from_dict({"evaluation": {"proposer": proposer, "samples": samples}})
        scores = score_policy(model, config, 0, [(instance, fcfs)])
        expected = rollout_result(instance, proposer, samples=samples).checked()
        assert scores.objectives[instance.name] == pytest.approx(expected.objective)
        assert scores.ratios[instance.name] == pytest.approx(expected.objective / fcfs)


def test_ppo_with_the_rule_prior_samples_what_ppo_reads_its_bundle_with(tmp_path):
    """``ppo.rule_prior``: PPO's rollouts and updates (``evaluate_actions``) draw from the network
    with Smith's prior, exactly as ``WithRulePrior`` reads the network at inference, while SB3's
    ``predict`` path (``get_distribution``) and the numpy scorer read the network alone."""
    import numpy as np
    import torch
    from stable_baselines3.common.utils import obs_as_tensor

    from agv_rl.generators import generate
    from agv_rl.policies.ppo import PpoPolicy
    from agv_rl.policies.rule_prior import WithRulePrior
    from envs.zone_order import ZoneOrderEnv
    from training.config import stage_generator
    from training.train import new_model, stage_env

    base = load_config("training/configs/tiny.toml")
    config = dataclasses.replace(base, ppo=dataclasses.replace(base.ppo, rule_prior=True))
    model = new_model(config, stage_env(config, stage_generator(config.curriculum[0]), 0), tmp_path)
    assert model.policy.rule_prior == 4.0  # RULE_PRIOR_STRENGTH, as ppo reads a bundle
    view = PpoPolicy(model.policy, {"max_agvs": config.max_agvs}, "(training)")
    env = ZoneOrderEnv(generate("factory", 14, 2, window_slack=1.0), max_agvs=config.max_agvs)
    observation, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    apart = 0
    for _ in range(12):
        mask = env.action_masks()
        actions = np.flatnonzero(mask)
        batch = obs_as_tensor(
            {k: np.repeat(v[None], len(actions), axis=0) for k, v in observation.items()}, "cpu"
        )
        masks = np.repeat(mask[None], len(actions), axis=0)
        with torch.no_grad():
            _, log_prob, _ = model.policy.evaluate_actions(
                batch, torch.as_tensor(actions), action_masks=masks
            )
            alone = model.policy.get_distribution(batch, action_masks=masks).distribution.probs[0].numpy()
        with_prior = WithRulePrior(view).probabilities(observation, mask)
        assert np.allclose(np.exp(log_prob.numpy()), with_prior[actions], atol=1e-5)
        assert np.allclose(alone[actions], view.probabilities(observation, mask)[actions], atol=1e-5)
        apart += not np.allclose(with_prior, view.probabilities(observation, mask), atol=1e-3)
        observation, *_ = env.step(int(rng.choice(actions)))
    assert apart > 0  # the prior changed what PPO samples from


def test_the_raw_validation_read_drops_the_guard_and_the_proposer():
    from training.train import raw_config

    config = config_from_dict({"guard": True, "evaluation": {"proposer": "ppo@autoguard", "samples": 8}})
    raw = raw_config(config)
    assert not raw.guard and raw.evaluation.proposer == "" and raw.evaluation.samples == 1
    assert raw.evaluation.generated == config.evaluation.generated


@pytest.mark.slow  # two expert rollouts in worker processes (torch loads in each)
def test_expert_iteration_labels_are_the_guarded_best_rollouts_own_decisions():
    """Replaying the labels reproduces the expert's rollout: its actions on the states it visits."""
    from agv_rl.dispatch import DispatchProcess
    from agv_rl.encoding import Encoder
    from agv_rl.policies import make_policy, rollout
    from training.imitation import collect, demonstration_instances

    config = config_from_dict(
        {
            "init_bundle": "agv_rl/data/policies/zone-order-ppo.safetensors",
            "curriculum": [{"family": "line", "min_agvs": 6, "max_agvs": 10}],
            "imitation": {"instances": 2, "expert": "rollout", "expert_samples": 2},
        }
    )
    data = collect(config, log=None)
    assert data.instances == 2 and len(data) > 0
    encoder = Encoder(config.max_agvs)
    start = 0
    for instance in demonstration_instances(config):
        process = DispatchProcess(instance)
        while not process.done:
            assert data.observations["action_mask"][start][data.actions[start]] == 1  # a legal label
            encoder.apply(process, int(data.actions[start]))
            start += 1
        fcfs = rollout(make_policy("fcfs"), instance)  # the guarded expert is never worse than FCFS
        assert (process.window_excess, process.objective()) <= (fcfs.window_excess, fcfs.objective + 1e-9)
    assert start == len(data)


@pytest.mark.slow  # expert rollouts of 14 and 70 AGVs in worker processes
def test_expert_iteration_under_the_look_ahead_guard_labels_large_fleets_with_the_prior_as_inference_reads():
    """expert_guard = "lookguard" with Smith's prior and a stage beyond max_agvs: the labels replay
    the expert's best rollout (ppo@lookguard's own best of 2), pool by row count, and the prior
    in the cloning loss gives the very distribution the policy with the prior has at inference."""
    import numpy as np
    import torch

    from agv_rl.dispatch import DispatchProcess
    from agv_rl.policies.guard import RUNNER_UPS
    from agv_rl.policies.rule_prior import WithRulePrior
    from agv_rl.proposers import best_rollout
    from training.dagger import labelling_encoder
    from training.imitation import collect, demonstration_instances, expert_policy, log_distribution

    bundle = "agv_rl/data/policies/zone-order-ppo.safetensors"
    stages = [
        {"family": "line", "min_agvs": 14, "max_agvs": 14},
        {"family": "factory", "min_agvs": 70, "max_agvs": 70},
    ]
    config = config_from_dict(
        {
            "init_bundle": bundle,
            "imitation": {
                "instances": 2,
                "expert": "rollout",
                "expert_samples": 2,
                "expert_guard": "lookguard",
                "expert_prior": 4.0,
                "dagger_stages": stages,
            },
        }
    )
    groups = collect(config, log=None)
    assert [group.observations["agvs"].shape[1] for group in groups] == [64, 96]
    assert [group.instances for group in groups] == [1, 1]
    policy = expert_policy(bundle, 4.0)
    assert isinstance(policy, WithRulePrior) and policy.strength == 4.0
    for seed, (instance, group) in enumerate(zip(demonstration_instances(config), groups, strict=True)):
        expert = best_rollout(
            policy,
            instance,
            max_agvs=64,
            samples=2,
            seed=seed,
            guard=True,
            runner_ups=RUNNER_UPS,
            look_ahead=True,
        )
        encoder = labelling_encoder(instance, 64)
        process = DispatchProcess(instance)
        for action in group.actions:
            encoder.apply(process, int(action))
        assert process.done and process.objective() == pytest.approx(expert.objective)
        # the cloning loss's distribution, prior included, is the policy's at inference
        at = len(group) // 2
        observation = {key: values[at] for key, values in group.observations.items()}
        mask = observation["action_mask"].astype(bool)
        with torch.no_grad():
            tensors = {
                key: torch.as_tensor(values[at : at + 1]) for key, values in group.observations.items()
            }
            trained = log_distribution(
                policy.policy.network, tensors, mask[None], torch.as_tensor(group.priors[at : at + 1])
            )
        assert np.allclose(np.exp(trained.numpy()[0]), policy.probabilities(observation, mask), atol=1e-5)


def test_an_unknown_expert_guard_or_a_negative_prior_is_refused_by_name():
    for table, field in (
        ({"expert_guard": "rankguard"}, "imitation.expert_guard"),
        ({"expert_prior": -1.0}, "imitation.expert_prior"),
    ):
        with pytest.raises(InputError, match=field):
            config_from_dict({"imitation": table})


@pytest.mark.slow  # sampled rollouts in a worker process
def test_a_shared_baseline_iteration_writes_a_loadable_bundle_and_learns_nothing_from_equal_costs(tmp_path):
    import numpy as np
    import torch

    from agv_rl.generators import generate
    from agv_rl.policies.ppo import load_bundle
    from training.shared_baseline import SampledRollout, _policy, loss, main, sampled_rollouts

    tiny = ["--iterations", "1", "--instances", "2", "--samples", "3", "--agvs", "24", "30", "--workers", "1"]
    main([*tiny, "--out", str(tmp_path)])
    trained = load_bundle(tmp_path / "policy.safetensors")
    assert (tmp_path / "iteration-1.pt").is_file() and trained.metadata["config"][
        "name"
    ] == "zone-order-shared-baseline"
    policy = _policy(None, None)
    rollouts = sampled_rollouts(policy, generate("factory", 26, 9, window_slack=1.0), 3, seed=1)
    assert all(len(r.steps) > 0 for r in rollouts)
    same = [SampledRollout(0.0, 10.0, rollouts[0].steps)] * 2
    assert not loss(policy.policy.network, same).requires_grad  # one cost: no advantage, no step
    costs = [SampledRollout(0.0, 10.0, rollouts[0].steps), SampledRollout(0.0, 11.0, rollouts[1].steps)]
    assert loss(policy.policy.network, costs).requires_grad and torch.isfinite(
        loss(policy.policy.network, costs)
    )
    assert np.isfinite(rollouts[0].cost)


def test_the_shared_baseline_refuses_a_single_sample_by_name(capsys):
    from training.shared_baseline import main

    with pytest.raises(SystemExit) as stopped:
        main(["--samples", "1"])
    assert stopped.value.code == 2 and "--samples" in capsys.readouterr().err
