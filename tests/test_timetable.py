"""Zone orders in, earliest timetable out."""

import pytest

from agv_rl.catalog import load_instance
from agv_rl.errors import OrdersInfeasible
from agv_rl.solvers import solve
from agv_rl.timetable import earliest_timetable
from tests.conftest import agv, lane, make_instance


@pytest.mark.parametrize("name", ["paper-2agv", "paper-4agv", "paper-6agv", "paper-7agv", "paper-12agv"])
def test_optimal_orders_give_the_optimal_objective(name):
    result = solve(name, time_limit=30, workers=1)
    assert result.status == "optimal"
    schedule = earliest_timetable(load_instance(name), result.schedule.zone_orders)
    assert schedule.violations() == []
    assert schedule.objective == pytest.approx(result.objective)


def test_earliest_times_respect_headway_and_exclusivity():
    inst = make_instance([lane("a", "b", length=3, headway=4)], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    schedule = earliest_timetable(inst, {"a": [0, 1], "b": [0, 1]})
    assert schedule.enter[(1, "a")] == 2  # enters as 0 leaves
    assert schedule.leave[(1, "a")] == 6  # but leaves a headway of 4 after 0 (at 2)
    assert schedule.violations() == []


def test_overtaking_orders_are_infeasible():
    inst = make_instance([lane("a", "b")], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    with pytest.raises(OrdersInfeasible, match="overtaking on lane a->b"):
        earliest_timetable(inst, {"a": [0, 1], "b": [1, 0]})


def test_head_on_orders_are_infeasible():
    inst = make_instance([lane("a", "b", single_track=True)], [agv(0, ["a", "b"]), agv(1, ["b", "a"])])
    with pytest.raises(OrdersInfeasible, match="head-on on the single track a-b"):
        earliest_timetable(inst, {"a": [0, 1], "b": [1, 0]})


def test_cyclic_orders_are_infeasible():
    # 0 goes a->b, 1 goes b->a on separate lanes; 1 first at a and 0 first at b is a wait cycle
    inst = make_instance([lane("a", "b")], [agv(0, ["a", "b"]), agv(1, ["b", "a"])])
    with pytest.raises(OrdersInfeasible, match="contradict each other"):
        earliest_timetable(inst, {"a": [1, 0], "b": [0, 1]})


def test_window_excess_is_reported_or_allowed():
    inst = make_instance([lane("a", "b")], [agv(0, ["a"], release=0), agv(1, ["a"], release=0)], d_max=1)
    with pytest.raises(OrdersInfeasible, match="AGV 1 cannot leave a before 4, past the end of its window 3"):
        earliest_timetable(inst, {"a": [0, 1]})
    loose = earliest_timetable(inst, {"a": [0, 1]}, check_windows=False)
    assert {v.family for v in loose.violations()} == {"window"}


def test_orders_must_cover_each_zone_exactly():
    inst = make_instance([lane("a", "b")], [agv(0, ["a"]), agv(1, ["a"])])
    with pytest.raises(OrdersInfeasible, match="exactly once"):
        earliest_timetable(inst, {"a": [0]})
    with pytest.raises(OrdersInfeasible, match="exactly once"):
        earliest_timetable(inst, {"a": [0, 0, 1]})
