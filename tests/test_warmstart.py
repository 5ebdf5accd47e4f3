"""Warm starts always end in validated timetables, whatever the proposal."""

import pytest

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError
from agv_rl.solvers import solve
from agv_rl.warmstart import Proposal, confident_pairs, evaluate_proposal, solve_warm
from tests.conftest import agv, lane, make_instance


@pytest.fixture(scope="module")
def optimal_12():
    return solve("paper-12agv", time_limit=60, workers=2)


def test_hint_from_the_optimal_orders_starts_at_the_optimum(optimal_12):
    instance = load_instance("paper-12agv")
    proposal = Proposal("test", optimal_12.schedule.zone_orders)
    result = solve_warm(instance, proposal, mode="hint", time_limit=5, workers=1).checked()
    warm = result.info["warm_start"]
    assert warm["objective"] == pytest.approx(9.175) and warm["window_violations"] == 0
    assert warm["first_objective"] == pytest.approx(9.175)
    assert result.objective == pytest.approx(9.175)


def _reversed_orders(instance):
    return {zone: list(reversed(ids)) for zone, ids in instance.agvs_at.items() if ids}


@pytest.mark.parametrize("mode", ["hint", "fix"])
def test_a_deliberately_bad_ordering_still_gives_a_valid_timetable(mode):
    instance = load_instance("paper-7agv")
    proposal = Proposal("reversed", _reversed_orders(instance))
    result = solve_warm(instance, proposal, mode=mode, time_limit=4, workers=1).checked()
    assert result.schedule is not None and result.schedule.violations() == []
    assert result.objective >= 4.25 - 1e-9


def test_window_breaking_orders_are_repaired_not_returned():
    instance = make_instance([lane("a", "b")], [agv(0, ["a"]), agv(1, ["a"]), agv(2, ["a"], 10)], d_max=3)
    late_first = Proposal("late-first", {"a": [2, 0, 1]})  # consistent, but 0 and 1 wait too long
    evaluated = evaluate_proposal(instance, late_first)
    assert evaluated.window_violations > 0 and evaluated.objective is None
    for mode in ("hint", "fix"):
        result = solve_warm(instance, late_first, mode=mode, time_limit=4, workers=1).checked()
        assert result.schedule.zone_orders == {"a": [0, 1, 2]}
        assert result.objective == pytest.approx((2 + 4 + 12) / 3)


def test_fix_mode_fixes_the_most_confident_pairs_then_releases(optimal_12):
    instance = load_instance("paper-12agv")
    orders = optimal_12.schedule.zone_orders
    confidence = {pair: 0.9 for pair in confident_pairs(Proposal("x", orders), 1.0)[:10]}
    proposal = Proposal("test", orders, confidence)
    chosen = confident_pairs(proposal, 0.1)
    assert set(chosen[:10]) == set(confidence)
    result = solve_warm(instance, proposal, mode="fix", fix_fraction=0.5, time_limit=6, workers=1)
    warm = result.checked().info["warm_start"]
    assert warm["fixed_pairs"] > 0 and len(warm["phases"]) == 2
    assert result.objective == pytest.approx(9.175)


def test_identical_agvs_out_of_release_order_still_hint_their_objective():
    # AGVs 0-3 of paper-21agv share route and weight; swap 0 and 1 in a good ordering
    instance = load_instance("paper-21agv")
    orders = propose_fcfs_orders(instance)
    swapped = {zone: [{0: 1, 1: 0}.get(a, a) for a in order] for zone, order in orders.items()}
    proposal = Proposal("swapped", swapped)
    evaluated = evaluate_proposal(instance, proposal)
    assert evaluated.window_violations == 0
    for mode in ("hint", "fix"):
        result = solve_warm(instance, proposal, mode=mode, time_limit=3, workers=1).checked()
        warm = result.info["warm_start"]
        assert warm["first_objective"] == pytest.approx(evaluated.objective)  # the hint was usable
        assert warm["phases"][0]["status"] != "infeasible"


def propose_fcfs_orders(instance):
    from agv_rl.proposers import propose

    return propose("rule:fcfs", instance).zone_orders


def test_a_valid_proposal_is_the_answer_when_the_solver_finds_nothing(monkeypatch):
    # CP-SAT given no chance to find a timetable: the proposal keeps the windows, so it answers
    import agv_rl.warmstart as warmstart
    from agv_rl.result import Result

    def nothing(instance, **options):
        return Result("unknown", "cpsat/tight", 0.01)

    monkeypatch.setattr(warmstart, "solve_cpsat", nothing)
    instance = load_instance("paper-21agv")
    proposal = Proposal("rule:fcfs", solve(instance, solver="rule:fcfs").schedule.zone_orders, seconds=0.02)
    result = warmstart.solve_warm(instance, proposal, time_limit=1)
    assert result.status == "feasible" and result.objective == pytest.approx(18.325)
    assert result.schedule.violations() == [] and result.history == ((0.02, result.objective),)
    assert "proposal" in result.info["warm_start"]["answer"]


@pytest.mark.parametrize("mode", ["hint", "fix"])
def test_a_deterministic_budget_makes_warm_starts_reproducible(mode):
    instance = load_instance("paper-15agv")
    proposal = Proposal("rule:fcfs", solve(instance, solver="rule:fcfs").schedule.zone_orders)
    budget = {"mode": mode, "time_limit": 60, "workers": 1, "deterministic_time": 0.3}
    first, second = (solve_warm(instance, proposal, **budget) for _ in range(2))
    assert first.objective == second.objective
    assert [v for _, v in first.history] == [v for _, v in second.history]
    assert [p["status"] for p in first.info["warm_start"]["phases"]] == [
        p["status"] for p in second.info["warm_start"]["phases"]
    ]


def test_the_lns_mode_refuses_a_deterministic_budget():
    instance = load_instance("paper-4agv")
    proposal = Proposal("rule:fcfs", solve(instance, solver="rule:fcfs").schedule.zone_orders)
    with pytest.raises(InputError, match="deterministic_time"):
        solve_warm(instance, proposal, mode="lns", deterministic_time=1.0)


def test_a_solver_that_finds_only_worse_timetables_does_not_replace_a_better_proposal(
    optimal_12, monkeypatch
):
    """A hint CP-SAT cannot complete in its time can leave it with a worse timetable than the
    proposal's own; the answer is then the proposal's, and the history starts with it."""
    import agv_rl.warmstart as warmstart
    from agv_rl.proposers import rollout_result

    instance = load_instance("paper-12agv")
    worse = rollout_result(instance, "rule:fcfs").checked()
    assert worse.objective > optimal_12.objective + 0.01
    monkeypatch.setattr(warmstart, "solve_cpsat", lambda *args, **kwargs: worse)
    proposal = Proposal("test", optimal_12.schedule.zone_orders, seconds=0.25)
    result = solve_warm(instance, proposal, mode="hint", time_limit=1, workers=1).checked()
    assert result.objective == pytest.approx(optimal_12.objective)
    assert result.schedule.violations() == []
    assert result.history[0] == (0.25, pytest.approx(optimal_12.objective))
    assert len(result.history) == 1  # the solver's worse timetables are no improvement
    warm = result.info["warm_start"]
    assert warm["first_objective"] == pytest.approx(worse.objective)  # still the solver's own
    assert "worse" in warm["answer"]
