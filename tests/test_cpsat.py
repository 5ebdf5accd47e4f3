"""CP-SAT solves: objectives against the paper's CPLEX figures, hints, fixings."""

import pytest

from agv_rl.catalog import load_instance, reference
from agv_rl.errors import InputError
from agv_rl.formulations.paper import build_paper_model, paper_values
from agv_rl.solvers import solve
from agv_rl.solvers.cpsat import objective_weights
from agv_rl.timetable import earliest_timetable


@pytest.mark.parametrize("name", ["paper-2agv", "paper-4agv", "paper-6agv", "paper-7agv", "paper-12agv"])
def test_tight_proves_the_published_cplex_objective(name):
    result = solve(name, time_limit=60, workers=2)
    assert result.status == "optimal"
    assert result.objective == pytest.approx(reference(name)["cplex_objective"])
    assert result.bound == pytest.approx(result.objective)
    assert result.gap == 0
    assert result.schedule.violations() == []
    assert result.history and result.history[-1][1] == pytest.approx(result.objective)


@pytest.mark.slow
def test_tight_proves_fifteen_agvs():
    result = solve("paper-15agv", time_limit=120, workers=2)
    assert result.status == "optimal"
    assert result.objective == pytest.approx(reference("paper-15agv")["cplex_objective"])


@pytest.mark.slow
def test_twenty_one_agvs_reach_the_published_objective_and_beat_it():
    # a deterministic budget with one worker: reproducible whatever else the machine does
    budget = {"time_limit": 300, "workers": 1, "seed": 0, "deterministic_time": 12}
    paper = solve("paper-21agv", formulation="paper", **budget)
    tight = solve("paper-21agv", formulation="tight", **budget)
    published = reference("paper-21agv")["cplex_objective"]
    assert paper.objective <= published + 1e-9
    assert tight.objective <= paper.objective + 1e-9
    assert paper.schedule.violations() == [] and tight.schedule.violations() == []
    # this budget reaches 17.55 (reproducible: one worker, deterministic time), below CPLEX's
    assert tight.objective == pytest.approx(17.55) and tight.objective < published - 1e-9
    # so the paper's M = 50 must cut this valid timetable off
    instance = load_instance("paper-21agv")
    broken = build_paper_model(instance).violated(paper_values(instance, tight.schedule))
    assert broken, "a better timetable that the paper model admits would contradict CPLEX"


def test_complete_hint_is_the_first_solution():
    optimal = solve("paper-12agv", time_limit=60, workers=2)
    hinted = solve("paper-12agv", time_limit=5, workers=1, hint=optimal.schedule)
    assert hinted.info["first_solution"]["objective"] == pytest.approx(optimal.objective)
    assert hinted.objective == pytest.approx(optimal.objective)


def test_hint_from_orders_on_paper_formulation_is_used():
    instance = load_instance("paper-7agv")
    optimal = solve(instance, time_limit=20, workers=1)
    hint = earliest_timetable(instance, optimal.schedule.zone_orders)
    hinted = solve(instance, formulation="paper", time_limit=5, workers=1, hint=hint)
    assert hinted.info["first_solution"]["objective"] == pytest.approx(4.25)


def test_fixed_orders_constrain_the_solve():
    instance = load_instance("paper-4agv")
    free = solve(instance, time_limit=10, workers=1)
    order = list(reversed(free.schedule.zone_orders["s2"]))
    fixed = solve(instance, time_limit=10, workers=1, fixed_orders={"s2": order})
    assert fixed.status == "optimal" and fixed.schedule.violations() == []
    assert fixed.schedule.zone_orders["s2"] == order
    assert fixed.objective >= free.objective
    assert fixed.info["fixed_order_pairs"] == len(order) * (len(order) - 1) // 2


def test_a_fixing_against_release_order_of_identical_agvs_is_not_infeasible():
    # AGVs 0 and 1 of paper-12agv are identical; the dominance fixing alone would pass 0 first
    instance = load_instance("paper-12agv")
    assert instance.agvs[0].route == instance.agvs[1].route
    tight = solve(instance, time_limit=30, workers=2, fixed_pairs=[(1, 0, "s0")])
    assert tight.status == "optimal" and tight.objective == pytest.approx(9.2)
    # the paper's big-M model (no dominance fixing) agrees within its time; it cannot do better
    paper = solve(instance, formulation="paper", time_limit=5, workers=2, fixed_pairs=[(1, 0, "s0")])
    assert paper.objective >= tight.objective - 1e-9
    for result in (tight, paper):
        assert result.schedule.violations() == []
        order = result.schedule.zone_orders["s0"]
        assert order.index(1) < order.index(0)


def test_fixed_orders_of_identical_agvs_the_other_way_keep_their_optimum():
    # the whole FCFS ordering with AGVs 0 and 1 swapped everywhere: a valid 9.4 timetable exists
    instance = load_instance("paper-12agv")
    fcfs = solve(instance, solver="rule:fcfs").schedule.zone_orders
    swap = {0: 1, 1: 0}
    swapped = {zone: [swap.get(a, a) for a in order] for zone, order in fcfs.items()}
    result = solve(instance, time_limit=10, workers=2, fixed_orders=swapped)
    assert result.status == "optimal"
    assert result.objective <= earliest_timetable(instance, swapped).objective + 1e-9


def test_fixed_times_hold():
    result = solve("paper-4agv", time_limit=10, workers=1, fixed_times={(0, "s1", "enter"): 12})
    assert result.schedule.enter[(0, "s1")] == 12


def test_bad_fixings_and_options_are_input_errors():
    with pytest.raises(InputError, match="fixed_orders"):
        solve("paper-4agv", time_limit=5, fixed_orders={"s9": [0, 1]})
    with pytest.raises(InputError, match="does not pass zone s0"):
        solve("paper-4agv", time_limit=5, fixed_pairs=[(0, 2, "s0")])
    with pytest.raises(InputError, match="formulation"):
        solve("paper-4agv", formulation="dense")
    with pytest.raises(InputError, match="unknown solver"):
        solve("paper-4agv", solver="cplex")
    with pytest.raises(InputError, match="not an option of solver cpsat"):
        solve("paper-4agv", beta=3)


def test_infeasible_windows_are_reported_without_a_timetable():
    from tests.conftest import agv, lane, make_instance

    crowded = make_instance([lane("a", "b")], [agv(i, ["a"]) for i in range(4)], d_max=3)
    result = solve(crowded, time_limit=5, workers=1)
    assert result.status == "infeasible" and result.schedule is None and result.objective is None


def test_objective_weights_are_exact_integers():
    from tests.conftest import agv, lane, make_instance

    instance = make_instance([lane("a", "b")], [agv(0, ["a"], weight=0.1), agv(1, ["b"], weight=3)], d_max=40)
    weights, scale = objective_weights(instance)
    assert weights[0] / scale == pytest.approx(0.1 / 40) and weights[1] / scale == pytest.approx(3 / 40)
    assert all(isinstance(w, int) for w in weights.values())


@pytest.mark.slow
def test_the_time_limit_counts_building_the_model(monkeypatch):
    """On large fleets building the model takes seconds (10 s at 500 AGVs); the limit is for the
    whole solve, so CP-SAT searches only for what is left (at least MIN_SEARCH_S)."""
    import time

    from agv_rl.generators import generate
    from agv_rl.solvers import cpsat

    slow_build = 1.0
    original = cpsat._fix_times

    def slow_fix_times(*args, **kwargs):  # a stand-in for a model that takes long to build
        time.sleep(slow_build)
        return original(*args, **kwargs)

    monkeypatch.setattr(cpsat, "_fix_times", slow_fix_times)
    instance = generate("factory", 100, 1)
    result = cpsat.solve_cpsat(instance, time_limit=1.2, workers=1)
    assert result.info["build_s"] >= slow_build
    # without the deadline CP-SAT would search 1.2 s after the build: about 2.5 s in all
    assert result.runtime < result.info["build_s"] + cpsat.MIN_SEARCH_S + 0.5
