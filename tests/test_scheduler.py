"""The Python API: planning, re-planning after each kind of change, and the frozen past."""

from __future__ import annotations

import random
from fractions import Fraction

import pytest

from agv_rl.catalog import load_instance
from agv_rl.changes import AddAgv, ChangeRoute, Delay, RemoveAgv, change_from_dict
from agv_rl.errors import InputError
from agv_rl.replan import build_replan
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.scheduler import PolicyUnavailable, Scheduler, resolve_policy
from agv_rl.solvers import solve
from agv_rl.timetable import earliest_timetable

QUICK = {"time_limit": 1.0, "workers": 1}


@pytest.fixture(scope="module")
def plan7() -> Result:
    """paper-7agv solved to optimality (objective 4.25); its timetable is deterministic enough."""
    result = Scheduler(**QUICK).schedule("paper-7agv")
    assert result.status == "optimal"
    return result


def assert_replanned(previous: Schedule, result: Result, now: int) -> Schedule:
    """Valid, and the past before ``now`` exactly as it happened; nothing new before ``now``."""
    schedule = result.schedule
    assert schedule is not None, result
    assert schedule.violations() == []
    old_ids = {agv.id for agv in previous.instance.agvs}
    for agv in schedule.instance.agvs:
        for zone in agv.route:
            for times, old in ((schedule.enter, previous.enter), (schedule.leave, previous.leave)):
                key = (agv.id, zone)
                was = old.get(key) if agv.id in old_ids else None
                if was is not None and was < now:
                    assert times[key] == was, f"past of AGV {agv.id} at {zone} moved"
                else:
                    assert times[key] >= now, f"AGV {agv.id} at {zone} scheduled before now"
    return schedule


def test_schedule_returns_a_validated_timetable(plan7):
    assert plan7.objective == pytest.approx(4.25)
    assert plan7.schedule.violations() == []


def test_reschedule_without_changes_keeps_a_valid_plan(plan7):
    result = Scheduler(**QUICK).reschedule(plan7, now=16)
    assert_replanned(plan7.schedule, result, 16)
    assert result.objective <= plan7.objective + 1e-9  # the old plan is still possible
    assert result.info["replan"]["hint_feasible"]


def test_delay_of_an_agv_on_a_lane_commits_its_next_event(plan7):
    # at 16 AGV 0 has left s1 (12) and drives to s2; it will not get there before 30
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[Delay(0, "s2", 30)])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.enter[(0, "s2")] >= 30
    committed = {(a, z, w) for a, z, w, _ in result.info["replan"]["committed"]}
    assert (0, "s2", "enter") in committed


def test_delay_of_an_agv_inside_a_zone_holds_it_there(plan7):
    # AGV 2 is in s3 (15-17); the lane s3-s2 has length 0, so entering s2 at 25 means leaving at 25
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[Delay(2, "s2", 25)])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.enter[(2, "s3")] == 15
    assert schedule.leave[(2, "s3")] >= 25 and schedule.enter[(2, "s2")] >= 25


def test_delay_of_an_agv_not_started_moves_its_release(plan7):
    # at 9 AGV 3 has not entered s4 (10); reaching s3 at 30 means starting at 30 - (2 + 5)
    result = Scheduler(**QUICK).reschedule(plan7, now=9, changes=[Delay(3, "s3", 30)])
    schedule = assert_replanned(plan7.schedule, result, 9)
    assert schedule.instance.agv_by_id[3].release == 23
    assert schedule.enter[(3, "s3")] >= 30


def test_delay_past_the_window_widens_it_without_moving_the_past(plan7):
    """The frozen past of AGV 0 lies at the start of its window; a delay to 70 lies past its end
    (56). The window grows upwards only, and the objective's weight/d_max stays the same."""
    previous = plan7.schedule
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[Delay(0, "s2", 70)])
    schedule = assert_replanned(previous, result, 16)
    new = schedule.instance
    agv0 = new.agv_by_id[0]
    assert new.window(agv0) > previous.instance.d_max
    assert new.enter_bounds(agv0, "s0")[0] == 0  # the past's window did not move
    assert schedule.enter[(0, "s2")] >= 70
    for agv in new.agvs:
        old = previous.instance.agv_by_id[agv.id]
        ratio_new = Fraction(str(agv.weight)) / new.window(agv)
        assert ratio_new == Fraction(str(old.weight)) / previous.instance.window(old)


def test_remove_agv_under_way(plan7):
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[RemoveAgv(3)])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert 3 not in schedule.instance.agv_by_id
    assert result.objective < plan7.objective


def test_add_agv_starts_no_sooner_than_now(plan7):
    new_agv = {"id": 7, "route": ["s0", "s1", "s2"], "release": 0, "weight": 1}
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[AddAgv(new_agv)])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.instance.agv_by_id[7].release == 16
    assert schedule.enter[(7, "s0")] >= 16


def test_change_route_keeps_the_reached_prefix(plan7):
    # AGV 3 left s4 at 12 and drives to s3: it may stop at s2 instead of going on to s0
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=[ChangeRoute(3, ["s4", "s3", "s2"])])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.instance.agv_by_id[3].route == ("s4", "s3", "s2")
    assert (3, "s0") not in schedule.enter


def test_change_route_of_an_agv_not_started(plan7):
    # AGV 0 enters s0 at 2: at now=2 it has not started, so any route goes
    result = Scheduler(**QUICK).reschedule(plan7, now=2, changes=[ChangeRoute(0, ["s4", "s3", "s2", "s1"])])
    schedule = assert_replanned(plan7.schedule, result, 2)
    assert schedule.instance.agv_by_id[0].release == 2 and schedule.enter[(0, "s4")] >= 2


def test_a_finished_agv_cannot_be_rerouted(plan7):
    # AGV 6 left s6, the end of its route, at 8
    with pytest.raises(InputError, match="finished its route") as caught:
        build_replan(plan7.schedule, 16, [ChangeRoute(6, ["s5", "s6"])])
    assert caught.value.field == "changes[0].route"


def test_elastic_windows_let_agvs_stuck_behind_a_delay_run_late(plan7):
    """At 11 AGV 2 drives from s4 to s3 and AGV 3, in s4, must follow it (no overtaking). Delaying
    AGV 2 to 60 pushes AGV 3 past its window (s3 by 56): strictly infeasible; elastic windows grow
    AGV 3's window and keep the objective's weights."""
    delay = [Delay(2, "s3", 60)]
    strict = Scheduler(**QUICK).reschedule(plan7, now=11, changes=delay)
    assert strict.schedule is None and strict.status in ("infeasible", "unknown")
    elastic = Scheduler(elastic_windows=True, **QUICK).reschedule(plan7, now=11, changes=delay)
    schedule = assert_replanned(plan7.schedule, elastic, 11)
    assert schedule.enter[(3, "s3")] > 56
    assert {"2", "3"} <= set(elastic.info["replan"]["widened_d_max"])
    assert elastic.info["replan"]["hint_feasible"]


def test_several_changes_at_once(plan7):
    changes = [
        RemoveAgv(4),
        AddAgv({"id": "late", "route": ["s6", "s5"], "release": 20, "weight": 2}),
        Delay(5, "s4", 26),
    ]
    result = Scheduler(**QUICK).reschedule(plan7, now=16, changes=changes)
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.enter[(5, "s4")] >= 26 and schedule.enter[("late", "s6")] >= 20


def test_chained_reschedules_keep_every_past(plan7):
    scheduler = Scheduler(**QUICK)
    first = scheduler.reschedule(plan7, now=12, changes=[Delay(3, "s3", 24)])
    assert_replanned(plan7.schedule, first, 12)
    assert first.schedule.instance.window(first.schedule.instance.agv_by_id[3]) > 40  # widened
    later = Delay(3, "s0", first.schedule.enter[(3, "s0")] + 3)
    second = scheduler.reschedule(first, now=20, changes=[later])
    assert_replanned(first.schedule, second, 20)
    assert second.schedule.enter[(3, "s0")] >= later.earliest_enter


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (Delay(0, "s1", 30), "changes[0].zone"),  # AGV 0 entered s1 at 10
        (Delay(0, "s6", 30), "changes[0].zone"),  # not on its route
        (Delay(42, "s1", 30), "changes[0].agv"),
        (RemoveAgv(42), "changes[0].agv"),
        (AddAgv({"id": 1, "route": ["s0"], "release": 0, "weight": 1}), "changes[0].agv.id"),
        (AddAgv({"id": 8, "route": ["s0", "s2"], "release": 0, "weight": 1}), "changes[0].agv.route[1]"),
        (ChangeRoute(3, ["s4", "s5"]), "changes[0].route"),  # it is already on the lane to s3
        (ChangeRoute(3, ["s4", "s3", "s9"]), "changes[0].route[2]"),
    ],
)
def test_bad_changes_name_the_field(plan7, change, field):
    with pytest.raises(InputError) as caught:
        build_replan(plan7.schedule, 16, [change])
    assert caught.value.field == field


def test_bad_now_is_an_input_error(plan7):
    with pytest.raises(InputError, match="now"):
        Scheduler(**QUICK).reschedule(plan7, now=-1)


def test_changes_read_from_json():
    assert change_from_dict({"kind": "delay", "agv": 3, "zone": "s2", "earliest_enter": 30}) == Delay(
        3, "s2", 30
    )
    assert change_from_dict({"kind": "change_route", "agv": 1, "route": ["a", "b"]}) == ChangeRoute(
        1, ("a", "b")
    )
    with pytest.raises(InputError, match=r"changes\[2\]\.kind"):
        change_from_dict({"kind": "explode"}, "changes[2]")
    with pytest.raises(InputError, match="earliest_enter"):
        change_from_dict({"kind": "delay", "agv": 3, "zone": "s2", "earliest_enter": 1.5})


def test_frozen_identical_agvs_out_of_release_order_stay_feasible():
    """AGVs 7 and 8 of paper-21agv are identical; a past where 8 went first must not be declared
    infeasible by the tight formulation's symmetry breaking (fixed in solvers/cpsat.py)."""
    instance = load_instance("paper-21agv")
    orders = {
        zone: list(order)
        # any timetable will do: deterministic work, not 1 s of a busy machine, bounds the search
        for zone, order in solve(
            instance, time_limit=30, workers=1, deterministic_time=2
        ).schedule.zone_orders.items()
    }
    for order in orders.values():
        if 7 in order and 8 in order:
            i, j = order.index(7), order.index(8)
            order[i], order[j] = order[j], order[i]
    swapped = earliest_timetable(instance, orders)
    fixed = {(a, "s4", "enter"): swapped.enter[(a, "s4")] for a in (7, 8)}
    assert solve(instance, time_limit=2, workers=1, fixed_times=fixed).status in ("optimal", "feasible")


# ----- policies ----------------------------------------------------------------------------
class OrdersOf:
    """A stand-in policy: proposes the zone orders of a known timetable."""

    name = "known-orders"

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule

    def zone_orders(self, instance):
        return self.schedule.zone_orders


def test_policy_object_warm_starts_the_solver(plan7):
    result = Scheduler(policy=OrdersOf(plan7.schedule), **QUICK).schedule("paper-7agv")
    assert result.objective == pytest.approx(4.25)
    assert result.info["warm_start"]["source"] == "known-orders"


def test_policy_without_solver_returns_its_own_timetable(plan7):
    result = Scheduler(policy=OrdersOf(plan7.schedule), solver=None).schedule("paper-7agv")
    assert result.solver == "policy:known-orders"
    assert result.objective == pytest.approx(4.25) and result.schedule.violations() == []


def test_bundled_policy_is_the_shipped_ppo_bundle():
    policy = resolve_policy("bundled")
    assert policy.name == "ppo"
    result = Scheduler(policy="bundled", **QUICK).schedule("paper-7agv")
    assert result.schedule.violations() == [] and result.info["warm_start"]["source"] == "ppo"


@pytest.mark.parametrize("warm_start", ["hint", "fix"])
def test_rule_proposer_as_policy(warm_start):
    result = Scheduler(policy="rule:fcfs", warm_start=warm_start, **QUICK).schedule("paper-7agv")
    assert result.objective == pytest.approx(4.25) and result.schedule.violations() == []
    assert result.info["warm_start"]["source"] == "rule:fcfs"


def test_bundled_policy_missing_bundle_is_a_clear_error(monkeypatch):
    import agv_rl.proposers

    def no_bundle(spec):
        raise InputError("policy", "zone-order-ppo.safetensors", "no such policy bundle")

    monkeypatch.setattr(agv_rl.proposers, "resolve", no_bundle)
    with pytest.raises(PolicyUnavailable, match="bundled policy cannot be loaded"):
        Scheduler(policy="bundled")
    with pytest.raises(InputError, match="no such policy bundle"):
        Scheduler(policy="/nowhere/bundle.safetensors")


def test_bad_configuration_is_rejected():
    with pytest.raises(InputError, match="warm_start"):
        Scheduler(warm_start="maybe")
    with pytest.raises(InputError, match="solver"):
        Scheduler(solver="no-such-solver")
    with pytest.raises(InputError, match="policy"):
        Scheduler(policy=42)


def test_reschedule_needs_a_solver_that_fixes_times(plan7):
    # a rule cannot keep the past fixed: refused by name, before anything is solved
    with pytest.raises(InputError, match="fixed_times"):
        Scheduler(solver="rule:fcfs", **QUICK).reschedule(plan7, now=5)


def test_fix_mode_reschedules_too(plan7):
    result = Scheduler(warm_start="fix", **QUICK).reschedule(plan7, now=16, changes=[Delay(0, "s2", 30)])
    assert_replanned(plan7.schedule, result, 16)


@pytest.mark.slow
def test_random_disturbances_on_21_agvs_keep_the_past():
    """Many re-plans of paper-21agv: random now, a random delay of an AGV still to move."""
    rng = random.Random(7)
    scheduler = Scheduler(time_limit=0.4, workers=1)
    plan = Scheduler(time_limit=1.0, workers=1).schedule("paper-21agv")
    for _ in range(12):
        now = rng.randrange(0, 40)
        ahead = [
            (agv.id, zone)
            for agv in plan.schedule.instance.agvs
            for zone in agv.route
            if plan.schedule.enter[(agv.id, zone)] >= now
        ]
        if not ahead:
            continue
        agv_id, zone = rng.choice(ahead)
        delay = Delay(agv_id, zone, plan.schedule.enter[(agv_id, zone)] + rng.randrange(1, 15))
        result = scheduler.reschedule(plan, now=now, changes=[delay])
        schedule = assert_replanned(plan.schedule, result, now)
        assert schedule.enter[(agv_id, zone)] >= delay.earliest_enter


def test_fix_mode_keeps_a_plan_that_has_identical_agvs_out_of_release_order():
    # AGVs 0 and 1 of paper-12agv are identical; a valid plan with them swapped used to make
    # the fixed phase "infeasible" (the dominance fixing wanted 0 first)
    from agv_rl.timetable import earliest_timetable

    instance = load_instance("paper-12agv")
    fcfs = Scheduler(solver="rule:fcfs", warm_start=None).schedule(instance).schedule.zone_orders
    swapped = {zone: [{0: 1, 1: 0}.get(a, a) for a in order] for zone, order in fcfs.items()}
    previous = earliest_timetable(instance, swapped)
    assert previous.violations() == [] and previous.objective == pytest.approx(9.4)
    result = Scheduler(warm_start="fix", time_limit=4, workers=1).reschedule(previous, now=0)
    assert result.status in ("feasible", "optimal") and result.objective <= 9.4 + 1e-9
    assert result.schedule.violations() == []


# ----- re-plans warm-started by a policy ---------------------------------------------------
@pytest.fixture(scope="module")
def random_plan7() -> Schedule:
    """A poor but valid plan of paper-7agv (rule:random, objective 6.4): a policy does better."""
    result = solve(load_instance("paper-7agv"), "rule:random")
    assert result.schedule is not None and result.schedule.violations() == []
    return result.schedule


def assert_never_worse(result: Result) -> None:
    """At least as good as each valid hint: the repaired previous plan and the policy's."""
    warm = result.info["warm_start"]
    for hint in (result.info["replan"]["hint_objective"], warm["objective"]):
        if hint is not None:
            assert result.objective <= hint + 1e-9


@pytest.mark.parametrize("policy", ["rule:fcfs", "bundled"])
@pytest.mark.parametrize("warm_start", ["hint", "fix"])
def test_a_policy_warm_starts_a_replan_and_the_past_stays(plan7, policy, warm_start):
    scheduler = Scheduler(policy=policy, warm_start=warm_start, **QUICK)
    result = scheduler.reschedule(plan7, now=16, changes=[Delay(0, "s2", 30)])
    schedule = assert_replanned(plan7.schedule, result, 16)
    assert schedule.enter[(0, "s2")] >= 30
    warm = result.info["warm_start"]
    assert warm["source"] == ("ppo" if policy == "bundled" else policy) and warm["mode"] == warm_start
    assert warm["objective"] is not None and warm["propose_s"] >= 0
    assert warm["hint"] in ("proposer", "repaired-previous")
    assert warm["used_as_hint"] == (warm["hint"] == "proposer")
    assert_never_worse(result)


@pytest.mark.parametrize("policy", ["rule:fcfs", "bundled"])
def test_a_better_policy_plan_replaces_the_repaired_one_as_hint(random_plan7, policy):
    result = Scheduler(policy=policy, **QUICK).reschedule(random_plan7, now=10)
    assert_replanned(random_plan7, result, 10)
    warm = result.info["warm_start"]
    assert warm["objective"] < result.info["replan"]["hint_objective"]  # 6.4 repaired
    assert warm["used_as_hint"] and warm["hint"] == "proposer"
    assert_never_worse(result)


def test_the_policy_plan_keeps_every_fixed_time(random_plan7):
    from agv_rl.proposers import propose
    from agv_rl.replan import proposed_hint

    replan = build_replan(random_plan7, 10, [Delay(0, "s3", 40)])
    proposed = proposed_hint(replan, propose("rule:fcfs", replan.instance).zone_orders)
    assert proposed.feasible and proposed.unusable is None
    assert replan.check(proposed.schedule) == [] and proposed.schedule.violations() == []
    fixed = replan.fixed_times
    assert fixed and all(
        (proposed.schedule.leave if w == "leave" else proposed.schedule.enter)[(a, z)] == t
        for (a, z, w), t in fixed.items()
    )


class Reversed:
    """A stand-in policy that knows nothing of the past: the previous orders backwards."""

    name = "reversed"

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule

    def zone_orders(self, instance):
        return {zone: list(reversed(order)) for zone, order in self.schedule.zone_orders.items()}


@pytest.mark.parametrize("now", [8, 16, 24])
def test_a_policy_against_the_past_is_put_back_in_order_or_refused(plan7, now):
    """Reversed orders contradict the past and every lane (at 8 they cannot be mended, at 16
    and 24 they can); either way the re-plan keeps the past."""
    result = Scheduler(policy=Reversed(plan7.schedule), **QUICK).reschedule(plan7, now=now)
    assert_replanned(plan7.schedule, result, now)
    warm = result.info["warm_start"]
    assert warm["source"] == "reversed"
    if warm["objective"] is None:  # its orders contradict themselves, or the past: said so
        assert "do not fit the frozen past" in warm["unusable"] and warm["hint"] == "repaired-previous"
    assert_never_worse(result)


def test_the_policy_of_one_replan_is_chosen_per_call(plan7):
    plain = Scheduler(**QUICK)
    with_rule = plain.reschedule(plan7, now=16, policy="rule:fcfs")
    assert with_rule.info["warm_start"]["source"] == "rule:fcfs"
    assert_replanned(plan7.schedule, with_rule, 16)
    none = Scheduler(policy="rule:fcfs", **QUICK).reschedule(plan7, now=16, policy=None)
    assert "warm_start" not in none.info
    cold = Scheduler(policy="rule:fcfs", warm_start=None, **QUICK).reschedule(plan7, now=16)
    assert "warm_start" not in cold.info
    with pytest.raises(InputError, match="warm_start"):
        plain.reschedule(plan7, now=16, policy="rule:nonsense")


# ----- agv-rl reschedule -------------------------------------------------------------------
def test_cli_reschedule_with_a_warm_start_keeps_the_past(plan7, tmp_path, capsys):
    import json

    from agv_rl.cli import main
    from agv_rl.instance import Instance

    previous = tmp_path / "plan.json"
    previous.write_text(json.dumps(plan7.to_dict()))
    changes = tmp_path / "changes.json"
    changes.write_text(json.dumps([{"kind": "delay", "agv": 0, "zone": "s2", "earliest_enter": 30}]))
    out, instance_out = tmp_path / "replan.json", tmp_path / "replan-instance.json"
    common = ["reschedule", "paper-7agv", str(previous), "--now", "16", "--time-limit", "1", "--workers", "1"]
    assert main([*common, "--changes", str(changes), "--warm-start", "rule:fcfs", "--mode", "fix",
                 "--out", str(out), "--instance-out", str(instance_out)]) == 0  # fmt: skip
    assert "rule:fcfs's plan" in capsys.readouterr().out

    replanned = Schedule.from_json(out.read_text(), Instance.from_json(instance_out.read_text()))
    assert_replanned(plan7.schedule, Result("feasible", "cli", 0, replanned.objective, None, replanned), 16)
    assert replanned.enter[(0, "s2")] >= 30
    for bad, field in (("rule:nope", "--warm-start: unknown rule"), ("dqn", "--warm-start: must be")):
        assert main([*common, "--warm-start", bad]) == 2
        assert field in capsys.readouterr().err
