"""The dispatch process: candidates, waits, corridor claims, times and the lower bound."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.dispatch import DispatchProcess, IllegalAction
from agv_rl.errors import OrdersInfeasible
from agv_rl.generators import FactoryLayout, factory_instance, line_instance
from agv_rl.instance import Instance
from agv_rl.policies import follow_orders
from agv_rl.timetable import earliest_timetable
from tests.conftest import agv, lane, make_instance


def random_rollout(instance: Instance, rng: random.Random) -> DispatchProcess:
    """Random legal choices, waiting included."""
    process = DispatchProcess(instance)
    while not process.done:
        decision = process.decision
        options = [*range(len(decision.candidates)), *([None] if decision.can_wait else [])]
        choice = rng.choice(options)
        if choice is None:
            process.wait()
        else:
            process.dispatch(choice)
    return process


def every_rollout(instance: Instance, limit: int = 20_000) -> list[DispatchProcess]:
    """Every masked-valid choice sequence, run to the end (replaying prefixes)."""
    finished: list[DispatchProcess] = []
    pending: list[tuple[int | None, ...]] = [()]
    while pending:
        prefix = pending.pop()
        process = DispatchProcess(instance)
        for choice in prefix:
            process.wait() if choice is None else process.dispatch(choice)
        if process.done:
            finished.append(process)
            continue
        decision = process.decision
        pending += [(*prefix, rank) for rank in range(len(decision.candidates))]
        if decision.can_wait:
            pending.append((*prefix, None))
        if len(finished) + len(pending) > limit:
            raise AssertionError(f"more than {limit} choice sequences")
    return finished


def assert_conflict_free(process: DispatchProcess) -> None:
    """The orders are accepted, times match the earliest timetable, only windows may break."""
    schedule = earliest_timetable(process.instance, process.zone_orders(), check_windows=False)
    for plan in process.plan.agvs:
        for k, zone in enumerate(plan.route):
            assert schedule.enter[(plan.id, zone)] == process.enter[plan.index][k]
            assert schedule.leave[(plan.id, zone)] == process.leave[plan.index][k]
    assert [v for v in schedule.violations() if v.family != "window"] == []
    assert process.lower_bound() == pytest.approx(schedule.objective, abs=1e-9)


# ----- the corridor that would deadlock without claims ---------------------------------------
def corridor_instance() -> Instance:
    """h drives w -> z -> x and g drives x -> z -> w over two single tracks.

    Were each track claimed on its own, h could take w-z while g takes x-z, and both would
    then wait at z for the track the other holds: a deadlock.
    """
    return make_instance(
        [lane("w", "z", length=2, single_track=True), lane("z", "x", length=2, single_track=True)],
        [agv(0, ["w", "z", "x"]), agv(1, ["x", "z", "w"]), agv(2, ["w", "z"], release=1)],
    )


def test_entering_a_corridor_claims_all_of_it_and_can_wait_for_the_other_direction():
    process = DispatchProcess(corridor_instance())
    decision = process.decision
    assert (decision.zone, [c.agv for c in decision.candidates]) == ("w", [0, 2])
    assert decision.can_wait and decision.waitable == (1,)  # 1 will use both tracks the other way
    assert decision.candidates[0].claims == ((("w", "z"), 1), (("x", "z"), -1))
    process.dispatch(0)  # AGV 0 claims w-z and z-x; AGV 1 may not enter from x until it is off
    assert all(c.agv != 1 for c in process.decision.candidates)


def test_every_choice_sequence_on_the_corridor_ends_conflict_free():
    finished = every_rollout(corridor_instance())
    assert len(finished) > 3
    for process in finished:
        assert_conflict_free(process)
    orders = {tuple(process.zone_orders()["z"]) for process in finished}
    assert (0, 2, 1) in orders and (1, 0, 2) in orders  # both directions can go first


@pytest.mark.parametrize("name", ["paper-tiny", "paper-2agv", "paper-4agv"])
def test_every_choice_sequence_on_small_paper_instances_ends_conflict_free(name):
    finished = every_rollout(load_instance(name))
    for process in finished:
        assert_conflict_free(process)
    best = min(process.schedule().objective for process in finished)
    optimum = {"paper-tiny": 28.0, "paper-2agv": 4.0, "paper-4agv": 8.2}[name]
    assert best == pytest.approx(optimum)  # CP-SAT's proven optimum is among them


def corridor_crossing() -> Instance:
    """0 enters the corridor u-v-w at 0; 1 enters it from w at 20 and leaves it at v for y."""
    return make_instance(
        [
            lane("u", "v", length=2, single_track=True),
            lane("v", "w", length=2, single_track=True),
            lane("v", "y", length=2),
        ],
        [agv(0, ["u", "v", "w"]), agv(1, ["w", "v", "y"], release=20)],
    )


def test_orders_that_let_the_later_agv_through_first_are_followed_by_waiting():
    # conflict-free: 1 passes w and v while 0 waits on u-v; the replay waits at u so that 1 is
    # dispatched into the corridor before 0 claims all of it
    orders = {"u": [0], "v": [1, 0], "w": [1, 0], "y": [1]}
    assert earliest_timetable(corridor_crossing(), orders).violations() == []
    process = follow_orders(corridor_crossing(), orders)
    assert process.zone_orders() == orders and process.log[0].agv is None
    assert process.enter[0][1] == 20 + 2 + 2 + 2  # 0 enters v once 1 has left it


def test_orders_the_process_cannot_produce_are_reported():
    inst = make_instance([lane("a", "b")], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    with pytest.raises(OrdersInfeasible, match="could not follow the order at zone b: it gave \\[0, 1\\]"):
        follow_orders(inst, {"a": [0, 1], "b": [1, 0]})


def test_paper_orders_from_random_rollouts_replay_exactly():
    rng = random.Random(3)
    inst = load_instance("paper-21agv")
    for _ in range(10):
        orders = random_rollout(inst, rng).zone_orders()
        assert follow_orders(inst, orders).zone_orders() == orders


# ----- lanes, zones and waiting --------------------------------------------------------------
def test_lane_queues_forbid_overtaking():
    # 1 is released later but only 0's lane is long: 1 could reach b first, yet may not
    inst = make_instance(
        [lane("a", "b", length=5, headway=3)], [agv(0, ["a", "b"]), agv(1, ["a", "b"], release=1)]
    )
    process = DispatchProcess(inst)
    process.dispatch(0)  # 0 passes a first
    assert process.done  # the rest has no rival: 1 passes a, then both b in the same order
    assert process.zone_orders() == {"a": [0, 1], "b": [0, 1]}
    assert process.leave[1][0] == 5  # 1 leaves a a headway of 3 after 0 (left at 2)
    assert_conflict_free(process)


def test_waiting_keeps_the_zone_for_an_agv_on_its_way():
    # 0 is at m from the start; 1 is released at p at 3 and reaches m at 3 + 2 + 4 = 9
    inst = make_instance(
        [lane("p", "m", length=4), lane("m", "q", length=1)],
        [agv(0, ["m", "q"]), agv(1, ["p", "m"], release=3)],
    )
    process = DispatchProcess(inst)
    decision = process.decision
    assert (decision.zone, [c.agv for c in decision.candidates], decision.waitable) == ("m", [0], (1,))
    assert decision.can_wait  # p has a ready passage too, so waiting cannot stall
    process.wait()
    decision = process.decision  # p went automatically, and 1 is now a candidate at m
    assert decision.zone == "m" and [c.agv for c in decision.candidates] == [0, 1]
    assert [c.arrival for c in decision.candidates] == [0, 9]
    assert not decision.can_wait  # nobody else is on the way
    process.dispatch(1)
    assert process.done
    assert process.zone_orders()["m"] == [1, 0]
    assert (process.enter[1][1], process.leave[1][1], process.enter[0][0]) == (9, 11, 11)
    assert [step.agv for step in process.log] == [None, 1, 1, 0, 0]
    assert_conflict_free(process)


def test_passages_without_a_rival_go_automatically():
    apart = make_instance([lane("a", "b"), lane("c", "d")], [agv(0, ["a", "b"]), agv(1, ["c", "d"])])
    process = DispatchProcess(apart)
    assert process.done and process.decisions == 0 and process.passed == 4
    # at b, 0 may wait for 1, which has yet to pass c; a was passed without asking
    shared = make_instance(
        [lane("a", "b"), lane("c", "b")], [agv(0, ["a", "b"]), agv(1, ["c", "b"], release=50)]
    )
    process = DispatchProcess(shared)
    decision = process.decision
    assert (decision.zone, [c.agv for c in decision.candidates], decision.can_wait) == ("b", [0], True)
    assert process.passed == 1
    process.dispatch(0)  # then c and b for 1 have no rival left
    assert process.done and process.zone_orders()["b"] == [0, 1] and process.decisions == 1


def test_illegal_choices_raise_clear_errors():
    process = DispatchProcess(load_instance("paper-21agv"))
    count = len(process.decision.candidates)
    with pytest.raises(IllegalAction, match=f"candidate {count} does not exist at zone s0"):
        process.dispatch(count)
    inst = make_instance([lane("a", "b")], [agv(0, ["a"]), agv(1, ["a"])])
    small = DispatchProcess(inst)
    with pytest.raises(IllegalAction, match="waiting at zone a is not allowed: no other AGV"):
        small.wait()
    small.dispatch(1)
    with pytest.raises(IllegalAction, match="the process is finished"):
        small.dispatch(0)
    assert small.zone_orders() == {"a": [1, 0]}


def test_lower_bound_only_grows_and_ends_at_the_objective():
    rng = random.Random(7)
    inst = load_instance("paper-21agv")
    for _ in range(20):
        process = DispatchProcess(inst)
        bounds = [process.lower_bound()]
        while not process.done:
            process.dispatch(rng.randrange(len(process.decision.candidates)))
            bounds.append(process.lower_bound())
        final = process.schedule().objective
        assert bounds == sorted(bounds)
        assert bounds[-1] == pytest.approx(final)
        assert bounds[0] >= process.plan.initial_bound - 1e-12


def test_first_come_first_served_on_paper_21agv():
    process = DispatchProcess(load_instance("paper-21agv"))
    first = process.decision
    assert first.zone == "s0"
    assert [c.agv for c in first.candidates] == [0, 1, 2, 3, 4, 5]  # released 0..5 at s0
    assert [c.arrival for c in first.candidates] == [0, 1, 2, 3, 4, 5]
    while not process.done:
        process.dispatch(0)
    assert process.decisions == 70 and process.passed == 84
    assert process.schedule().objective == pytest.approx(18.325)
    assert process.window_excess == 0


def test_window_excess_is_measured_in_windows():
    inst = make_instance([lane("a", "b")], [agv(0, ["a"]), agv(1, ["a"]), agv(2, ["a"])], d_max=1)
    process = DispatchProcess(inst)
    process.dispatch(0)
    process.dispatch(0)  # 0, 1, 2 in turn: 1 enters at 2 (1 late), 2 enters at 4 (3 late)
    assert process.zone_orders() == {"a": [0, 1, 2]}
    assert process.window_excess == pytest.approx(1 + 3)
    assert {v.family for v in process.schedule().violations()} == {"window"}


# ----- random rollouts on every kind of instance ---------------------------------------------
@pytest.mark.parametrize("name", bundled_names())
def test_random_rollouts_on_paper_instances_are_conflict_free(name):
    rng = random.Random(name)
    for _ in range(30):
        assert_conflict_free(random_rollout(load_instance(name), rng))


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    family=st.sampled_from(["line", "factory"]),
    agvs=st.integers(1, 24),
    seed=st.integers(0, 10_000),
    rows=st.integers(2, 4),
    columns=st.integers(2, 4),
    single_track_share=st.sampled_from([0.0, 0.3, 0.7, 1.0]),
    extra_edge_share=st.sampled_from([0.0, 0.4, 1.0]),
    choices=st.randoms(use_true_random=False),
)
def test_random_masked_rollouts_on_generated_instances_are_conflict_free(
    family, agvs, seed, rows, columns, single_track_share, extra_edge_share, choices
):
    if family == "line":
        inst = line_instance(agvs, seed)
    else:
        layout = FactoryLayout(rows, columns, extra_edge_share, single_track_share)
        inst = factory_instance(agvs, seed, layout)
    for _ in range(3):
        assert_conflict_free(random_rollout(inst, choices))


def fresh_scan(process: DispatchProcess) -> dict:
    """Every AGV's next passage looked at afresh, grouped as _ready_by_zone groups its cache."""
    ready: dict = {}
    for plan in process.plan.agvs:
        position = process.position[plan.index]
        if position < len(plan.route):
            candidate = process._candidate(plan.index, position)
            if candidate is not None:
                ready.setdefault(candidate.zone, []).append(candidate)
    return ready


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    agvs=st.integers(2, 30),
    seed=st.integers(0, 10_000),
    single_track_share=st.sampled_from([0.0, 0.5, 1.0]),
    choices=st.randoms(use_true_random=False),
)
def test_the_candidate_cache_always_equals_a_fresh_scan(agvs, seed, single_track_share, choices):
    layout = FactoryLayout(3, 3, 0.4, single_track_share)
    for instance in (line_instance(agvs, seed), factory_instance(agvs, seed, layout)):
        process = DispatchProcess(instance)
        twin = None
        while not process.done:
            assert process._ready_by_zone() == fresh_scan(process)
            decision = process.decision
            if decision.can_wait and choices.random() < 0.2:
                process.wait()
            else:
                process.dispatch(choices.randrange(len(decision.candidates)))
            if twin is None and choices.random() < 0.3:
                twin = process.clone(bounds=False)  # copies go on with a cache of their own
        while twin is not None and not twin.done:
            assert twin._ready_by_zone() == fresh_scan(twin)
            twin.dispatch(0)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    agvs=st.integers(2, 30),
    seed=st.integers(0, 10_000),
    single_track_share=st.sampled_from([0.0, 0.5, 1.0]),
    choices=st.randoms(use_true_random=False),
)
def test_the_fast_first_come_finish_equals_dispatching_the_first_candidate(
    agvs, seed, single_track_share, choices
):
    layout = FactoryLayout(3, 3, 0.4, single_track_share)
    for instance in (line_instance(agvs, seed), factory_instance(agvs, seed, layout)):
        process = DispatchProcess(instance)
        for _ in range(choices.randrange(0, 8)):  # some random choices, waits included, first
            if process.done:
                break
            decision = process.decision
            if decision.can_wait and choices.random() < 0.3:
                process.wait()
            else:
                process.dispatch(choices.randrange(len(decision.candidates)))
        slow, fast = process.clone(bounds=False), process.clone(bounds=False)
        while not slow.done:
            assert slow._zone_enter == {z: min(c.enter for c in f) for z, f in fresh_scan(slow).items()}
            slow.dispatch(0)
        assert fast.finish_first_come() is True and fast.done
        assert fast.zone_orders() == slow.zone_orders()
        assert (fast.enter, fast.leave) == (slow.enter, slow.leave)
        assert fast.window_excess == slow.window_excess and fast.objective() == slow.objective()


def test_the_fast_first_come_finish_gives_up_once_past_the_excess_allowed():
    instance = line_instance(30, 3)
    tight = Instance.from_dict({**instance.to_dict(), "d_max": 4})  # FCFS breaks windows here
    process = DispatchProcess(tight)
    full = process.clone(bounds=False)
    assert full.finish_first_come() and full.window_excess > 0
    partial = process.clone(bounds=False)
    assert partial.finish_first_come(give_up_above=0.0) is False
    assert not partial.done and 0 < partial.window_excess <= full.window_excess
    assert partial.decision is not None  # left at its next decision, usable
