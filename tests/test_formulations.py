"""Model sizes and the relation between the paper and tight formulations."""

import json

import pytest

from agv_rl.catalog import load_instance, reference
from agv_rl.cli import main
from agv_rl.formulations.paper import build_paper_model, paper_values
from agv_rl.formulations.tight import tight_stats
from agv_rl.solvers import solve
from tests.conftest import agv, lane, make_instance
from tests.test_instance import PAPER


@pytest.mark.parametrize("name", PAPER)
def test_paper_sizes_equal_the_published_table(name):
    assert build_paper_model(load_instance(name)).stats() == reference(name)["ilp"]


@pytest.mark.parametrize("name", ["paper-tiny", "paper-7agv", "paper-21agv"])
def test_stats_cli_prints_the_published_sizes(name, capsys):
    assert main(["stats", name, "--formulation", "paper", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert {key: printed[key] for key in ("int", "bin", "eq", "ineq")} == reference(name)["ilp"]


def test_tight_model_is_smaller_and_fixes_identical_agvs():
    stats = tight_stats(load_instance("paper-12agv"))
    paper = reference("paper-12agv")["ilp"]
    assert stats["bool"] < paper["bin"] / 2  # one literal per pair, merged along lanes
    # AGVs 0-3 share route and weight (6 pairs), 4-5 (1), and 7,8,9,10,11 (10)
    assert stats["dominance_fixed_pairs"] == 6 + 1 + 10


def test_paper_values_satisfy_the_paper_model_for_an_optimal_schedule():
    instance = load_instance("paper-7agv")
    schedule = solve(instance, formulation="paper", time_limit=20, workers=1).schedule
    model = build_paper_model(instance)
    assert model.violated(paper_values(instance, schedule)) == []


def test_paper_model_rejects_a_broken_timetable():
    instance = load_instance("paper-4agv")
    schedule = solve(instance, time_limit=10, workers=1).schedule
    values = paper_values(instance, schedule)
    values["enter[0,s0]"] = values["leave[0,s0]"] - 1  # a stay shorter than the zone time
    assert [row.family for row in build_paper_model(instance).violated(values)] == ["zone_time"]


# Identical AGVs (same route and weight) with different releases, plus opposite traffic on a
# single track: dominance fixes orders, so compare against the paper model with a big M that
# is surely large enough (so that neither removes a schedule that could be optimal).
DOMINANCE_CASES = [
    make_instance(
        [lane("a", "b", 3, 2), lane("b", "c", 2, 1, single_track=True)],
        [
            agv(0, ["a", "b", "c"], 3),
            agv(1, ["a", "b", "c"], 0),
            agv(2, ["a", "b", "c"], 1),
            agv(3, ["c", "b", "a"], 0),
            agv(4, ["c", "b"], 2, weight=2),
            agv(5, ["b", "c"], 4),
        ],
        d_max=30,
        big_m=1000,
        name="identical-and-opposite",
    ),
    make_instance(
        [lane("a", "b", 1, 3), lane("b", "c", 4, 0)],
        [
            agv(0, ["a", "b"], 2, 3),
            agv(1, ["a", "b"], 2, 3),
            agv(2, ["b", "c"], 0),
            agv(3, ["b", "c"], 1),
            agv(4, ["c", "b", "a"], 0, 2),
        ],
        d_max=25,
        big_m=1000,
        name="equal-releases",
    ),
]


@pytest.mark.parametrize("instance", DOMINANCE_CASES, ids=lambda i: i.name)
def test_tight_and_paper_optima_agree_with_a_large_big_m(instance):
    tight = solve(instance, formulation="tight", time_limit=20, workers=1)
    paper = solve(instance, formulation="paper", time_limit=20, workers=1)
    assert tight.status == paper.status == "optimal"
    assert tight.objective == pytest.approx(paper.objective)


@pytest.mark.parametrize("name", ["paper-2agv", "paper-4agv", "paper-6agv", "paper-7agv"])
def test_tight_is_never_worse_than_paper(name):
    tight = solve(name, formulation="tight", time_limit=20, workers=1)
    paper = solve(name, formulation="paper", time_limit=20, workers=1)
    assert tight.status == paper.status == "optimal"
    assert tight.objective <= paper.objective + 1e-9


def test_in_dominance_order_keeps_the_timetable_valid_and_its_objective():
    from agv_rl.formulations.tight import in_dominance_order, interchangeable_groups
    from agv_rl.timetable import earliest_timetable

    instance = load_instance("paper-21agv")
    fcfs = solve(instance, solver="rule:fcfs").schedule
    # hand identical AGVs 7 and 8 (same route, releases 1 and 2) each other's place everywhere
    swapped = {z: [{7: 8, 8: 7}.get(a, a) for a in order] for z, order in fcfs.zone_orders.items()}
    schedule = earliest_timetable(instance, swapped, check_windows=False)
    ordered = in_dominance_order(schedule)
    assert ordered.violations() == []
    assert ordered.objective == pytest.approx(schedule.objective)
    for group in interchangeable_groups(instance):
        for zone in group[0].route:
            order = [a for a in ordered.zone_orders[zone] if a in {g.id for g in group}]
            assert order == [g.id for g in group]
