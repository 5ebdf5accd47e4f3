"""dimod-exact: exhaustive enumeration reaches the optimum, and refuses what it cannot enumerate."""

from __future__ import annotations

import itertools

import pytest

pytest.importorskip("dimod")

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError, OrdersInfeasible
from agv_rl.instance import Instance
from agv_rl.quantum.exact import assignment_count
from agv_rl.solvers import solve
from agv_rl.timetable import earliest_timetable
from tests.conftest import agv, lane, make_instance


def best_by_enumerating_orders(instance: Instance) -> float | None:
    """The optimum by brute force over zone orders: each one's earliest timetable is optimal for it."""
    zones = [(zone, ids) for zone, ids in instance.agvs_at.items() if ids]
    best = None
    for choice in itertools.product(*(itertools.permutations(ids) for _, ids in zones)):
        orders = {zone: list(order) for (zone, _), order in zip(zones, choice, strict=True)}
        try:
            objective = earliest_timetable(instance, orders).objective
        except OrdersInfeasible:
            continue
        best = objective if best is None else min(best, objective)
    return best


def test_exact_reaches_the_optimum_on_paper_tiny():
    instance = load_instance("paper-tiny")
    result = solve(instance, "dimod-exact")
    assert result.status == "optimal" and result.bound == result.objective
    assert result.objective == pytest.approx(best_by_enumerating_orders(instance))
    assert result.info["assignments"] == 1024 and result.info["samples"] == 1024
    assert result.schedule.violations() == []


def test_exact_agrees_with_the_cpsat_proof():
    pytest.importorskip("agv_rl.solvers.cpsat")
    instance = load_instance("paper-tiny")
    proven = solve(instance, "cpsat", time_limit=10, workers=1)
    assert proven.status == "optimal"
    assert solve(instance, "dimod-exact").objective == pytest.approx(proven.objective)


def test_exact_judges_samples_by_our_validator_not_by_big_m():
    # paper-tiny's M = 5: some valid timetables break a big-M row, so the shares differ
    result = solve("paper-tiny", "dimod-exact")
    assert result.info["feasible_share"] >= result.info["sampler_feasible_share"] > 0
    spread = result.info["objective_spread"]
    assert (
        spread["min"] == result.objective
        and sum(spread["histogram"]["counts"]) == result.info["valid_samples"]
    )


def test_exact_refuses_what_it_cannot_enumerate():
    message = r"enumerate 5\.02e\+13 assignments, more than max_assignments=1000000"
    with pytest.raises(InputError, match=message):
        solve("paper-2agv", "dimod-exact")
    with pytest.raises(InputError, match="max_assignments=100"):
        solve("paper-tiny", "dimod-exact", max_assignments=100)


def test_exact_with_fixed_orders_enumerates_the_times_only():
    instance = make_instance(
        [lane("a", "b", length=1), lane("b", "c", length=1)],
        [agv(0, ["a", "b"]), agv(1, ["b", "c"], release=1), agv(2, ["c"], release=0)],
        d_max=1,
        big_m=20,
    )
    cold = solve(instance, "dimod-exact")
    assert cold.status == "optimal"
    assert cold.objective == pytest.approx(best_by_enumerating_orders(instance))
    warm = solve(instance, "dimod-exact", warm_start=cold)
    assert warm.status == "feasible" and warm.objective == pytest.approx(cold.objective)
    assert warm.info["assignments"] < cold.info["assignments"]
    assert warm.info["warm_start"]["fixed_order_variables"] == 4


def test_assignment_count_is_the_product_of_domain_sizes():
    from agv_rl.formulations.paper import build_paper_model

    assert assignment_count(build_paper_model(load_instance("paper-tiny"))) == 2**8 * 2**2
    assert assignment_count(build_paper_model(load_instance("paper-2agv"))) == 11**12 * 2**4
