"""DAgger on the first-come guard (training/dagger.py): the labels and the states they are on."""

import dataclasses
import json

import numpy as np
import pytest

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.generators import generate
from agv_rl.policies import rollout
from agv_rl.policies.guard import FirstComeGuard
from agv_rl.policies.ppo import load_bundle
from training.config import load_config
from training.dagger import label_rollout


@pytest.fixture(scope="module")
def learner():
    # the bundle DAgger started from (learner before it), whose raw network breaks windows here
    return load_bundle("training/starts/zone-order-ppo-fcfs-gain.safetensors")


@pytest.fixture(scope="module")
def tight():
    # 12 AGVs on which that network, raw, breaks a window, and the guard overrules it 8 times
    return generate("factory", 12, 5, window_slack=1.0)


def test_labels_are_the_guards_verdict_on_the_raw_choice_along_the_raw_rollout(learner, tight):
    encoder = Encoder(64)
    labelled = label_rollout(learner, tight, encoder)
    process = DispatchProcess(tight)
    for index, label in enumerate(labelled.labels):
        observation = encoder.encode(process)
        for key, table in observation.items():
            assert np.array_equal(labelled.observations[key][index], table)
        mask = observation["action_mask"].astype(bool)
        raw = int(np.argmax(learner.probabilities(observation, mask)))  # greedy network choice
        assert labelled.raw[index] == raw
        # a fresh guard at this very state: its standing completion is this state's FCFS one
        assert label == FirstComeGuard(process, encoder).vet(process, raw)
        assert labelled.followed[index] == raw  # the rollout stays the learner's own
        encoder.apply(process, raw)
    assert process.done and len(labelled.labels) == len(labelled.raw)
    assert labelled.window_excess == process.window_excess > 0  # raw, it breaks a window here
    assert labelled.overruled > 0 and set(labelled.labels[labelled.labels != labelled.raw]) == {0}


def test_with_beta_one_the_rollout_is_the_guarded_one(learner, tight):
    labelled = label_rollout(learner, tight, Encoder(64), beta=1.0, beta_rng=np.random.default_rng(0))
    guarded = rollout(learner, tight, max_agvs=64, guard=True)
    assert tuple(labelled.followed) == tuple(labelled.labels) == guarded.actions
    assert labelled.window_excess == guarded.window_excess == 0


def test_a_sampled_rollout_is_labelled_with_the_guards_verdict_on_the_greedy_choice(learner, tight):
    encoder = Encoder(64)
    labelled = label_rollout(learner, tight, encoder, rng=np.random.default_rng(3))
    process = DispatchProcess(tight)
    for index, label in enumerate(labelled.labels):
        observation = encoder.encode(process)
        greedy = int(np.argmax(learner.probabilities(observation, observation["action_mask"].astype(bool))))
        assert labelled.raw[index] == greedy
        assert label == FirstComeGuard(process, encoder).vet(process, greedy)
        encoder.apply(process, int(labelled.followed[index]))  # the sample, whatever the guard says
    assert process.done
    assert not np.array_equal(labelled.followed, labelled.raw)  # it did leave the greedy path
    again = label_rollout(learner, tight, encoder, rng=np.random.default_rng(3))  # seeded
    assert np.array_equal(again.followed, labelled.followed) and np.array_equal(again.labels, labelled.labels)


@pytest.mark.slow  # worker processes load torch; a few seconds of rollouts and cloning
def test_a_tiny_dagger_run_writes_every_rounds_bundle_with_its_scores(tmp_path):
    from agv_rl.policies.ppo import read_metadata
    from training.train import train

    base = load_config("training/configs/tiny.toml")
    config = dataclasses.replace(
        base,
        output_dir=str(tmp_path),
        total_timesteps=64,
        critic_warmup_steps=64,
        init_bundle="agv_rl/data/policies/zone-order-ppo.safetensors",
        guard=True,
        ppo=dataclasses.replace(base.ppo, critic_globals=True),
        imitation=dataclasses.replace(
            base.imitation, instances=2, expert="guard_dagger", expert_samples=2, dagger_iterations=2
        ),
    )
    train(config, progress_bar=False)
    log = json.loads((tmp_path / "evaluations.json").read_text())["log"]
    rounds = [entry for entry in log if "dagger_round" in entry]
    assert [entry["dagger_round"] for entry in rounds] == [1, 2]
    assert all(entry["rollouts"]["rollouts"] == 4 for entry in rounds)  # 2 instances x (greedy + 1)
    for index in range(3):
        metadata = read_metadata(tmp_path / f"dagger-{index}.safetensors")
        assert metadata["evaluation"]["dagger_round"] == index
        assert 0 <= metadata["evaluation"]["raw_windows_kept"] <= 4  # 2 paper + 2 generated


def test_with_alternatives_an_overruled_choice_is_labelled_with_the_first_runner_up_that_stands(learner):
    instance = generate("factory", 10, 0, window_slack=1.0)  # one overruled choice has such a runner-up
    encoder = Encoder(64)
    labelled = label_rollout(learner, instance, encoder, alternatives=2)
    process = DispatchProcess(instance)
    runner_ups = 0
    for index, label in enumerate(labelled.labels):
        observation = encoder.encode(process)
        probabilities = learner.probabilities(observation, observation["action_mask"].astype(bool))
        ranked = [int(a) for a in np.argsort(-probabilities, kind="stable") if probabilities[a] > 0]
        expected = 0
        for action in ranked[:3]:  # the greedy choice, then two runner-ups, each vetted afresh
            if action == 0 or FirstComeGuard(process, encoder).vet(process, action) == action:
                expected = action
                break
        assert label == expected
        runner_ups += label not in (0, ranked[0])
        encoder.apply(process, int(labelled.followed[index]))
    assert process.done and runner_ups > 0  # some overruled choice had a runner-up that stands


def test_log_probabilities_of_any_row_count_match_sb3s_and_ignore_padding_rows(learner):
    import torch

    from training.dagger import labelling_encoder
    from training.imitation import log_probabilities

    small = generate("factory", 12, 5, window_slack=1.0)
    labelled = label_rollout(learner, small, Encoder(64))
    padded = label_rollout(learner, small, Encoder(96, scale_agvs=64))
    wait64, wait96 = Encoder(64).wait_action, Encoder(96).wait_action
    assert np.array_equal(np.where(labelled.labels == wait64, wait96, labelled.labels), padded.labels)
    as_tensors = lambda rows: {k: torch.as_tensor(v) for k, v in rows.observations.items()}  # noqa: E731
    masks64 = labelled.observations["action_mask"].astype(bool)
    with torch.no_grad():
        sb3 = log_probabilities(
            learner.network, as_tensors(labelled), torch.as_tensor(labelled.labels), masks64
        )
        _, direct, _ = learner.network.evaluate_actions(
            as_tensors(labelled), torch.as_tensor(labelled.labels), action_masks=masks64
        )
        wide = log_probabilities(
            learner.network,
            as_tensors(padded),
            torch.as_tensor(padded.labels),
            padded.observations["action_mask"].astype(bool),
        )
    assert torch.equal(sb3, direct)  # the env's rows: SB3's own path
    assert torch.allclose(wide, sb3, atol=1e-5)  # 96 rows: the network directly, same values
    large = generate("line", 70, 1, window_slack=1.0)
    assert labelling_encoder(large, 64) == Encoder(96, scale_agvs=70)  # counts as inference scales them
    assert labelling_encoder(small, 64) == Encoder(64)  # the encoder of every earlier DAgger run


def test_labels_of_several_row_counts_pool_by_rows_and_clone_in_one_run(learner, tight):
    import torch

    from training.dagger import pooled
    from training.imitation import clone, log_probabilities

    network = load_bundle("training/starts/zone-order-ppo-fcfs-gain.safetensors").network  # a fresh copy
    large = generate("line", 70, 1, window_slack=1.0)
    rollouts = [
        label_rollout(learner, tight, Encoder(64)),
        label_rollout(learner, large, Encoder(96, scale_agvs=64)),
    ]
    groups = pooled(rollouts)
    assert [g.observations["agvs"].shape[1] for g in groups] == [64, 96]
    assert [len(g) for g in groups] == [len(r.labels) for r in rollouts]

    def losses() -> list[float]:
        with torch.no_grad():
            return [
                -float(
                    log_probabilities(
                        network,
                        {k: torch.as_tensor(v) for k, v in g.observations.items()},
                        torch.as_tensor(g.actions),
                        g.observations["action_mask"].astype(bool),
                    ).mean()
                )
                for g in groups
            ]

    before = losses()
    network.optimizer = torch.optim.Adam(network.parameters(), lr=3e-4)
    clone(network, groups, epochs=10, batch_size=64, seed=0, log=None)
    after = losses()
    assert all(a < b for a, b in zip(after, before, strict=True)), (before, after)  # both shapes taught


def test_standing_targets_are_the_networks_distribution_cut_to_the_actions_that_stand(learner, tight):
    encoder = Encoder(64)
    labelled = label_rollout(learner, tight, encoder, standing_targets=True)
    assert labelled.targets is not None and len(labelled.targets) == len(labelled.labels)
    process = DispatchProcess(tight)
    cut = 0
    for index, target in enumerate(labelled.targets):
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        probabilities = learner.probabilities(observation, mask)
        stands = np.zeros(len(mask), dtype=bool)
        for action in np.flatnonzero(mask):  # each vetted by a fresh guard at this very state
            fresh = FirstComeGuard(process, encoder)
            stands[action] = action == 0 or fresh.vet(process, int(action)) == action
        expected = np.where(stands, probabilities, 0.0)
        assert np.allclose(target, expected / expected.sum(), atol=1e-6)
        assert target[labelled.labels[index]] > 0 or probabilities[labelled.labels[index]] == 0
        cut += bool(np.any(mask & ~stands))
        encoder.apply(process, int(labelled.followed[index]))
    assert process.done and cut > 0  # some state had a legal action the guard would refuse
    plain = label_rollout(learner, tight, encoder)  # the targets change nothing else
    assert np.array_equal(plain.labels, labelled.labels) and plain.targets is None


def test_vetting_whether_an_action_would_stand_leaves_the_guard_as_it_was(learner, tight):
    encoder = Encoder(64)
    process = DispatchProcess(tight)
    guard = FirstComeGuard(process, encoder)
    while not process.done and len(process.decision.candidates) < 2:
        encoder.apply(process, 0)
    standing = guard.standing
    verdicts = [guard.would_stand(process, a) for a in range(len(process.decision.candidates))]
    assert guard.standing is standing and verdicts[0]
    assert verdicts == [FirstComeGuard(process, encoder).vet(process, a) == a for a in range(len(verdicts))]


def test_cloning_to_standing_targets_moves_the_mass_onto_the_actions_that_stand(learner, tight):
    import torch

    from training.dagger import pooled
    from training.imitation import clone, log_distribution

    network = load_bundle("training/starts/zone-order-ppo-fcfs-gain.safetensors").network  # a fresh copy
    groups = pooled([label_rollout(learner, tight, Encoder(64), standing_targets=True)])
    group = groups[0]
    assert group.targets is not None

    def mass_that_stands() -> float:
        with torch.no_grad():
            logs = log_distribution(
                network,
                {k: torch.as_tensor(v) for k, v in group.observations.items()},
                group.observations["action_mask"].astype(bool),
            )
        return float((logs.exp() * torch.as_tensor(group.targets > 0)).sum(dim=1).mean())

    before = mass_that_stands()
    network.optimizer = torch.optim.Adam(network.parameters(), lr=3e-4)
    clone(network, groups, epochs=10, batch_size=64, seed=0, log=None)
    assert mass_that_stands() > before


def test_with_a_window_margin_a_label_stands_only_if_it_keeps_the_tightened_windows_too(learner):
    from agv_rl.generators import tightened_windows
    from agv_rl.policies.guard import finish_first_come

    instance = generate("factory", 30, 2, window_slack=1.0)
    cut = tightened_windows(instance, 0.3)
    assert finish_first_come(DispatchProcess(cut)).window_excess == 0  # FCFS still keeps them
    pairs = [(cut.window(c), instance.window(a)) for c, a in zip(cut.agvs, instance.agvs, strict=True)]
    assert all(tight <= loose for tight, loose in pairs) and any(tight < loose for tight, loose in pairs)
    encoder = Encoder(64)
    plain = label_rollout(learner, instance, encoder)
    margin = label_rollout(learner, instance, encoder, window_margin=0.3)
    assert np.array_equal(plain.raw, margin.raw)  # the same raw rollout, only the labels differ
    stricter = margin.labels != plain.labels
    assert stricter.any() and set(margin.labels[stricter]) == {0}  # FCFS's choice, where they differ
    # every label that stands keeps the tightened windows as well as FCFS would from there
    process, tightened = DispatchProcess(instance), DispatchProcess(cut)
    for label, step in zip(margin.labels, margin.followed, strict=True):
        assert [c.agv for c in process.decision.candidates] == [c.agv for c in tightened.decision.candidates]
        if label != 0:
            standing = finish_first_come(tightened).window_excess
            twin = tightened.clone(bounds=False)
            encoder.apply(twin, int(label))
            assert finish_first_come(twin).window_excess <= standing + 1e-9
        encoder.apply(process, int(step))
        encoder.apply(tightened, int(step))
    assert process.done and tightened.done


def test_a_window_margin_outside_zero_to_one_is_refused_by_name():
    from agv_rl.errors import InputError
    from agv_rl.generators import tightened_windows
    from training.config import config_from_dict

    with pytest.raises(InputError) as caught:
        config_from_dict({"imitation": {"dagger_window_margin": 1.0}})
    assert caught.value.field == "imitation.dagger_window_margin"
    with pytest.raises(InputError, match="margin"):
        tightened_windows(generate("line", 5, 0), -0.1)
