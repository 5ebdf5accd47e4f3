"""Order moves: local search on zone orders, costed by the earliest timetable (agv_rl.lns.order_moves)."""

from __future__ import annotations

import pytest

from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.jit import NUMBA
from agv_rl.lns import solve_lns
from agv_rl.lns.order_moves import (
    MoveTables,
    OrderMoves,
    _carried,
    _previous_visits,
    _search,
    _zone_of,
    improve_orders,
)
from agv_rl.lns.search import LnsSettings
from agv_rl.proposers import propose
from agv_rl.timetable_jit import tables_of
from tests.conftest import SMALL_FLEETS, agv, fcfs, lane, make_instance

compiled_only = pytest.mark.skipif(NUMBA is None, reason="the moves arm needs numba's kernel")


@pytest.mark.parametrize("instance", SMALL_FLEETS.values(), ids=SMALL_FLEETS.keys())
def test_moves_improve_fcfs_and_what_they_return_is_valid(instance):
    start = fcfs(instance)
    outcome = improve_orders(instance, start, trials=3000, seed=1)
    assert outcome.schedule.violations() == []
    assert outcome.kept > 0 and outcome.schedule.objective < start.objective
    assert outcome.trials == 3000
    again = improve_orders(instance, start, trials=3000, seed=1)  # seeded: the same answer
    assert again.schedule.enter == outcome.schedule.enter and again.kept == outcome.kept


def test_an_improved_timetable_is_its_orders_earliest():
    instance = generate("factory", 60, 3, window_slack=1)
    from agv_rl.timetable import earliest_timetable

    better = improve_orders(instance, fcfs(instance), trials=2000, seed=0).schedule
    assert earliest_timetable(instance, better.zone_orders).leave == better.leave


def test_patience_stops_early_and_no_trials_return_the_start():
    instance = generate("line", 60, 2, window_slack=1)
    start = fcfs(instance)
    polished = improve_orders(instance, start, trials=20000, seed=0).schedule
    stalled = improve_orders(instance, polished, trials=20000, patience=50, seed=3)
    assert stalled.trials < 20000  # most moves from a polished start keep nothing
    assert stalled.schedule.objective <= polished.objective
    none = improve_orders(instance, start, trials=0)
    assert none.schedule is start and none.trials == none.kept == 0


@pytest.mark.parametrize(
    ("field", "options"),
    [
        ("trials", {"trials": -1}),
        ("reach", {"reach": 0}),
        ("patience", {"patience": 0}),
        ("trials", {"trials": 1.5}),
    ],
)
def test_bad_settings_name_the_field(field, options):
    instance = generate("line", 20, 1)
    with pytest.raises(InputError, match=field):
        improve_orders(instance, fcfs(instance), **options)


def shared_lane_instance():
    """AGVs 1 and 2 both drive a -> b -> c; AGV 3 crosses b only."""
    return make_instance(
        [lane("a", "b"), lane("b", "c"), lane("x", "b"), lane("b", "y")],
        [agv(1, ["a", "b", "c"]), agv(2, ["a", "b", "c"], release=1), agv(3, ["x", "b", "y"])],
    )


def test_a_move_carries_over_along_the_lanes_two_agvs_share():
    instance = shared_lane_instance()
    tables = tables_of(instance)
    orders = {"a": [1, 2], "b": [3, 1, 2], "c": [1, 2], "x": [3], "y": [3]}
    offsets, visits = tables.ordered_visits(orders)
    visits = visits.copy()
    position = visits.copy()
    position[visits] = range(len(visits))
    zone_of = _zone_of(offsets, visits, len(tables.keys))
    later, earlier = tables.visit_of[(2, "b")], tables.visit_of[(1, "b")]
    assert _carried(
        visits,
        position,
        later,
        earlier,
        True,
        zone_of,
        _previous_visits(tables),
        tables.next_visit,
        tables.zone_out,
    )
    moved = {
        zone: [tables.keys[v][0] for v in visits[offsets[z] : offsets[z + 1]]]
        for z, zone in enumerate(tables.zones)
    }
    # 2 before 1 at b, and so at a and c (the lanes they share); 3 keeps its place at b
    assert moved["b"] == [3, 2, 1] and moved["a"] == [2, 1] and moved["c"] == [2, 1]


@compiled_only
def test_the_compiled_search_and_the_plain_one_agree():
    import numpy as np

    instance = generate("factory", 40, 2, window_slack=1)
    tables = tables_of(instance)
    offsets, visits = tables.ordered_visits(fcfs(instance).zone_orders)
    draws = np.random.default_rng(5).integers(0, 2**31 - 1, size=(1500, 3), dtype=np.int64)
    moves = MoveTables.of(instance, tables, offsets, visits).arguments()
    arguments = [moves, draws, 6, 10_000, tables.kernel_arguments()]
    fast = _search(offsets, visits.copy(), *arguments)
    plain = _search.py_func(offsets, visits.copy(), *arguments)
    assert fast[0].tolist() == plain[0].tolist() and fast[1:] == plain[1:] and fast[1] > 0


@compiled_only
def test_the_search_tries_the_moves_arm_and_every_step_stays_valid():
    instance = generate("factory", 60, 3, window_slack=1)
    proposal = propose("rule:fcfs", instance)
    # no annealing first: it leaves little that single improving moves can still find
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0)
    result = solve_lns(instance, proposal, time_limit=3, workers=2, settings=settings)
    assert result.schedule.violations() == [] and result.info["lns"]["rejected_invalid"] == 0
    objectives = [value for _, value in result.history]
    assert objectives == sorted(objectives, reverse=True)
    moves = result.info["lns"]["kinds"]["moves"]
    assert moves["tries"] > 0 and moves["improvements"] > 0
    without = solve_lns(
        instance,
        proposal,
        time_limit=1,
        workers=2,
        settings=LnsSettings(whole_model_agvs=0, order_moves=False),
    )
    assert "moves" not in without.info["lns"]["kinds"]


def test_the_moves_arm_frees_no_agvs_and_settings_are_checked():
    assert OrderMoves().choose(None, 10, None) == []
    with pytest.raises(InputError, match="move_trials"):
        LnsSettings(move_trials=0)
    with pytest.raises(InputError, match="move_reach"):
        LnsSettings(move_reach=-2)
