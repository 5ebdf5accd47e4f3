"""The validator: one crafted violation per constraint family, and JSON round trips."""

import pytest

from agv_rl.catalog import load_instance
from agv_rl.errors import ScheduleError
from agv_rl.schedule import Schedule
from agv_rl.solvers import solve
from tests.conftest import agv, lane, make_instance, timetable


def families(schedule):
    return sorted({v.family for v in schedule.violations()})


def test_feasible_hand_made_schedule_has_no_violations():
    inst = make_instance([lane("a", "b", length=3, headway=3)], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    schedule = timetable(inst, {0: [("a", 0, 2), ("b", 5, 7)], 1: [("a", 3, 5), ("b", 8, 10)]})
    assert schedule.violations() == []
    assert schedule.objective == pytest.approx((7 + 10) / 100)
    assert schedule.zone_orders == {"a": [0, 1], "b": [0, 1]}


def test_window():
    inst = make_instance([lane("a", "b")], [agv(0, ["a", "b"], release=4)], d_max=5)
    schedule = timetable(inst, {0: [("a", 3, 5), ("b", 20, 22)]})
    found = schedule.violations()
    assert families(schedule) == ["window"]
    messages = " ".join(map(str, found))
    assert "AGV 0 enters a at 3, outside its window [4, 9]" in messages
    assert "AGV 0 enters b at 20, outside its window [9, 14]" in messages


def test_zone_time():
    inst = make_instance([lane("a", "b")], [agv(0, ["a", "b"])])
    schedule = timetable(inst, {0: [("a", 3, 4), ("b", 8, 10)]})
    assert families(schedule) == ["zone_time"]
    assert "stays 1 in a, less than the zone time 2" in str(schedule.violations()[0])


def test_passing_time():
    inst = make_instance([lane("a", "b", length=3)], [agv(0, ["a", "b"])])
    schedule = timetable(inst, {0: [("a", 0, 3), ("b", 5, 7)]})
    assert families(schedule) == ["passing"]
    assert "sooner than the lane length 3" in str(schedule.violations()[0])


def test_zone_exclusivity():
    inst = make_instance([lane("a", "b")], [agv(0, ["a"]), agv(1, ["a"])])
    schedule = timetable(inst, {0: [("a", 0, 2)], 1: [("a", 1, 3)]})
    assert families(schedule) == ["zone_exclusivity"]
    violation = schedule.violations()[0]
    assert violation.agvs == (0, 1) and violation.zone == "a"


def test_headway():
    inst = make_instance([lane("a", "b", length=3, headway=3)], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    schedule = timetable(inst, {0: [("a", 0, 2), ("b", 10, 12)], 1: [("a", 2, 4), ("b", 12, 14)]})
    assert families(schedule) == ["headway"]
    assert "2 apart, less than the headway 3" in str(schedule.violations()[0])


def test_no_overtaking():
    inst = make_instance([lane("a", "b", length=3, headway=3)], [agv(0, ["a", "b"]), agv(1, ["a", "b"])])
    schedule = timetable(inst, {0: [("a", 0, 2), ("b", 20, 22)], 1: [("a", 5, 7), ("b", 10, 12)]})
    assert families(schedule) == ["no_overtaking"]
    assert "AGV 1 overtakes 0 on the lane a->b" in str(schedule.violations()[0])


def test_single_track_head_on():
    inst = make_instance(
        [lane("a", "b", length=3, single_track=True)], [agv(0, ["a", "b"]), agv(1, ["b", "a"])]
    )
    # 0 passes a first, 1 passes b first: both are on the one track between 2..5 and 5..8
    schedule = timetable(inst, {0: [("a", 0, 2), ("b", 5, 7)], 1: [("b", 3, 5), ("a", 8, 10)]})
    assert families(schedule) == ["single_track"]
    assert "meet head-on on the single track a-b" in str(schedule.violations()[0])


def test_single_track_in_turn_is_fine():
    inst = make_instance(
        [lane("a", "b", length=3, single_track=True)], [agv(0, ["a", "b"]), agv(1, ["b", "a"])]
    )
    schedule = timetable(inst, {0: [("a", 0, 2), ("b", 5, 7)], 1: [("b", 7, 9), ("a", 12, 14)]})
    assert schedule.violations() == []


def test_schedule_json_round_trip():
    result = solve("paper-7agv", time_limit=10, workers=1)
    text = result.schedule.to_json()
    again = Schedule.from_json(text, load_instance("paper-7agv"))
    assert again.enter == result.schedule.enter and again.leave == result.schedule.leave
    assert again.objective == pytest.approx(4.25)
    assert again.zone_orders == result.schedule.zone_orders
    assert again.violations() == []


def test_schedule_from_dict_names_bad_fields():
    instance = load_instance("paper-2agv")
    good = solve(instance, time_limit=5, workers=1).schedule.to_dict()
    with pytest.raises(ScheduleError, match=r"agvs\[0\]\.zones\[1\]\.enter: must be an integer time"):
        bad = {**good, "agvs": [dict(good["agvs"][0]), good["agvs"][1]]}
        bad["agvs"][0]["zones"] = [dict(z) for z in good["agvs"][0]["zones"]]
        bad["agvs"][0]["zones"][1]["enter"] = "soon"
        Schedule.from_dict(bad, instance)
    with pytest.raises(ScheduleError, match=r"^agvs: AGV 1 is missing \(got \[0\]\)$"):
        Schedule.from_dict({**good, "agvs": good["agvs"][:1]}, instance)
    with pytest.raises(ScheduleError, match=r"^agvs\[id=0\]\.zones: AGV 0 has no enter time for this zone"):
        one_short = {**good["agvs"][0], "zones": good["agvs"][0]["zones"][1:]}
        Schedule.from_dict({**good, "agvs": [one_short, good["agvs"][1]]}, instance)
    with pytest.raises(ScheduleError, match=r"agvs\[2\]\.id: this AGV is listed twice"):
        Schedule.from_dict({**good, "agvs": [*good["agvs"], good["agvs"][0]]}, instance)
    with pytest.raises(ScheduleError, match=r"agvs\[0\]\.zones\[0\]\.zone: must be a zone name"):
        unhashable = {**good["agvs"][0], "zones": [{"zone": ["s1"], "enter": 0, "leave": 2}]}
        Schedule.from_dict({**good, "agvs": [unhashable, good["agvs"][1]]}, instance)
    with pytest.raises(ScheduleError, match="not for 'paper-2agv'"):
        Schedule.from_dict({**good, "instance": "paper-4agv"}, instance)


def test_the_exclusivity_check_stops_early_yet_reports_every_overlapping_pair():
    """The check leaves a zone's order at the first AGV entering after the current one left;
    on timetables with random overlaps it must report what a check of every pair reports."""
    import random

    from agv_rl.generators import factory_instance
    from agv_rl.policies.rules import solve_with_rule
    from agv_rl.schedule import Schedule, Violation

    instance = factory_instance(40, 3)
    base = solve_with_rule(instance, "fcfs").schedule
    rng = random.Random(0)
    for _ in range(10):
        enter = {key: time + rng.choice((0, 0, -3, 2)) for key, time in base.enter.items()}
        leave = {key: max(enter[key], time + rng.choice((0, 0, 4))) for key, time in base.leave.items()}
        broken = Schedule(instance, enter, leave)
        every_pair = [
            Violation(
                "zone_exclusivity",
                (a, b),
                zone,
                f"AGVs {a} [{enter[(a, zone)]}, {leave[(a, zone)]}] and {b} [{enter[(b, zone)]}, "
                f"{leave[(b, zone)]}] are in {zone} at the same time",
            )
            for zone, order in broken.zone_orders.items()
            for i, a in enumerate(order)
            for b in order[i + 1 :]
            if enter[(b, zone)] < leave[(a, zone)]
        ]
        assert list(broken._exclusivity_violations()) == every_pair
        assert every_pair


def test_skipping_the_pairwise_lane_checks_never_hides_a_violation():
    """violations() skips the quadratic headway and overtaking checks when every lane is in
    order; on perturbed timetables it must list exactly what the full checks list."""
    import random

    from agv_rl.generators import generate
    from agv_rl.policies.rules import solve_with_rule

    rng = random.Random(5)
    seen = {"headway": 0, "no_overtaking": 0}
    for family, seed in [("factory", 1), ("line", 2), ("factory", 3), ("line", 4)]:
        instance = generate(family, 25, seed, window_slack=1)
        base = solve_with_rule(instance, "fcfs").schedule
        for _ in range(40):
            enter, leave = dict(base.enter), dict(base.leave)
            for key in rng.sample(sorted(enter), rng.randint(0, 4)):
                shift = rng.randint(-12, 12)
                enter[key] += shift
                leave[key] += shift + rng.randint(0, 2)
            schedule = Schedule(instance, enter, leave)
            full = [
                *schedule._window_violations(),
                *schedule._zone_time_violations(),
                *schedule._passing_violations(),
                *schedule._exclusivity_violations(),
                *schedule._headway_violations(),
                *schedule._overtaking_violations(),
                *schedule._single_track_violations(),
            ]
            assert schedule.violations() == full
            for violation in full:
                if violation.family in seen:
                    seen[violation.family] += 1
    assert seen["headway"] > 0 and seen["no_overtaking"] > 0  # the perturbations reach both checks
