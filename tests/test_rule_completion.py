"""The compiled guarded rule completion (agv_rl/rule_completion_jit.py) is the Python one, exactly."""

import numpy as np
import pytest

from agv_rl import first_come
from agv_rl.dispatch import DispatchProcess
from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.policies import completion, make_policy
from agv_rl.policies.base import rollout_encoder
from agv_rl.policies.completion import ZonePassages, compiles
from agv_rl.policies.policy_guard import (
    FINISHING_RULES,
    LookAhead,
    finish_with_policy,
    policy_guarded_rollout,
)
from agv_rl.rule_completion_jit import available

RULES = (*FINISHING_RULES, make_policy("fcfs"))
needs_numba = pytest.mark.skipif(
    not available(), reason="numba is not installed (pip install 'agv-rl[fast]')"
)


@pytest.fixture
def compiled_from_any_size(monkeypatch):
    """The compiled path on every instance, however small (it waits for 200 passages otherwise)."""
    monkeypatch.setattr(first_come, "COMPILED_FROM_PASSAGES", 0)


def both_ways(monkeypatch, rule, encoder, process, limit):
    """The rule's guarded completion of ``process`` by the Python loop, then by the kernel."""
    monkeypatch.setattr(completion, "USE_COMPILED", False)
    reference = finish_with_policy(rule, encoder, process, limit)
    monkeypatch.setattr(completion, "USE_COMPILED", True)
    assert compiles(rule, process)
    return reference, finish_with_policy(rule, encoder, process, limit)


def followed(found, encoder, process):
    """The actions that following ``found`` takes from ``process`` (a copy), and how it ends."""
    twin = process.clone(bounds=False)
    actions = []
    while not twin.done:
        action = found.next_action(twin)
        found.advance()
        actions.append(action)
        encoder.apply(twin, action)
    return actions, (twin.window_excess, twin.objective())


def random_states(instance, seed):
    """States along one random rollout (waits included), every few decisions."""
    rng = np.random.default_rng(seed)
    driver = make_policy("random", seed=seed)
    encoder = rollout_encoder(driver, instance, None)
    process = DispatchProcess(instance, bounds=False)
    while not process.done:
        yield encoder, process
        for _ in range(1 + int(rng.integers(0, 8))):
            if process.done:
                break
            observation = encoder.encode(process)
            action, _ = driver.predict(observation, action_masks=observation["action_mask"])
            encoder.apply(process, action)


@needs_numba
@pytest.mark.parametrize(("family", "agvs", "seed"), [("line", 24, 1), ("factory", 36, 2), ("loop", 30, 3)])
def test_the_compiled_rule_completion_is_the_python_one(
    family, agvs, seed, monkeypatch, compiled_from_any_size
):
    """From states that waits and random choices reached, for every rule that finishes the auto
    guard's look-aheads (and FCFS), with and without a window-excess limit: the same outcome to
    the last bit, given up on alike, and followed decision by decision the same actions."""
    instance = generate(family, agvs, seed)
    compared = gave_up = 0
    for encoder, process in random_states(instance, seed):
        for rule in RULES:
            for limit in (float("inf"), process.window_excess, 0.25):
                reference, compiled = both_ways(monkeypatch, rule, encoder, process, limit)
                assert (reference is None) == (compiled is None), (rule.name, limit)
                if reference is None:
                    gave_up += 1
                    continue
                assert compiled.outcome == reference.outcome
                actions, outcome = followed(compiled, encoder, process)
                assert actions == list(reference.actions)
                assert outcome == (reference.outcome.window_excess, reference.outcome.objective)
                compared += 1
    assert compared > 50 and gave_up > 0  # both kinds of answer were compared


@needs_numba
@pytest.mark.parametrize("threads", [1, 2])
def test_a_policy_guard_gives_the_same_rollout_either_way(monkeypatch, compiled_from_any_size, threads):
    """A policy guard whose look-aheads three rules finish: the same rollout, action for action,
    whether their completions run in Python or compiled, one after the other or side by side."""
    instance = generate("factory", 48, 11)
    driver = make_policy("highest_weight")
    look_aheads = tuple(LookAhead(rule, 40) for rule in FINISHING_RULES[:3])
    monkeypatch.setattr(completion, "LOOK_AHEAD_THREADS", threads)
    runs = []
    for compiled in (False, True):
        monkeypatch.setattr(completion, "USE_COMPILED", compiled)
        runs.append(policy_guarded_rollout(driver, instance, base="best", look_aheads=look_aheads))
    python, kernel = runs
    assert kernel.actions == python.actions
    assert (kernel.window_excess, kernel.objective) == (python.window_excess, python.objective)
    assert kernel.overruled == python.overruled


@needs_numba
def test_following_a_finished_process_is_refused_clearly(compiled_from_any_size):
    instance = generate("line", 12, 5)
    process = DispatchProcess(instance, bounds=False)
    found = completion.compiled_rule_completion(FINISHING_RULES[0], process)
    passages = found.passages
    assert isinstance(passages, ZonePassages)
    assert len(passages.agvs) == process.plan.total_passages - process.passed
    process.finish_first_come()
    with pytest.raises(ValueError, match="nothing to choose"):
        passages.action(process)


@needs_numba
def test_several_rules_finish_one_state_as_each_alone(monkeypatch, compiled_from_any_size):
    """The batched completions (one snapshot, on threads) are each rule's own completion."""
    monkeypatch.setattr(completion, "LOOK_AHEAD_THREADS", 3)
    instance = generate("loop", 30, 4)
    for _, process in list(random_states(instance, 4))[::3]:
        together = completion.compiled_rule_completions(FINISHING_RULES, process, process.window_excess)
        for rule, found in zip(FINISHING_RULES, together, strict=True):
            alone = completion.compiled_rule_completion(rule, process, process.window_excess)
            assert (found is None) == (alone is None)
            if found is not None:
                assert found.outcome == alone.outcome
                assert np.array_equal(found.passages.agvs, alone.passages.agvs)


def test_the_look_ahead_threads_come_from_the_environment(monkeypatch):
    monkeypatch.setattr(completion, "LOOK_AHEAD_THREADS", None)
    monkeypatch.setenv("AGV_RL_THREADS", "1")
    assert completion._pool(5) is None  # one thread: one after the other
    monkeypatch.setenv("AGV_RL_THREADS", "two")
    with pytest.raises(InputError, match="AGV_RL_THREADS: must be a whole number >= 1"):
        completion._pool(5)
    monkeypatch.setenv("AGV_RL_THREADS", "2")
    pool = completion._pool(5)
    assert pool is completion._pool(2) and completion._pool(1) is None
    monkeypatch.setattr(completion.os, "getpid", lambda: -1)  # as in a forked child
    assert completion._pool(2) is not pool  # the inherited pool has no threads there


def test_without_the_kernel_the_python_completion_runs(monkeypatch):
    """Switched off (as without numba), no rule completion claims to compile."""
    monkeypatch.setattr(completion, "USE_COMPILED", False)
    process = DispatchProcess(generate("line", 12, 5), bounds=False)
    assert not compiles(FINISHING_RULES[0], process)
    assert not compiles(make_policy("random"), process)


def _out_of_time_after(decisions):
    """An ``out_of_time`` that says so from its ``decisions``-th call on."""
    calls = iter(range(10**6))
    return lambda stop_at: next(calls) >= decisions


def _cut_rollout(monkeypatch, compiled, instance, look_aheads):
    """A policy guard driven by highest weight, its look-aheads by rules, out of time after 30
    decisions (compiled or not)."""
    from agv_rl.policies import policy_guard

    monkeypatch.setattr(completion, "USE_COMPILED", compiled)
    monkeypatch.setattr(policy_guard, "out_of_time", _out_of_time_after(30))
    driver = make_policy("highest_weight")
    return policy_guarded_rollout(driver, instance, base="best", look_aheads=look_aheads, stop_at=1.0)


@needs_numba
def test_a_rollout_cut_short_follows_a_compiled_completion_to_its_end(monkeypatch, compiled_from_any_size):
    """Out of time after 30 decisions, a policy guard follows its standing completion, which the
    kernel made: it gets there, action for action as the Python completion's would."""
    from agv_rl.policies import policy_guard

    instance = generate("factory", 48, 12)
    look_aheads = (LookAhead(FINISHING_RULES[0], 40), LookAhead(FINISHING_RULES[1], 40))
    python = _cut_rollout(monkeypatch, False, instance, look_aheads)
    follow, followed_passages = policy_guard.PolicyGuard.follow, []

    def recording(guard, process):
        followed_passages.append(guard.standing.passages is not None)
        return follow(guard, process)

    monkeypatch.setattr(policy_guard.PolicyGuard, "follow", recording)
    kernel = _cut_rollout(monkeypatch, True, instance, look_aheads)
    assert followed_passages and all(followed_passages)  # the cut followed what the kernel made
    assert kernel.cut_after == python.cut_after == 30
    assert kernel.actions == python.actions
    assert (kernel.window_excess, kernel.objective) == (python.window_excess, python.objective)
