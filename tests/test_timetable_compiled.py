"""The compiled earliest timetable (agv_rl.timetable_jit) against the plain one it speeds up:
the same times on feasible orders, and on infeasible ones the plain path's own error."""

import random

import pytest

from agv_rl import timetable, timetable_jit
from agv_rl.catalog import load_instance
from agv_rl.errors import OrdersInfeasible
from agv_rl.generators import generate
from agv_rl.policies.base import rollout
from agv_rl.policies.rules import make_policy
from agv_rl.timetable import earliest_timetable

pytestmark = pytest.mark.skipif(
    timetable_jit.kernel() is None,
    reason="numba is not installed (pip install 'agv-rl[fast]') or AGV_RL_NO_JIT is set",
)


def _outcome(instance, orders, *, compiled, check_windows, monkeypatch):
    monkeypatch.setattr(timetable, "USE_COMPILED", compiled)
    monkeypatch.setattr(timetable, "COMPILED_FROM_VISITS", 0)
    try:
        found = earliest_timetable(instance, orders, check_windows=check_windows)
    except OrdersInfeasible as error:
        return str(error)
    return dict(found.enter), dict(found.leave)


def _perturbed(orders, rng):
    """The orders with one to three adjacent pairs swapped at random zones (often infeasible)."""
    changed = {zone: list(order) for zone, order in orders.items()}
    busy = [zone for zone, order in changed.items() if len(order) > 1]
    for _ in range(rng.randint(1, 3)):
        order = changed[rng.choice(busy)]
        i = rng.randrange(len(order) - 1)
        order[i], order[i + 1] = order[i + 1], order[i]
    return changed


@pytest.mark.parametrize(
    "instance",
    [
        pytest.param(load_instance("paper-21agv"), id="paper-21agv"),
        pytest.param(generate("factory", 60, 2, window_slack=1), id="factory-60"),
        pytest.param(generate("line", 60, 3, window_slack=1), id="line-60"),
        pytest.param(generate("loop", 50, 4, window_slack=1), id="loop-50"),  # single tracks
    ],
)
def test_the_compiled_timetable_equals_the_plain_one_or_fails_with_its_error(instance, monkeypatch):
    start = rollout(make_policy("fcfs"), instance).zone_orders
    rng = random.Random(5)
    cases = [start] + [_perturbed(start, rng) for _ in range(60)]
    feasible = infeasible = 0
    for orders in cases:
        for check_windows in (True, False):
            plain = _outcome(
                instance, orders, compiled=False, check_windows=check_windows, monkeypatch=monkeypatch
            )
            fast = _outcome(
                instance, orders, compiled=True, check_windows=check_windows, monkeypatch=monkeypatch
            )
            assert fast == plain
            infeasible += isinstance(plain, str)
            feasible += check_windows and not isinstance(plain, str)
    assert feasible > 1 and infeasible >= 1  # both kinds of case were compared


def test_the_kernel_itself_refuses_what_the_plain_path_refuses():
    """None from the kernel exactly where the plain path raises (so its message is the reason)."""
    instance = generate("loop", 50, 4, window_slack=1)
    tables = timetable_jit.tables_of(instance)
    start = rollout(make_policy("fcfs"), instance).zone_orders
    rng = random.Random(9)
    refused = kept = 0
    for _ in range(80):
        orders = _perturbed(start, rng)
        try:
            timetable._longest_paths(instance, timetable._difference_edges(instance, orders), {})
            plain_ok = True
        except OrdersInfeasible:
            plain_ok = False
        found = timetable_jit.earliest_times(tables, orders, check_windows=False)
        assert (found is not None) == plain_ok
        refused += found is None
        kept += found is not None
    assert refused and kept


def test_a_small_instance_waits_for_the_kernel_until_a_large_one_loaded_it(monkeypatch):
    small, large = load_instance("paper-21agv"), generate("factory", 150, 1)
    assert timetable._visits(small) < 400 <= timetable._visits(large)
    small_orders = rollout(make_policy("fcfs"), small).zone_orders
    large_orders = rollout(make_policy("fcfs"), large).zone_orders
    calls = []
    real = timetable_jit.earliest_times
    monkeypatch.setattr(timetable_jit, "earliest_times", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(timetable, "COMPILED_FROM_VISITS", 400)  # as in a fresh process
    first = earliest_timetable(small, small_orders)
    assert calls == []
    earliest_timetable(large, large_orders)
    assert calls == [1]
    assert earliest_timetable(small, small_orders).enter == first.enter and calls == [1, 1]


def test_a_frozen_past_takes_the_plain_path(monkeypatch):
    instance = load_instance("paper-21agv")
    orders = rollout(make_policy("fcfs"), instance).zone_orders
    monkeypatch.setattr(timetable, "COMPILED_FROM_VISITS", 0)
    monkeypatch.setattr(timetable_jit, "earliest_times", lambda *a: pytest.fail("the kernel ran"))
    agv = instance.agvs[0]
    later = {(agv.id, agv.route[0], False): instance.earliest_enter[(agv.id, agv.route[0])] + 3}
    schedule = earliest_timetable(instance, orders, check_windows=False, lower_bounds=later)
    assert schedule.enter[(agv.id, agv.route[0])] >= instance.earliest_enter[(agv.id, agv.route[0])] + 3


def test_tables_are_built_once_per_instance_and_let_go_with_it():
    import gc

    instance = generate("line", 12, 1)
    assert timetable_jit.tables_of(instance) is timetable_jit.tables_of(instance)
    key = id(instance)
    del instance
    gc.collect()
    assert key not in timetable_jit._TABLES
