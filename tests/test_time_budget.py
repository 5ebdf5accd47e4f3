"""A proposal's time budget: once it is spent the rollout finishes first come, first served.

The rollouts read ``time.perf_counter()`` through :mod:`agv_rl.policies.base`; the tests give it
a clock that ticks once per reading, so where a rollout is cut does not depend on the machine.
"""

import itertools
import json
import types

import pytest

from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.policies import base, make_policy, rollout
from agv_rl.policies.guard import RUNNER_UPS
from agv_rl.policies.ppo import load_bundle
from agv_rl.proposers import PROPOSAL_SHARE, proposal_budget, propose
from agv_rl.warmstart import evaluate_proposal, solve_warm


@pytest.fixture(scope="module")
def policy():
    return load_bundle()


@pytest.fixture
def ticking_clock(monkeypatch):
    """``perf_counter`` in the rollouts returns 0, 1, 2, ...: one tick per decision and a few more."""
    ticks = itertools.count()
    clock = types.SimpleNamespace(perf_counter=lambda: float(next(ticks)))
    monkeypatch.setattr(base, "time", clock)


def _instance(seed: int):
    return generate("factory" if seed % 2 else "line", 30 + 6 * seed, 500 + seed, window_slack=1.0)


def test_a_rollout_out_of_time_from_the_start_is_fcfs(policy):
    instance = _instance(1)
    fcfs = rollout(make_policy("fcfs"), instance)
    for guard in (False, True):
        cut = rollout(policy, instance, max_agvs=64, guard=guard, runner_ups=RUNNER_UPS, stop_at=-1.0)
        assert cut.cut_after == 0 and cut.actions == ()
        assert cut.zone_orders == fcfs.zone_orders
        assert cut.objective == pytest.approx(fcfs.objective)


@pytest.mark.parametrize("seed", range(4))
def test_a_cut_guarded_rollout_is_valid_and_never_worse_than_fcfs(policy, ticking_clock, seed):
    instance = _instance(seed)
    fcfs = rollout(make_policy("fcfs"), instance)
    whole = rollout(policy, instance, max_agvs=64, guard=True, runner_ups=RUNNER_UPS)
    assert whole.cut_after is None
    objectives = []
    for ticks in (4, whole.decisions // 3, 2 * whole.decisions // 3):
        stop_at = base.time.perf_counter() + ticks
        cut = rollout(policy, instance, max_agvs=64, guard=True, runner_ups=RUNNER_UPS, stop_at=stop_at)
        assert cut.cut_after is not None and 0 < cut.cut_after < whole.decisions
        assert cut.actions == whole.actions[: cut.cut_after]  # the same choices, up to the cut
        assert cut.schedule.violations() == [] or fcfs.window_excess > 0
        assert cut.window_excess <= fcfs.window_excess + 1e-9
        if fcfs.window_excess == 0:
            assert cut.objective <= fcfs.objective + 1e-9
        objectives.append(cut.objective)
    assert min(objectives) < fcfs.objective  # the choices made before the cut pay somewhere


def test_a_rule_is_cut_too(ticking_clock):
    instance = _instance(2)
    cut = rollout(make_policy("least_slack"), instance, guard=True, stop_at=base.time.perf_counter() + 10)
    assert cut.cut_after is not None and cut.cut_after > 0 and cut.schedule.violations() == []


def test_propose_with_no_time_left_proposes_fcfs_and_says_so():
    instance = _instance(3)
    fcfs = propose("rule:fcfs", instance)
    for spec in ("ppo", "ppo@autoguard", "rule:least_slack@guard", "ppo@learnedguard"):
        proposal = propose(spec, instance, time_budget=0.0)
        assert proposal.cut_after == 0, spec
        assert proposal.zone_orders == fcfs.zone_orders, spec
    sampled = propose("ppo", instance, samples=4, time_budget=0.0)
    assert sampled.zone_orders == fcfs.zone_orders  # no sample started after the budget
    with_fallback = propose("ppo", instance, fallback=True, time_budget=0.0)
    assert with_fallback.cut_after == 0 and with_fallback.fallback is not None


def test_propose_with_time_enough_is_the_whole_rollout():
    instance = _instance(0)
    free = propose("ppo", instance)
    budgeted = propose("ppo", instance, time_budget=600.0)
    assert budgeted.cut_after is None and free.cut_after is None
    assert budgeted.zone_orders == free.zone_orders


@pytest.mark.parametrize("budget", [-1.0, float("nan")])
def test_a_bad_time_budget_is_refused(budget):
    with pytest.raises(InputError, match="time_budget"):
        propose("ppo", _instance(0), time_budget=budget)


def test_the_warm_start_reports_where_its_proposal_was_cut():
    instance = _instance(1)
    proposal = propose("ppo", instance, time_budget=0.0)
    assert evaluate_proposal(instance, proposal).window_violations == 0
    result = solve_warm(instance, proposal, time_limit=1.0)
    assert result.info["warm_start"]["propose_cut_after"] == 0
    free = solve_warm(instance, propose("rule:fcfs", instance), time_limit=1.0)
    assert free.info["warm_start"]["propose_cut_after"] is None


def test_the_budget_is_a_share_of_the_time_limit():
    assert 0 < PROPOSAL_SHARE < 1
    assert proposal_budget(10.0) == pytest.approx(10.0 * PROPOSAL_SHARE)


def test_solve_cli_cuts_the_policy_at_its_time_limit_and_the_timetable_validates(tmp_path, capsys):
    from agv_rl.cli import main

    path, out = tmp_path / "f.json", tmp_path / "s.json"
    path.write_text(json.dumps(generate("factory", 80, 3, window_slack=1.0).to_dict()))
    # a rollout of 80 AGVs takes a tenth of a second or more, far past this limit
    assert main(["solve", str(path), "--solver", "ppo", "--time-limit", "0.001", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "out of time after" in printed and "first come, first served" in printed
    assert main(["validate", str(path), str(out)]) == 0
    assert main(["solve", str(path), "--solver", "ppo", "--json"]) == 0  # no limit given: no cut
    assert "cut_after" not in capsys.readouterr().out
