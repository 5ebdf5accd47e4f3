"""agv_rl/ZoneOrder-v0: the Gymnasium contract, rewards, determinism and CP-SAT replay."""

from __future__ import annotations

import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from agv_rl.catalog import bundled_names, load_instance
from agv_rl.dispatch import IllegalAction
from agv_rl.encoding import (
    AGV_FEATURES,
    CANDIDATE_FEATURES,
    DEFAULT_MAX_AGVS,
    GLOBAL_FEATURES,
    MAX_FLEET_AGVS,
    Encoder,
)
from agv_rl.errors import InputError
from agv_rl.generators import Generator
from agv_rl.policies import choice_for_orders
from agv_rl.solvers import solve
from agv_rl.timetable import earliest_timetable
from envs.zone_order import ZoneOrderEnv
from tests.conftest import agv, lane, make_instance


def make(instance="paper-21agv", **options) -> ZoneOrderEnv:
    return gym.make(envs.ZONE_ORDER_ID, instance=instance, **options).unwrapped


def play(env: ZoneOrderEnv, seed: int, choose) -> tuple[list, list[float], dict]:
    """Run one episode; ``choose(env, rng)`` picks each action. Returns observations, rewards, info."""
    rng = np.random.default_rng(seed)
    observation, info = env.reset(seed=seed)
    observations, rewards = [observation], []
    terminated = False
    while not terminated:
        observation, reward, terminated, truncated, info = env.step(choose(env, rng))
        assert truncated is False
        observations.append(observation)
        rewards.append(reward)
    return observations, rewards, info


def random_legal(env: ZoneOrderEnv, rng: np.random.Generator) -> int:
    return int(rng.choice(np.flatnonzero(env.action_masks())))


def first_candidate(env: ZoneOrderEnv, rng: np.random.Generator) -> int:
    return 0


# ----- the Gymnasium and SB3 contracts -------------------------------------------------------
@pytest.mark.parametrize(
    "source", ["paper-21agv", "paper-tiny", Generator("factory", (2, 12)), Generator("line", 30)]
)
def test_gymnasium_and_sb3_env_checkers_pass(source):
    env = make(source)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*unconventional shape.*")  # 2-D feature tables
        gymnasium_check_env(env)
        sb3_check_env(env)


def test_registration_and_instance_sources(tmp_path):
    assert envs.ZONE_ORDER_ID in gym.envs.registry
    path = tmp_path / "four.json"
    path.write_text(load_instance("paper-4agv").to_json())
    for source in ("paper-4agv", str(path), load_instance("paper-4agv")):
        _, info = make(source).reset(seed=0)
        assert info["instance"] == "paper-4agv"
    env = gym.make("envs:agv_rl/ZoneOrder-v0", instance="paper-2agv")
    assert env.reset(seed=0)[1]["instance"] == "paper-2agv"
    _, info = env.reset(options={"instance": "paper-7agv"})
    assert info["instance"] == "paper-7agv"


def test_a_generator_gives_a_fresh_seeded_instance_at_every_reset():
    env = make(Generator("line", (5, 40)))
    names = [env.reset(seed=seed)[1]["instance"] for seed in (1, 2, 3, 1)]
    assert names[0] == names[3] and len(set(names[:3])) == 3
    _, info = env.reset(seed=1)
    assert env.instance.name == f"line-{len(env.instance.agvs)}agv-seed{info['instance_seed']}"


def test_observations_have_one_shape_for_every_instance_size():
    shapes = set()
    for source in ("paper-2agv", "paper-21agv", Generator("factory", 64)):
        observation, _ = make(source).reset(seed=0)
        shapes.add(tuple((key, value.shape) for key, value in observation.items()))
    assert shapes == {
        (
            ("agvs", (MAX_FLEET_AGVS, len(AGV_FEATURES))),
            ("candidates", (MAX_FLEET_AGVS, len(CANDIDATE_FEATURES))),
            ("globals", (len(GLOBAL_FEATURES),)),
            ("action_mask", (MAX_FLEET_AGVS + 1,)),
        )
    }
    with pytest.raises(ValueError, match="more than max_agvs=8"):
        make("paper-21agv", max_agvs=8)


@pytest.mark.slow
def test_the_default_env_takes_500_agvs_and_reads_counts_as_the_shipped_policy():
    env = make(Generator("factory", MAX_FLEET_AGVS))
    observation, _ = env.reset(seed=0)
    assert observation["agvs"][:, 0].sum() == MAX_FLEET_AGVS  # every row a real AGV
    assert env.encoder.count_scale == DEFAULT_MAX_AGVS  # as Encoder.for_instance(_, 64) reads it
    assert make("paper-21agv", max_agvs=64).encoder == Encoder(64)  # explicit: as before
    with pytest.raises(ValueError, match=f"more than max_agvs={MAX_FLEET_AGVS}"):
        make(Generator("line", MAX_FLEET_AGVS + 1)).reset(seed=0)


def test_mask_in_observation_matches_action_masks_and_candidates():
    env = make("paper-21agv")
    observation, _ = env.reset(seed=0)
    mask = env.action_masks()
    assert mask.dtype == bool and np.array_equal(observation["action_mask"], mask.astype(np.int8))
    decision = env.process.decision
    wait = env.encoder.wait_action
    assert mask[: len(decision.candidates)].all() and not mask[len(decision.candidates) : wait].any()
    assert mask[wait] == decision.can_wait
    present = observation["candidates"][:, CANDIDATE_FEATURES.index("present")]
    assert present.sum() == len(decision.candidates) == 6


def test_illegal_actions_raise():
    env = make("paper-21agv", max_agvs=64)
    with pytest.raises(IllegalAction, match="call reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(IllegalAction, match="candidate 6 does not exist at zone s0"):
        env.step(6)
    with pytest.raises(IllegalAction, match=r"outside 0\.\.64"):
        env.step(65)
    env.step(0)
    while not env.action_masks()[64]:
        env.step(0)
    env.step(64)  # waiting is legal here and changes the decision
    solo = make(make_instance([lane("a", "b")], [agv(0, ["a", "b"])]))
    solo.reset(seed=0)
    assert np.flatnonzero(solo.action_masks()).tolist() == [0]  # nothing to decide: finish
    with pytest.raises(IllegalAction, match="only action 0"):
        solo.step(3)
    _, reward, terminated, _, info = solo.step(0)
    assert terminated and info["objective"] == 0.07  # leaves b at 7, d_max 100
    assert reward == pytest.approx(-0.07)


# ----- rewards and determinism ---------------------------------------------------------------
def test_return_is_minus_the_objective_for_a_feasible_episode():
    _, rewards, info = play(make("paper-21agv"), seed=0, choose=first_candidate)
    assert info["feasible"] and info["window_excess"] == 0
    assert info["objective"] == pytest.approx(18.325)
    assert sum(rewards) == pytest.approx(-18.325, abs=1e-9)
    assert all(reward <= 1e-12 for reward in rewards)
    assert info["schedule"]["format"] == "agv-schedule/1"
    assert info["schedule"]["objective"] == info["objective"]
    assert info["schedule"]["violations"] == []


def test_window_excess_is_penalised_apart_from_the_objective():
    env = make("paper-21agv", window_penalty=2.0)
    for seed in range(20):
        _, rewards, info = play(env, seed, random_legal)
        if info["window_violations"]:
            break
    assert not info["feasible"] and info["window_excess"] > 0
    assert info["schedule"]["status"] == "infeasible"
    assert {text.split(":")[0] for text in info["schedule"]["violations"]} == {"window"}
    assert sum(rewards) == pytest.approx(-(info["objective"] + 2.0 * info["window_excess"]), abs=1e-9)


def test_objective_and_window_parts_of_the_reward_are_reported_apart():
    env = make("paper-21agv", window_penalty=1.0)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    objective_part = window_part = total = 0.0
    terminated = False
    while not terminated:
        _, reward, terminated, _, info = env.step(random_legal(env, rng))
        objective_part += info["objective_reward"]
        window_part += info["window_reward"]
        total += reward
    assert objective_part == pytest.approx(-info["objective"], abs=1e-9)
    assert window_part == pytest.approx(-info["window_excess"], abs=1e-9)
    assert total == pytest.approx(objective_part + window_part)


@pytest.mark.parametrize("source", ["paper-21agv", Generator("factory", (5, 30))])
def test_same_seed_and_actions_give_identical_episodes(source):
    first = play(make(source), seed=11, choose=random_legal)
    second = play(make(source), seed=11, choose=random_legal)
    other = play(make(source), seed=12, choose=random_legal)
    for a, b in zip(first[0], second[0], strict=True):
        assert all(np.array_equal(a[key], b[key]) for key in a)
    assert first[1] == second[1]
    assert first[2]["schedule"] == second[2]["schedule"]
    assert first[2]["schedule"] != other[2]["schedule"]


def test_the_guarded_env_checks_out_and_never_ends_worse_than_fcfs():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*unconventional shape.*")
        gymnasium_check_env(make("paper-21agv", guard=True))
    fcfs = play(make("paper-21agv"), seed=0, choose=first_candidate)[2]["objective"]
    overruled = 0
    for seed in range(5):
        env = make("paper-21agv", guard=True)
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        terminated, total = False, 0.0
        while not terminated:
            _, reward, terminated, _, info = env.step(random_legal(env, rng))
            overruled += info["overruled"]
            total += reward
        assert info["feasible"] and info["objective"] <= fcfs + 1e-9
        assert total == pytest.approx(-info["objective"], abs=1e-9)  # the return is still minus the objective
    assert overruled > 0  # random choices do get overruled on 21 AGVs
    with pytest.raises(IllegalAction, match=rf"outside 0\.\.{env.encoder.wait_action}"):
        env.reset(seed=0)
        env.step(env.encoder.wait_action + 1)


# ----- agreement with the model --------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", bundled_names())
def test_replaying_cpsat_orders_through_the_env_gives_cpsat_objective(name):
    limit = 10 if name == "paper-21agv" else 30
    result = solve(name, "cpsat", time_limit=limit, workers=1)
    orders = result.schedule.zone_orders
    env = make(name)
    env.reset(seed=0)
    total, terminated = 0.0, False
    while not terminated:
        rank = choice_for_orders(env.process, orders)
        _, reward, terminated, _, info = env.step(env.encoder.wait_action if rank is None else rank)
        total += reward
    assert env.process.zone_orders() == orders
    assert info["feasible"]
    earliest = earliest_timetable(load_instance(name), orders).objective
    assert info["objective"] == earliest and total == pytest.approx(-earliest, abs=1e-9)
    if result.status == "optimal":
        assert info["objective"] == result.objective
    else:  # no proof in the time limit: the env can only be as good or better (earliest times)
        assert info["objective"] <= result.objective


@pytest.mark.slow
def test_maskable_ppo_trains_and_predicts_through_the_protocol():
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agv_rl.policies import rollout

    torch.set_num_threads(1)
    vec_env = DummyVecEnv(
        [lambda: gym.make(envs.ZONE_ORDER_ID, instance=Generator("line", (3, 12)), max_agvs=64)] * 2
    )
    vec_env.seed(0)
    model = MaskablePPO(
        "MultiInputPolicy", vec_env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu"
    )
    model.learn(64)
    instance = load_instance("paper-12agv")
    outcome = rollout(model, instance)
    passages = sum(len(a.route) for a in instance.agvs)
    # every passage got a time, and the timetable is the earliest one of the orders chosen
    assert len(outcome.schedule.enter) == passages and 0 < outcome.decisions <= passages
    assert (
        outcome.schedule.enter == earliest_timetable(instance, outcome.zone_orders, check_windows=False).enter
    )
    assert [v for v in outcome.schedule.violations() if v.family != "window"] == []


def test_env_time_per_decision_on_paper_21agv_is_well_under_10_ms():
    env = make("paper-21agv")
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    for seed in range(5):
        env.reset(seed=seed)
        terminated = False
        while not terminated:
            _, _, terminated, _, _ = env.step(random_legal(env, rng))
            steps += 1
    per_decision = (time.perf_counter() - start) / steps
    assert per_decision < 0.010 / 3  # measured about 0.5 ms; a loose bound for a shared machine


@pytest.mark.parametrize("guard", [False, True])
def test_fcfs_gain_rewards_sum_to_the_improvement_over_fcfs_in_percent(guard):
    from agv_rl.policies import solve_with_rule

    instance = load_instance("paper-15agv")
    fcfs = solve_with_rule(instance, "fcfs").objective
    env = ZoneOrderEnv(instance, reward="fcfs_gain", guard=guard, window_penalty=3.0)
    rng = np.random.default_rng(4)
    _, _ = env.reset(seed=0)
    total, done, rewards = 0.0, False, []
    while not done:
        legal = np.flatnonzero(env.action_masks())
        _, reward, done, _, info = env.step(int(rng.choice(legal)))
        total += reward
        rewards.append(reward)
    final = info["objective"] + 3.0 * env.process.window_excess
    assert total == pytest.approx((fcfs - final) / fcfs * 100, abs=1e-9)
    assert any(abs(r) > 1e-9 for r in rewards), "random choices move the standing completion"
    if guard:  # the standing completion only improves under the guard
        assert min(rewards) >= -1e-9


def test_under_the_look_ahead_guard_action_0_leaves_the_choice_to_the_look_ahead():
    from agv_rl.policies import solve_with_rule
    from agv_rl.proposers import rollout_result

    instance = load_instance("paper-21agv")
    fcfs = solve_with_rule(instance, "fcfs").objective
    look_ahead = rollout_result(instance, "rule:lookahead").objective
    assert look_ahead < fcfs - 1e-9  # so that deferring is seen to do something
    env = ZoneOrderEnv(instance, guard=True, look_ahead=True, reward="fcfs_gain")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*unconventional shape.*")
        gymnasium_check_env(env)
    env.reset(seed=0)
    rewards, done, deferred = [], False, 0
    while not done:
        _, reward, done, _, info = env.step(0)
        rewards.append(reward)
        assert not info["overruled"]  # deferring to the look-ahead is not being overruled
        deferred += reward > 1e-9
    assert deferred > 0
    assert info["objective"] == pytest.approx(look_ahead, abs=1e-9)
    assert sum(rewards) == pytest.approx((fcfs - look_ahead) / fcfs * 100, abs=1e-9)
    assert min(rewards) >= -1e-9  # the standing completion only improves
    for seed in range(3):  # the agent's own choices: still never worse than FCFS
        assert play(env, seed=seed, choose=random_legal)[2]["objective"] <= fcfs + 1e-9


def test_the_look_ahead_guard_needs_the_guard():
    from training.config import config_from_dict

    with pytest.raises(InputError) as error:
        ZoneOrderEnv("paper-4agv", look_ahead=True)
    assert error.value.field == "look_ahead"
    with pytest.raises(InputError) as error:
        config_from_dict({"look_ahead": True})
    assert error.value.field == "look_ahead"


def test_unknown_rewards_are_refused():
    with pytest.raises(InputError) as error:
        ZoneOrderEnv("paper-4agv", reward="profit")
    assert error.value.field == "reward"
