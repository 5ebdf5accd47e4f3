"""Dispatching rules: what each one picks, their timetables, and ``--solver rule:NAME``."""

from __future__ import annotations

import numpy as np
import pytest

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.errors import InputError
from agv_rl.generators import factory_instance, line_instance
from agv_rl.policies import RandomPolicy, make_policy, rollout, rule_names
from agv_rl.solvers import solve
from tests.conftest import lane, make_instance


def merge_instance():
    """Five AGVs meet at m; each rule prefers a different one (see the comments)."""

    def agv(agv_id, source, release, weight=1, tail=("q",), d_max=None):
        data = {"id": agv_id, "route": [source, "m", *tail], "release": release, "weight": weight}
        return data if d_max is None else {**data, "d_max": d_max}

    return make_instance(
        [
            lane("p0", "m", length=1),
            lane("p1", "m", length=1),
            lane("p2", "m", length=1),
            lane("p3", "m", length=10),
            lane("p4", "m", length=1),
            lane("m", "q", length=2),
        ],
        [
            agv(0, "p0", release=1),  # reaches m first, at 4: fcfs
            agv(1, "p1", release=2, weight=5),  # highest_weight
            agv(2, "p2", release=3, d_max=5),  # a window of 5 instead of 100: least_slack
            agv(3, "p3", release=0, tail=()),  # released first (but arrives at 12): earliest_release
            agv(4, "p4", release=3, tail=()),  # ends at m and arrives before 3: shortest_remaining
        ],
    )


@pytest.mark.parametrize(
    ("rule", "chosen"),
    [
        ("fcfs", 0),
        ("highest_weight", 1),
        ("least_slack", 2),
        ("earliest_release", 3),
        ("shortest_remaining", 4),
    ],
)
def test_each_rule_picks_its_candidate(rule, chosen):
    process = DispatchProcess(merge_instance())
    decision = process.decision
    assert decision.zone == "m" and [c.agv for c in decision.candidates] == [0, 1, 2, 4, 3]
    observation = Encoder().encode(process)
    action, _ = make_policy(rule).predict(observation, action_masks=observation["action_mask"])
    assert decision.candidates[action].agv == chosen


def smith_instance():
    """Three AGVs meet at m, all there by the time it is free: the quickest to finish per unit
    of weight (1) is neither the quickest (2), the heaviest (3) nor the first to come (3)."""
    return make_instance(
        [lane("p1", "m", 1), lane("p2", "m", 1), lane("p3", "m", 1), lane("m", "q", 4), lane("q", "r", 30)],
        [
            # per weight: (1 to come + 8 left) / 3, (1 + 2) / 0.5, (0 + 40) / 5
            {"id": 1, "route": ["p1", "m", "q"], "release": 1, "weight": 3},
            {"id": 2, "route": ["p2", "m"], "release": 1, "weight": 0.5},
            {"id": 3, "route": ["p3", "m", "q", "r"], "release": 0, "weight": 5},
        ],
    )


@pytest.mark.parametrize(
    ("rule", "chosen"),
    [("weighted_shortest", 1), ("shortest_remaining", 2), ("highest_weight", 3), ("fcfs", 3)],
)
def test_weighted_shortest_takes_the_least_time_per_weight(rule, chosen):
    process = DispatchProcess(smith_instance())
    decision = process.decision
    assert decision.zone == "m" and len(decision.candidates) == 3
    observation = Encoder().encode(process)
    action, _ = make_policy(rule).predict(observation, action_masks=observation["action_mask"])
    assert decision.candidates[action].agv == chosen
    assert make_policy(rule).choose(process) == action


def test_rules_accept_batched_observations():
    encoder = Encoder()
    single = encoder.encode(DispatchProcess(merge_instance()))
    batch = {key: np.stack([value, value]) for key, value in single.items()}
    actions, _ = make_policy("highest_weight").predict(batch)
    assert actions.tolist() == [1, 1]


def test_rule_names_and_aliases():
    assert rule_names() == [
        "fcfs",
        "earliest_release",
        "highest_weight",
        "least_slack",
        "shortest_remaining",
        "weighted_shortest",
    ]
    assert make_policy("Least-Slack") == make_policy("least_slack")
    with pytest.raises(InputError) as error:
        make_policy("nearest")
    assert error.value.field == "solver" and "rule:fcfs" in str(error.value)


# Objectives on paper-21agv (CP-SAT reaches 17.55, the paper's CPLEX 17.625). All weights are 1,
# so highest_weight breaks every tie the fcfs way and gives the same timetable.
@pytest.mark.parametrize(
    ("rule", "objective"),
    [("fcfs", 18.325), ("highest_weight", 18.325), ("least_slack", 18.025), ("shortest_remaining", 21.125)],
)
def test_rules_on_paper_21agv(rule, objective):
    result = solve("paper-21agv", f"rule:{rule}")
    assert result.status == "feasible" and result.solver == f"rule:{rule}"
    assert result.objective == pytest.approx(objective)
    assert result.schedule.violations() == [] and result.schedule.objective == result.objective


def test_a_rule_that_breaks_a_window_returns_no_timetable():
    result = solve("paper-21agv", "rule:earliest_release")
    assert result.status == "infeasible" and result.schedule is None and result.objective is None
    assert result.info["reason"].split(": ", 2)[1] == "window"
    assert result.info["objective_ignoring_windows"] > 17.55 and result.info["window_excess"] > 0


def test_solver_options_of_rules():
    # one set of options fits every solver: a rule accepts a time limit and workers
    plain = solve("paper-21agv", "rule:least_slack")
    limited = solve("paper-21agv", "rule:least_slack", time_limit=1, workers=2)
    assert limited.objective == plain.objective
    with pytest.raises(InputError, match=r"time_limit: must be a positive number of seconds \(got 0\)"):
        solve("paper-4agv", "rule:fcfs", time_limit=0)
    with pytest.raises(InputError, match="workers: must be at least 1"):
        solve("paper-4agv", "rule:fcfs", workers=0)
    with pytest.raises(InputError, match="formulation: is not an option of solver rule:fcfs"):
        solve("paper-4agv", "rule:fcfs", formulation="tight")
    guarded = solve("paper-21agv", "rule:least_slack@guard")
    assert (
        guarded.info["guard"]["overruled"] > 0
        and guarded.objective <= solve("paper-21agv", "rule:fcfs").objective
    )
    with pytest.raises(InputError, match="unknown rule"):
        solve("paper-4agv", "rule:nearest")
    assert (
        solve("paper-4agv", "rule:random", seed=3).objective
        == solve("paper-4agv", "rule:random", seed=3).objective
    )


def test_rollout_records_actions_that_replay_to_the_same_orders():
    instance = load_instance("paper-15agv")
    first = rollout(RandomPolicy(seed=5), instance)
    again = rollout(RandomPolicy(seed=5), instance)
    assert first.actions == again.actions and first.zone_orders == again.zone_orders
    encoder = Encoder()
    process = DispatchProcess(instance)
    for action in first.actions:
        encoder.apply(process, action)
    assert process.done and process.zone_orders() == first.zone_orders
    assert 64 in first.actions  # the random policy also waits


def test_solve_command_with_a_rule(capsys):
    assert main(["solve", "paper-6agv", "--solver", "rule:least_slack"]) == 0
    out = capsys.readouterr().out
    assert "paper-6agv: feasible with solver rule:least_slack" in out and "objective 3.225" in out
    assert main(["solve", "paper-21agv", "--solver", "rule:earliest_release"]) == 1
    assert "no timetable found" in capsys.readouterr().out
    assert main(["solve", "paper-6agv", "--solver", "rule:nearest"]) == 2
    assert "agv-rl: error: solver: unknown rule" in capsys.readouterr().err


@pytest.mark.parametrize("rule", rule_names())
def test_a_rule_choosing_from_the_process_takes_the_action_its_predict_takes(rule):
    """The rules' fast path (no observation) must agree with predict on the observation,
    ties included, on instances with many simultaneous candidates."""
    policy = make_policy(rule)
    rng = np.random.default_rng(5)
    for instance in (line_instance(40, 1), factory_instance(40, 2)):
        encoder = Encoder(64)
        process = DispatchProcess(instance)
        while not process.done:
            observation = encoder.encode(process)
            expected, _ = policy.predict(observation, action_masks=observation["action_mask"])
            assert policy.choose(process) == expected
            decision = process.decision
            process.dispatch(int(rng.integers(len(decision.candidates))))  # visit varied states
