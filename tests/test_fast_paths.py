"""The encoding's vectorised columns and the first-come mode of the guard's look-aheads against
the plain computations they replace (random states of random rollouts; exact equality)."""

import dataclasses
import functools
import math

import numpy as np
import pytest

from agv_rl.dispatch import DispatchProcess, reference_finish_bound
from agv_rl.encoding import (
    AGV_FEATURES,
    CANDIDATE_FEATURES,
    ROUTE_SCALE,
    Encoder,
    _clipped,
)
from agv_rl.generators import generate
from agv_rl.policies.guard import FirstComeGuard, Outcome, finish_first_come


# ----- the plain computations (the encoder's code before it was vectorised) -------------------
def reference_agv_rows(encoder, process, decision, now):
    plan = process.plan
    scale = plan.time_scale
    at_zone = process.remaining_at(decision.zone) if decision else frozenset()
    candidates = {c.index for c in decision.candidates} if decision else set()
    waitable = set(decision.waitable) if decision else set()
    values = []
    for agv in plan.agvs:
        i = agv.index
        position = process.position[i]
        length = len(agv.route)
        done = position == length
        bound = process.finish_bound(i)
        values.append(
            (
                1.0,
                float(done),
                position / length,
                (length - position) / ROUTE_SCALE,
                0.0 if done else agv.remaining[position] / scale,
                0.0 if done else (process.arrival[i] - now) / scale,
                (bound - now) / scale,
                (bound - agv.finish_low) / scale,
                (agv.finish_low + agv.window - bound) / scale,
                agv.weight / plan.max_weight,
                agv.cost / plan.max_cost,
                float(i in at_zone),
                float(i in candidates),
                float(i in waitable),
                0.0 if done else (process.remaining_count(agv.route[position]) - 1) / encoder.count_scale,
                float(process.holds_track(i)),
                process.overrun(i),
            )
        )
    rows = np.zeros((encoder.max_agvs, len(AGV_FEATURES)), dtype=np.float64)
    rows[: len(values)] = values
    return _clipped(rows)


def reference_candidate_rows(encoder, process, decision, now):
    rows = np.zeros((encoder.max_agvs, len(CANDIDATE_FEATURES)), dtype=np.float64)
    if decision is None:
        return _clipped(rows)
    plan = process.plan
    scale = plan.time_scale
    agvs = plan.agvs
    for rank, candidate in enumerate(decision.candidates):
        agv = agvs[candidate.index]
        position = candidate.position
        delay = sum(
            agvs[other.index].cost * max(0, candidate.leave - other.enter)
            for other in decision.candidates
            if other.index != candidate.index
        )
        rows[rank] = (
            1.0,
            (candidate.arrival - now) / scale,
            (candidate.enter - now) / scale,
            (candidate.leave - now) / scale,
            (agv.release - now) / scale,
            agv.weight / plan.max_weight,
            agv.cost / plan.max_cost,
            (agv.enter_low[position] + agv.window - candidate.enter) / scale,
            agv.remaining[position] / scale,
            (len(agv.route) - position) / ROUTE_SCALE,
            delay / (plan.max_cost * scale),
            float(bool(candidate.claims)),
            process.followers(candidate.index) / encoder.count_scale,
        )
    return _clipped(rows)


def _random_states(instance, seed, every=1):
    """The states a random rollout (waits included) passes through."""
    rng = np.random.default_rng(seed)
    process = DispatchProcess(instance)
    while not process.done:
        yield process
        decision = process.decision
        options = len(decision.candidates) + int(decision.can_wait)
        choice = int(rng.integers(options))
        if choice == len(decision.candidates):
            process.wait()
        else:
            process.dispatch(choice)
    yield process


CASES = [("factory", 40, 3), ("line", 30, 4), ("loop", 36, 5), ("factory", 90, 6)]


@pytest.mark.parametrize(("family", "agvs", "seed"), CASES)
def test_vectorised_observations_equal_the_row_by_row_ones(family, agvs, seed):
    instance = generate(family, agvs, seed)
    for encoder in (Encoder(max(64, agvs)), Encoder.for_instance(instance, 16)):
        for process in _random_states(instance, seed):
            decision = process.decision
            now = decision.time if decision else max(leaves[-1] for leaves in process.leave)
            observation = encoder.encode(process)
            assert np.array_equal(observation["agvs"], reference_agv_rows(encoder, process, decision, now))
            assert np.array_equal(
                observation["candidates"], reference_candidate_rows(encoder, process, decision, now)
            )


@pytest.fixture(params=["python", "compiled"])
def bounds_refresh(request, monkeypatch):
    """Run a test with the finish bounds refreshed in Python and by the compiled kernel
    (agv_rl.finish_bounds_jit), on instances of any size."""
    from agv_rl import dispatch, finish_bounds_jit

    if request.param == "compiled":
        if finish_bounds_jit.kernel() is None:
            pytest.skip("numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set")
        monkeypatch.setattr(dispatch, "COMPILED_BOUNDS_FROM_AGVS", 0)
    else:
        monkeypatch.setattr(finish_bounds_jit, "USE_COMPILED", False)
    return request.param


@pytest.mark.parametrize(("family", "agvs", "seed"), [*CASES, ("line", 120, 8)])
def test_the_incremental_finish_bounds_equal_the_full_recurrence(family, agvs, seed, bounds_refresh):
    instance = generate(family, agvs, seed, window_slack=1)
    twins = []
    for step, process in enumerate(_random_states(instance, seed)):
        assert (process._bounds is not None) == (bounds_refresh == "compiled")
        assert process.finish_bounds == [reference_finish_bound(process, i) for i in range(agvs)]
        assert process.lower_bound() == sum(
            agv.cost * reference_finish_bound(process, agv.index) for agv in process.plan.agvs
        )
        if step % 25 == 10 and not process.done:  # a twin keeping bounds goes its own way
            twins.append(process.clone())
    for twin in twins:
        while not twin.done:
            twin.dispatch(len(twin.decision.candidates) - 1)
            assert twin.finish_bounds == [reference_finish_bound(twin, i) for i in range(agvs)]


def _plain_completion(process):
    twin = process.clone(bounds=False)
    while not twin.done:
        twin.dispatch(0)
    return Outcome(twin.window_excess, twin.objective())


def test_the_first_come_mode_completes_as_dispatching_the_first_candidate():
    for family, agvs, seed in CASES:
        instance = generate(family, agvs, seed)
        for process in _random_states(instance, seed):
            if process.done or len(process.log) % 7:
                continue
            expected = _plain_completion(process)
            twin = process.clone(bounds=False)
            assert twin.finish_first_come()
            assert Outcome(twin.window_excess, twin.objective()) == expected
            assert finish_first_come(process) == expected


def test_a_completion_given_up_in_first_come_mode_is_left_consistent():
    """After giving up, the process (back to every ready passage) goes on as the plain one."""
    tried = 0
    for family, agvs, seed in CASES:
        instance = generate(family, agvs, seed)
        for process in _random_states(instance, seed):
            if process.done or len(process.log) % 5:
                continue
            expected = _plain_completion(process)
            if expected.window_excess == 0:
                continue
            partial = process.clone(bounds=False)
            if partial.finish_first_come(give_up_above=0.0):
                continue
            tried += 1
            while not partial.done:
                partial.dispatch(0)
            assert Outcome(partial.window_excess, partial.objective()) == expected
    assert tried > 0


def test_the_policy_probabilities_match_those_through_sb3s_feature_extraction():
    import torch

    from agv_rl.policies.ppo import load_bundle, masked_softmax

    policy = load_bundle()
    instance = generate("factory", 70, 8)
    encoder = Encoder.for_instance(instance, policy.max_agvs)
    for process in _random_states(instance, 8):
        if process.done or len(process.log) % 3:
            continue
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        with torch.no_grad():
            tensors = {key: torch.as_tensor(value)[None] for key, value in observation.items()}
            features = policy.network.extract_features(tensors, policy.network.pi_features_extractor)
            logits = policy.network.mlp_extractor.forward_actor(features).numpy().reshape(-1)
        # only the real candidate rows go through the network in probabilities(): per row the
        # same function, but a matrix product of another height may round its last bit apart
        ours, theirs = policy.probabilities(observation, mask), masked_softmax(logits, mask)
        assert np.allclose(ours, theirs, rtol=0, atol=1e-5)
        assert np.all(ours[~mask] == 0)
        top_two = np.sort(theirs)[-2:]
        if top_two[1] - top_two[0] > 1e-5:
            assert ours.argmax() == theirs.argmax()


# ----- the flat FCFS completion (agv_rl.first_come) against the plainest one -------------------
def _tightened(family, agvs, seed, windows):
    """A generated instance; ``"tight"`` cuts the window in half (FCFS then breaks some), a
    number is the generator's window slack."""
    if windows != "tight":
        return generate(family, agvs, seed, window_slack=windows)
    base = generate(family, agvs, seed)
    return dataclasses.replace(base, d_max=max(1, base.d_max // 2))


def _random_actions(instance, seed):
    """The states of a random rollout with waits, and the action (rank or "wait") taken in each."""
    rng = np.random.default_rng(seed)
    process = DispatchProcess(instance, bounds=False)
    while not process.done:
        decision = process.decision
        options = len(decision.candidates) + int(decision.can_wait)
        choice = int(rng.integers(options))
        yield process, choice if choice < len(decision.candidates) else "wait"
        if choice == len(decision.candidates):
            process.wait()
        else:
            process.dispatch(choice)


def _plain_after(process, choice):
    twin = process.clone(bounds=False)
    twin.wait() if choice == "wait" else twin.dispatch(choice)
    return _plain_completion(twin)


FLAT_CASES = [
    (family, agvs, seed, windows)
    for family, agvs, seed in (("factory", 36, 11), ("line", 30, 12), ("loop", 32, 13))
    for windows in (None, 1.5, "tight")
]


@pytest.fixture(params=["python", "compiled"])
def completion(request, monkeypatch):
    """Run a test with the plain-Python completion and with the compiled kernel (numba), on
    instances of any size."""
    from agv_rl import first_come

    if request.param == "compiled":
        from agv_rl.first_come_jit import kernel

        if kernel() is None:
            pytest.skip("numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set")
        monkeypatch.setattr(first_come, "COMPILED_FROM_PASSAGES", 0)
    else:
        monkeypatch.setattr(first_come, "USE_COMPILED", False)
    return request.param


@pytest.mark.parametrize(("family", "agvs", "seed", "windows"), FLAT_CASES)
def test_the_flat_completion_equals_the_plain_one_and_gives_up_only_on_a_loser(
    family, agvs, seed, windows, completion
):
    """Exact outcomes without limits; with the limits of an outcome it must keep (its own), never
    a give-up; with limits it must lose to, a give-up or an outcome that indeed loses."""
    instance = _tightened(family, agvs, seed, windows)
    if windows == "tight":
        assert _plain_completion(DispatchProcess(instance)).window_excess > 0  # FCFS breaks windows
    tried = gave_up_on_objective = 0
    for step, (process, choice) in enumerate(_random_actions(instance, seed)):
        if step % 3:
            continue
        expected = _plain_after(process, choice)
        if choice == "wait":
            twin = process.clone(bounds=False)
            twin.wait()
            flat = twin.first_come_outcome
            found = flat()
            assert process.first_come_outcome(wait=True) == found  # the wait made in the completion
        else:
            flat = functools.partial(process.first_come_outcome, choice)
            found = flat()
        assert Outcome(*found) == expected
        e, o = expected.window_excess, expected.objective
        assert flat(excess_above=e, excess_floor=e, objective_above=o) == found  # a tie is kept
        for excess_above, objective_above in ((e, o - 1e-3), (e - 1e-3, math.inf)):
            beaten = flat(excess_above=excess_above, excess_floor=e, objective_above=objective_above)
            assert beaten is None or beaten == found  # found really loses: e > e - 1e-3 or o > o - 1e-3
            gave_up_on_objective += beaten is None and excess_above == e
        tried += 1
    assert tried > 0 and gave_up_on_objective > 0  # the objective bound did give up somewhere


@pytest.mark.parametrize(("family", "agvs", "seed", "windows"), FLAT_CASES)
def test_the_completions_of_every_candidate_read_once_equal_those_read_each_time(
    family, agvs, seed, windows, completion
):
    """first_come_outcomes() gives what first_come_outcome gives for every rank, limits included,
    bit for bit, in any order and again (a run must not change what the next one reads)."""
    instance = _tightened(family, agvs, seed, windows)
    compared = 0
    for step, (process, _) in enumerate(_random_actions(instance, seed)):
        candidates = len(process.decision.candidates)
        if step % 2 or candidates < 2:
            continue
        outcome = process.first_come_outcomes()
        log = list(process.log)
        for rank in [*reversed(range(candidates)), 0]:
            expected = process.first_come_outcome(rank)
            assert outcome(rank) == expected
            e, o = expected
            for limits in (
                dict(excess_above=e, excess_floor=e, objective_above=o),
                dict(excess_above=e, excess_floor=e, objective_above=o - 1e-3),
                dict(excess_above=e - 1e-3),
            ):
                assert outcome(rank, **limits) == process.first_come_outcome(rank, **limits)
            compared += 1
        assert process.log == log  # the process itself never moved
    assert compared > 20


def test_the_completions_read_once_refuse_a_rank_the_process_refuses(completion):
    from agv_rl.dispatch import IllegalAction

    process = DispatchProcess(generate("factory", 30, 3), bounds=False)
    outcome = process.first_come_outcomes()
    log = list(process.log)
    with pytest.raises(IllegalAction, match="does not exist"):
        outcome(len(process.decision.candidates))
    assert process.log == log
    while not process.done:
        process.dispatch(0)
    with pytest.raises(IllegalAction, match="finished"):
        process.first_come_outcomes()


def _reference_guard_rollout(instance, seed, encoder):
    """A guarded random rollout with the plainest guard: every choice other than FCFS's finished
    by dispatching the first candidate, waits included, compared as the guard compares."""
    rng = np.random.default_rng(seed)
    process = DispatchProcess(instance, bounds=False)
    standing = _plain_completion(process)
    actions = []
    while not process.done:
        decision = process.decision
        action = int(rng.integers(len(decision.candidates) + int(decision.can_wait)))
        action = encoder.wait_action if action == len(decision.candidates) else action
        if action != 0:
            twin = process.clone(bounds=False)
            encoder.apply(twin, action)
            outcome = _plain_completion(twin)
            if outcome.at_least_as_good_as(standing):
                standing = outcome
            else:
                action = 0
        actions.append(action)
        encoder.apply(process, action)
    return actions, standing, process.schedule()


@pytest.mark.parametrize(("family", "agvs", "seed", "windows"), FLAT_CASES)
def test_the_guard_with_the_flat_completion_decides_as_the_plain_guard(
    family, agvs, seed, windows, completion
):
    instance = _tightened(family, agvs, seed, windows)
    encoder = Encoder(max(64, agvs))
    expected, standing, schedule = _reference_guard_rollout(instance, seed, encoder)
    rng = np.random.default_rng(seed)
    process = DispatchProcess(instance, bounds=False)
    guard = FirstComeGuard(process, encoder)
    actions = []
    while not process.done:
        decision = process.decision
        action = int(rng.integers(len(decision.candidates) + int(decision.can_wait)))
        action = encoder.wait_action if action == len(decision.candidates) else action
        action = guard.vet(process, action)
        actions.append(action)
        encoder.apply(process, action)
    assert actions == expected
    assert guard.standing == standing
    assert process.schedule().zone_orders == schedule.zone_orders
    assert 0 < guard.overruled < guard.checks  # both answers were given


def test_the_flat_completion_refuses_what_the_process_refuses_and_changes_nothing(completion):
    from agv_rl.dispatch import IllegalAction

    process = DispatchProcess(generate("factory", 30, 3), bounds=False)
    while process.decision.can_wait:  # a decision where waiting is not allowed
        process.dispatch(0)
    log = list(process.log)
    with pytest.raises(IllegalAction, match="does not exist"):
        process.first_come_outcome(len(process.decision.candidates))
    with pytest.raises(IllegalAction, match="waiting at zone"):
        process.first_come_outcome(wait=True)
    with pytest.raises(ValueError, match="not both"):
        process.first_come_outcome(0, wait=True)
    assert process.log == log and Outcome(*process.first_come_outcome()) == _plain_completion(process)


@pytest.mark.slow
@pytest.mark.parametrize(("family", "agvs", "seed"), [("factory", 200, 7), ("loop", 150, 3)])
def test_the_compiled_completion_equals_the_plain_one_at_scale(family, agvs, seed, monkeypatch):
    """Every completion a guarded random rollout of a large instance asks for, limits included,
    is the same from the kernel as from the plain loop, to the last bit."""
    import copy

    from agv_rl import first_come
    from agv_rl.first_come_jit import finish_compiled, kernel

    compiled = kernel()
    if compiled is None:
        pytest.skip("numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set")
    instance = generate(family, agvs, seed, window_slack=1.0)
    compared = []

    def both(tables, state, **limits):
        twin = copy.deepcopy(state)
        plain = first_come.finish_python(tables, state, **limits)
        inf = math.inf
        fast = finish_compiled(
            compiled,
            tables.arrays,
            twin,
            limits.get("excess_above", inf),
            limits.get("excess_floor", inf),
            limits.get("objective_above", inf),
        )
        compared.append(plain == fast)
        return plain

    rng = np.random.default_rng(seed)
    process = DispatchProcess(instance, bounds=False)
    encoder = Encoder(max(64, agvs))
    guard = FirstComeGuard(process, encoder)
    monkeypatch.setattr(first_come, "finish", both)
    while not process.done:
        decision = process.decision
        action = int(rng.integers(len(decision.candidates) + int(decision.can_wait)))
        action = encoder.wait_action if action == len(decision.candidates) else action
        encoder.apply(process, guard.vet(process, action))
    assert len(compared) > 50 and all(compared) and guard.overruled > 0  # both answers given


def test_without_numba_or_with_the_switch_off_the_plain_loop_runs():
    import os
    import subprocess
    import sys

    code = "from agv_rl.first_come_jit import kernel; print(kernel() is None)"
    env = dict(os.environ, AGV_RL_NO_JIT="1")
    found = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert found.stdout.strip() == "True"


def test_a_kernel_numba_cannot_cache_is_compiled_all_the_same():
    """A read-only install leaves numba nowhere to cache: the kernel is compiled per process."""
    from agv_rl.first_come_jit import kernel
    from agv_rl.jit import compiled as _compiled

    if kernel() is None:
        pytest.skip("numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set")
    namespace: dict = {}
    exec("def twice(x):\n    return 2 * x\n", namespace)  # no source file: nothing to cache next to
    compiled = _compiled(namespace["twice"])
    assert compiled(21) == 42 and hasattr(compiled, "py_func")  # a numba dispatcher, not the function


def test_the_kernel_is_loaded_for_a_large_instance_and_then_serves_every_size(monkeypatch):
    from agv_rl import first_come, first_come_jit

    if first_come_jit.kernel() is None:
        pytest.skip("numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set")
    monkeypatch.setattr(first_come, "COMPILED_FROM_PASSAGES", 200)  # as in a fresh process
    calls = []
    compiled = first_come_jit.finish_compiled
    monkeypatch.setattr(first_come_jit, "finish_compiled", lambda *a: calls.append(1) or compiled(*a))
    small = DispatchProcess(generate("line", 12, 1), bounds=False)
    large = DispatchProcess(generate("factory", 80, 1), bounds=False)
    assert small.plan.total_passages < 200 <= large.plan.total_passages
    found = small.first_come_outcome()
    assert calls == []  # a small instance alone never waits for numba
    large.first_come_outcome()
    assert calls == [1]
    assert small.first_come_outcome() == found and calls == [1, 1]  # loaded: it serves every size
