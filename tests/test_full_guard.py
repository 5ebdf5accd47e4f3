"""The full guard (@fullguard): every legal action looked ahead, never worse than where it starts."""

import json

import numpy as np
import pytest

from agv_rl import first_come
from agv_rl.cli import main
from agv_rl.generators import generate
from agv_rl.policies import full_guard, make_policy
from agv_rl.policies.base import rollout_encoder
from agv_rl.policies.full_guard import full_guarded_rollout
from agv_rl.policies.policy_guard import EVERY_ACTION, PolicyGuard, _runner_ups, auto_guarded_rollout
from agv_rl.proposers import ProposerSpec, resolve, rollout_result

TOLERANCE = 1e-9


@pytest.fixture
def compiled_from_any_size(monkeypatch):
    """The rules' compiled look-aheads on every instance, however small (they are the same)."""
    monkeypatch.setattr(first_come, "COMPILED_FROM_PASSAGES", 0)


def no_worse(candidate, other) -> bool:
    if abs(candidate.window_excess - other.window_excess) > TOLERANCE:
        return candidate.window_excess < other.window_excess
    return candidate.objective <= other.objective + TOLERANCE


def test_every_other_legal_action_is_an_alternative():
    class Masked:  # an encoder whose mask is given: three candidates of four rows, and the wait
        def mask(self, process):
            return np.array([1, 1, 0, 1, 0, 1])

    encoder = Masked()
    assert _runner_ups(None, 1, EVERY_ACTION, encoder, None) == [0, 3, 5]  # a rule: in action order
    probabilities = np.array([0.1, 0.2, 0.0, 0.3, 0.0, 0.4])
    assert _runner_ups(probabilities, 3, EVERY_ACTION, encoder, None) == [5, 1, 0]  # likeliest first
    assert _runner_ups(probabilities, 3, 1, encoder, None) == [5]  # a count: as before
    assert _runner_ups(None, 3, 1, encoder, None) == []


@pytest.mark.parametrize(("family", "agvs", "seed"), [("line", 18, 3), ("factory", 24, 4), ("loop", 20, 5)])
def test_never_worse_than_the_auto_guard_it_starts_from_and_valid(family, agvs, seed, compiled_from_any_size):
    instance = generate(family, agvs, seed, window_slack=1.0)
    for name in ("ppo", "rule:weighted_shortest"):
        policy, max_agvs = resolve(f"{name}@fullguard")
        full = full_guarded_rollout(policy, instance, max_agvs=max_agvs)
        assert full.schedule.violations() == []
        auto = auto_guarded_rollout(policy, instance, max_agvs=max_agvs)
        assert no_worse(full, auto), (name, full.objective, auto.objective)


def test_it_looks_ahead_from_more_than_the_driving_choice(monkeypatch, compiled_from_any_size):
    """On one instance, the alternatives it weighs: more look-aheads than decisions, and some of
    them from waiting (the wait action is among the alternatives wherever it is legal)."""
    instance = generate("factory", 30, 6, window_slack=1.0)
    policy, max_agvs = resolve("rule:weighted_shortest@fullguard")
    tried, auto_done = [], []
    vet, auto = PolicyGuard.vet, full_guard.auto_guarded_rollout

    def recording(guard, process, action, alternatives=()):
        if auto_done:  # the full look-ahead's decisions, not those of the auto guard before it
            tried.append((process.decision.can_wait, list(alternatives), action))
        return vet(guard, process, action, alternatives)

    def auto_then_record(*args, **kwargs):
        found = auto(*args, **kwargs)
        auto_done.append(True)
        return found

    monkeypatch.setattr(PolicyGuard, "vet", recording)
    monkeypatch.setattr(full_guard, "auto_guarded_rollout", auto_then_record)
    full_guarded_rollout(policy, instance, max_agvs=max_agvs)
    assert tried and sum(len(alternatives) for _, alternatives, _ in tried) > len(tried)
    wait = rollout_encoder(policy, instance, max_agvs).wait_action
    waits = [(alternatives, action) for can_wait, alternatives, action in tried if can_wait]
    assert waits and all(wait in alternatives or action == wait for alternatives, action in waits)


def test_above_its_size_it_is_the_auto_guard(compiled_from_any_size):
    instance = generate("line", 16, 7, window_slack=1.0)
    policy = make_policy("least_slack")
    full = full_guarded_rollout(policy, instance, full_guard_agvs=15)
    auto = auto_guarded_rollout(policy, instance)
    assert full.actions == auto.actions and full.objective == auto.objective


def test_the_suffix_parses_and_solves_from_the_cli(tmp_path, capsys):
    assert ProposerSpec.parse("ppo@fullguard") == ProposerSpec("ppo", True, "full")
    assert ProposerSpec.parse("rule:least_slack@fullguard") == ProposerSpec("rule:least_slack", True, "full")
    instance = tmp_path / "line.json"
    assert main(["generate", "--family", "line", "--agvs", "12", "--seed", "2", "--out", str(instance)]) == 0
    out = tmp_path / "s.json"
    assert main(["solve", str(instance), "--solver", "ppo@fullguard", "--out", str(out), "--json"]) == 0
    written = json.loads(out.read_text())
    assert written["solver"] == "ppo@fullguard"
    capsys.readouterr()
    assert main(["validate", str(instance), str(out)]) == 0
    result = rollout_result(generate("line", 12, 2), "rule:weighted_shortest@fullguard")
    assert result.status == "feasible" and result.schedule.violations() == []
