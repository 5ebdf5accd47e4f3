import itertools
import json

import pytest

from agv_rl.catalog import bundled_names, load_instance, reference
from agv_rl.errors import InstanceError
from agv_rl.instance import MAX_HORIZON, MAX_SCALED_OBJECTIVE, MAX_TIME, Instance
from tests.conftest import agv, lane, make_instance

PAPER = [
    "paper-tiny",
    "paper-2agv",
    "paper-4agv",
    "paper-6agv",
    "paper-7agv",
    "paper-12agv",
    "paper-15agv",
    "paper-21agv",
]


def test_all_paper_instances_are_bundled_and_named():
    assert sorted(bundled_names()) == sorted(PAPER)
    assert len(load_instance("paper-21agv").agvs) == 21
    assert reference("paper-21agv")["cplex_objective"] == 17.625


@pytest.mark.parametrize("name", PAPER)
def test_instance_json_round_trip(name):
    instance = load_instance(name)
    again = Instance.from_json(instance.to_json())
    assert again == instance
    assert again.to_dict() == instance.to_dict()


def test_instance_loads_from_path_and_by_name(paper_instance_json):
    assert load_instance(paper_instance_json("paper-6agv")) == load_instance("paper-6agv")


def test_earliest_enter_follows_release_and_travel():
    instance = load_instance("paper-2agv")
    # AGV 1: s0 at release 0, s1 at 0 + zone_time 2 + length 6, s2 at 8 + 2 + 6
    assert [instance.earliest_enter[(1, z)] for z in ("s0", "s1", "s2")] == [0, 8, 16]
    assert instance.enter_bounds(instance.agv_by_id[1], "s2") == (16, 26)


def _paper_dict():
    return json.loads(load_instance("paper-4agv").to_json())


def _mutated(path, value):
    data = _paper_dict()
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


_DELETE = object()

BAD = [
    (("agvs", 0, "route", 1), "s9", "agvs[0].route[1]", "unknown zone"),
    (("agvs", 0, "route"), ["s0", "s2"], "agvs[0].route[1]", "no lane joins 's0' to it (got 's2')"),
    (("agvs", 1, "id"), 0, "agvs[1].id", "duplicate AGV id"),
    (("agvs", 0, "route"), [], "agvs[0].route", "must not be empty"),
    (("lanes", 0, "length"), -1, "lanes[0].length", "integer >= 0"),
    (("lanes", 0, "length"), 2.5, "lanes[0].length", "integer >= 0"),
    (("agvs", 2, "release"), -3, "agvs[2].release", "integer >= 0"),
    (("agvs", 2, "release"), "8", "agvs[2].release", "integer >= 0"),
    (("d_max",), -1, "d_max", "integer >= 1"),
    (("d_max",), 1.5, "d_max", "integer >= 1"),
    (("lanes", 1, "headway"), -2, "lanes[1].headway", "integer >= 0"),
    (("lanes", 1, "headway"), 0.5, "lanes[1].headway", "integer >= 0"),
    (("agvs", 0, "weight"), 0, "agvs[0].weight", "> 0"),
    (("agvs", 0, "weight"), -1.5, "agvs[0].weight", "> 0"),
    (("format",), "agv-instance/9", "format", "must be 'agv-instance/1'"),
    (("agvs", 0, "route"), ["s0", "s1", "s0"], "agvs[0].route", "visits a zone twice"),
    (("lanes", 0, "single_track"), "yes", "lanes[0].single_track", "true or false"),
    (("zone_time",), 0, "zone_time", "integer >= 1"),
    (("agvs",), _DELETE, "agvs", "is missing"),
    # numbers past what the solvers represent exactly (see agv_rl.instance's module text)
    (("agvs", 0, "release"), 1e30, "agvs[0].release", f"at most {MAX_TIME}"),
    (("agvs", 0, "release"), 2**62, "agvs[0].release", f"at most {MAX_TIME}"),
    (("d_max",), MAX_TIME + 1, "d_max", f"at most {MAX_TIME}"),
    (("big_m",), 2**63, "big_m", f"at most {MAX_TIME}"),
    (("zone_time",), 1e300, "zone_time", f"at most {MAX_TIME}"),
    (("lanes", 0, "length"), 10**10, "lanes[0].length", f"at most {MAX_TIME}"),
    (("lanes", 1, "headway"), 2**40, "lanes[1].headway", f"at most {MAX_TIME}"),
    (("agvs", 1, "d_max"), 10**12, "agvs[1].d_max", f"at most {MAX_TIME}"),
    (("agvs", 0, "weight"), 1e30, "agvs[0].weight", "at most 1000000"),
]


@pytest.mark.parametrize(("path", "value", "field", "problem"), BAD)
def test_bad_instances_name_field_and_value(path, value, field, problem):
    with pytest.raises(InstanceError) as caught:
        Instance.from_dict(_mutated(path, value))
    message = str(caught.value)
    assert caught.value.field == field
    assert message.startswith(field + ":")
    assert problem in message
    if value is not _DELETE and field != "agvs[0].route[1]":
        assert repr(value)[:20] in message
    assert "\n" not in message


def test_the_latest_leave_time_is_bounded_across_a_long_route():
    zones = [f"z{i}" for i in range(1200)]
    lanes = [lane(a, b, length=MAX_TIME) for a, b in itertools.pairwise(zones)]
    with pytest.raises(InstanceError, match=f"exceeds {MAX_HORIZON}") as caught:
        make_instance(lanes, [agv(0, zones)])
    assert caught.value.field == "agvs[0].release"


def test_the_scaled_objective_is_bounded():
    # each AGV alone is fine (10**15); 100 of them with weight 10**6 over a window of 1 are not
    agvs = [agv(i, ["a", "b"], release=MAX_TIME, weight=10**6) for i in range(100)]
    with pytest.raises(InstanceError, match=f"exceeds {MAX_SCALED_OBJECTIVE}") as caught:
        make_instance([lane("a", "b")], agvs, d_max=1)
    assert caught.value.field.endswith(".weight")
    make_instance([lane("a", "b")], agvs[:1], d_max=1)


def test_instances_at_the_limits_solve_exactly():
    from agv_rl.solvers import solve

    agvs = [agv(i, ["a", "b", "c"], release=MAX_TIME - 3 * i, weight=7) for i in range(4)]
    lanes = [lane("a", "b", length=MAX_TIME, headway=5), lane("b", "c", length=MAX_TIME)]
    instance = make_instance(lanes, agvs, d_max=MAX_TIME, big_m=MAX_TIME, zone_time=2)
    for formulation in ("tight", "paper"):
        result = solve(instance, "cpsat", formulation=formulation, time_limit=5, workers=1)
        assert result.status == "optimal" and result.schedule is not None
        assert result.schedule.violations() == []


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[" * 100_000, "nested deeper than"),
        ('{"a": NaN}', "NaN is not JSON"),
        ('{"a": ' + "7" * 5000 + "}", "malformed JSON"),
        ('{"format": "agv-instance/1", ', "malformed JSON at line 1"),
    ],
)
def test_json_that_the_decoder_would_choke_on_is_an_instance_error(text, says):
    with pytest.raises(InstanceError, match=says) as caught:
        Instance.from_json(text)
    assert caught.value.field == "instance"


def test_the_depth_scan_skips_strings_and_runs_in_linear_time():
    import time

    from agv_rl.jsonio import nesting_depth

    assert nesting_depth(b'{"a": ["[[[[", {"b": "}"}]}') == 3
    assert nesting_depth(b'"\\"') == 0 and nesting_depth(b"7") == 0
    began = time.perf_counter()
    assert nesting_depth(b'"\\"' * 300_000) == 0  # no quadratic rescans of unterminated strings
    assert nesting_depth(b"[]" * 500_000) == 1
    assert time.perf_counter() - began < 2


def test_malformed_json_is_an_instance_error():
    with pytest.raises(InstanceError, match="malformed JSON at line 1"):
        Instance.from_json('{"format": "agv-instance/1", ')


def test_duplicate_lane_is_refused():
    with pytest.raises(InstanceError, match="duplicate lane"):
        make_instance([lane("a", "b"), lane("b", "a")], [agv(0, ["a", "b"])])


def test_instances_are_immutable():
    instance = load_instance("paper-2agv")
    with pytest.raises(AttributeError):
        instance.d_max = 3  # type: ignore[misc]


def test_per_agv_window_overrides_instance_window():
    instance = make_instance(
        [lane("a", "b")], [{"id": 0, "route": ["a", "b"], "release": 1, "weight": 2, "d_max": 7}]
    )
    assert instance.window(instance.agvs[0]) == 7
    assert instance.leave_bounds(instance.agvs[0], "b") == (1 + 2 + 3 + 2, 1 + 2 + 3 + 2 + 7)
    assert Instance.from_json(instance.to_json()) == instance


def test_the_indexed_pair_generators_give_what_a_scan_of_all_pairs_gives():
    """same_direction_pairs and opposite_single_track_pairs look pairs up by lane (large fleets
    need that); a scan of every pair of AGVs must give the same tuples in the same order."""
    from agv_rl.catalog import bundled_names, load_instance
    from agv_rl.generators import FactoryLayout, factory_instance, line_instance

    def scan(instance, opposite):
        for i, first in enumerate(instance.agvs):
            legs = set(first.legs)
            for second in instance.agvs[i + 1 :]:
                for a, b in second.legs:
                    if opposite and (b, a) in legs and instance.lane(a, b).single_track:
                        yield first, second, b, a
                    elif not opposite and (a, b) in legs:
                        yield first, second, a, b

    instances = [load_instance(name) for name in bundled_names()]
    for seed in range(6):
        instances += [line_instance(25, seed), factory_instance(30, seed, FactoryLayout(3, 3, 0.4, 0.6))]
    found = 0
    for instance in instances:
        assert list(instance.same_direction_pairs()) == list(scan(instance, False))
        assert list(instance.opposite_single_track_pairs()) == list(scan(instance, True))
        found += len(list(instance.opposite_single_track_pairs()))
    assert found > 0


def test_the_objective_is_the_exact_sum_of_weight_times_leave_over_window():
    """One integer sum over a common denominator (fast), equal to the sum of exact fractions."""
    import random
    from dataclasses import replace
    from fractions import Fraction

    from agv_rl.generators import generate

    rng = random.Random(3)
    base = generate("factory", 30, 2, window_slack=1)
    weights = [0.1, 0.3, 1, 2.5, 7, 0.05]
    instance = replace(base, agvs=tuple(replace(a, weight=rng.choice(weights)) for a in base.agvs))
    for integers in (True, False):
        last = {a.id: rng.randrange(10**6) + (0 if integers else 0.5) for a in instance.agvs}
        exact = sum(
            Fraction(str(a.weight)) * Fraction(str(last[a.id])) / instance.window(a) for a in instance.agvs
        )
        assert instance.objective_of(last) == float(exact)
