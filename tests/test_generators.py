"""Instance generators: seeded, shaped like their family, feasible; and ``agv-rl generate``."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import pytest

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.cli import main
from agv_rl.errors import InputError
from agv_rl.generators import (
    BASE_D_MAX,
    AislesLayout,
    FactoryLayout,
    Generator,
    LoopLayout,
    aisles_instance,
    factory_instance,
    generate,
    loop_instance,
    quickest_path,
)
from agv_rl.instance import Instance
from agv_rl.policies import solve_with_rule


@pytest.mark.parametrize("family", ["line", "factory", "loop", "aisles"])
def test_same_seed_same_instance_other_seed_other_instance(family):
    first, again, other = generate(family, 20, 5), generate(family, 20, 5), generate(family, 20, 6)
    assert first.to_json() == again.to_json()
    assert first.agvs != other.agvs
    assert first.name == f"{family}-20agv-seed5"


def test_line_instances_use_the_paper_line_and_its_kinds_of_routes():
    paper = load_instance("paper-21agv")
    paper_routes = {agv.route for name in bundled_names() for agv in load_instance(name).agvs}
    for seed in range(5):
        inst = generate("line", 30, seed)
        assert inst.lanes == paper.lanes and inst.zone_time == 2
        assert {agv.route for agv in inst.agvs} <= paper_routes
        assert all(0 <= agv.release <= math.ceil(30 / 2) for agv in inst.agvs)
        assert {agv.weight for agv in inst.agvs} == {1}


def brute_force_quickest(inst: Instance, origin: str, destination: str) -> int:
    """Floyd-Warshall over zone time plus lane length, independent of the generator's Dijkstra."""
    zones = inst.zones
    far = math.inf
    cost = {(a, b): 0 if a == b else far for a in zones for b in zones}
    for lane in inst.lanes:
        cost[(lane.from_zone, lane.to_zone)] = cost[(lane.to_zone, lane.from_zone)] = 2 + lane.length
    for k, i, j in itertools.product(zones, zones, zones):
        cost[(i, j)] = min(cost[(i, j)], cost[(i, k)] + cost[(k, j)])
    return cost[(origin, destination)]


def route_cost(inst: Instance, route: tuple[str, ...]) -> int:
    return sum(2 + inst.lane(a, b).length for a, b in itertools.pairwise(route))


def test_factory_routes_are_quickest_paths_between_distinct_ports():
    for seed in range(8):
        inst = generate("factory", 25, seed)
        assert len(inst.zones) == 16
        assert 0 < sum(lane.single_track for lane in inst.lanes) < len(inst.lanes)
        for agv in inst.agvs:
            origin, destination = agv.route[0], agv.route[-1]
            assert origin != destination and len(set(agv.route)) == len(agv.route)
            assert route_cost(inst, agv.route) == brute_force_quickest(inst, origin, destination)
        assert {agv.weight for agv in inst.agvs} <= {1, 2, 3}


def test_quickest_path_prefers_the_cheaper_detour_and_reports_unreachable_zones():
    neighbours = {"a": [("b", 10), ("c", 3)], "b": [("a", 10), ("c", 3)], "c": [("a", 3), ("b", 3)], "d": []}
    assert quickest_path(neighbours, "a", "b") == ("a", "c", "b")
    with pytest.raises(InputError, match="no path joins these zones"):
        quickest_path(neighbours, "a", "d")


@pytest.mark.parametrize(("family", "agvs"), [("line", 40), ("line", 64), ("factory", 40), ("factory", 64)])
def test_generated_instances_are_feasible_with_the_smallest_round_window(family, agvs):
    for seed in range(2):
        inst = generate(family, agvs, seed)
        assert inst.d_max >= BASE_D_MAX and inst.d_max % 10 == 0
        result = solve_with_rule(inst, "fcfs")
        assert result.status == "feasible" and result.schedule.violations() == []
        if inst.d_max > BASE_D_MAX:  # enlarged: ten less would break a window
            tighter = replace(inst, d_max=inst.d_max - 10)
            assert solve_with_rule(tighter, "fcfs").status == "infeasible"
        assert inst.big_m >= inst.d_max + max(inst.earliest_enter.values()) - min(
            inst.earliest_enter.values()
        )


def test_big_crowds_on_the_line_need_a_larger_window():
    assert generate("line", 64, 0).d_max > BASE_D_MAX
    assert generate("line", 5, 0).d_max == BASE_D_MAX


def test_generator_callable_draws_sizes_in_its_range():
    generator = Generator("factory", (3, 9))
    sizes = {len(generator(seed).agvs) for seed in range(30)}
    assert sizes <= set(range(3, 10)) and len(sizes) > 3
    assert generator(4).to_json() == generator(4).to_json()


def test_custom_factory_layouts():
    corridors = factory_instance(10, 1, FactoryLayout(rows=1, columns=6, single_track_share=1.0))
    assert all(lane.single_track for lane in corridors.lanes) and len(corridors.lanes) == 5
    assert solve_with_rule(corridors, "fcfs").status == "feasible"


@pytest.mark.parametrize(
    ("arguments", "field"),
    [(("line", 0, 1), "agvs"), (("maze", 3, 1), "family"), (("line", 3, -1), "seed")],
)
def test_bad_generator_arguments_name_their_field(arguments, field):
    with pytest.raises(InputError) as error:
        generate(*arguments)
    assert error.value.field == field


def test_generate_command_writes_the_instance(tmp_path, capsys):
    out = tmp_path / "f.json"
    assert main(["generate", "--family", "factory", "--agvs", "12", "--seed", "3", "--out", str(out)]) == 0
    assert "factory-12agv-seed3: 12 AGVs" in capsys.readouterr().out
    assert Instance.from_json(out.read_text()).to_json() == generate("factory", 12, 3).to_json()
    assert main(["generate", "--family", "line", "--agvs", "4", "--seed", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "line-4agv-seed2"


def test_generate_command_rejects_bad_input(tmp_path, capsys):
    assert (
        main(["generate", "--family", "line", "--agvs", "3", "--out", str(tmp_path / "no" / "x.json")]) == 2
    )
    assert "--out: its folder does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["generate", "--family", "line", "--agvs", "0"])
    assert exit_info.value.code == 2


def test_loop_routes_run_between_stations_at_the_ends_of_single_track_spurs():
    for seed in range(4):
        inst = generate("loop", 30, seed)
        ring = [lane for lane in inst.lanes if not lane.single_track]
        assert len(ring) == LoopLayout().ring and all(
            z.startswith("r") for lane in ring for z in (lane.from_zone, lane.to_zone)
        )
        spur_zones = {lane.to_zone for lane in inst.lanes if lane.single_track}
        stations = {z for z in spur_zones if not any(lane.from_zone == z for lane in inst.lanes)}
        for agv in inst.agvs:
            assert agv.route[0] in stations and agv.route[-1] in stations and agv.route[0] != agv.route[-1]
            assert route_cost(inst, agv.route) == brute_force_quickest(inst, agv.route[0], agv.route[-1])
        assert solve_with_rule(inst, "fcfs").status == "feasible"


def test_small_loops_still_have_two_stations():
    inst = loop_instance(6, 2, LoopLayout(ring=3, spur_share=0.0, spur_tracks=(2, 2)))
    assert sum(lane.single_track for lane in inst.lanes) == 4
    assert solve_with_rule(inst, "fcfs").status == "feasible"


def test_aisles_are_single_tracks_between_two_way_cross_aisles_and_routes_are_quickest():
    through = 0
    for seed in range(4):
        inst = generate("aisles", 40, seed)
        cross = [lane for lane in inst.lanes if not lane.single_track]
        assert cross and all(
            lane.from_zone[0] == lane.to_zone[0] and lane.from_zone[0] in "tb" for lane in cross
        )
        picks = {z for lane in inst.lanes for z in (lane.from_zone, lane.to_zone) if z[0] == "a"}
        aisles = {zone.split(".")[0] for zone in picks}
        assert 4 <= len(aisles) <= 6  # AislesLayout().aisles
        for lane in inst.lanes:  # every lane that touches a pick zone is a single track
            assert lane.single_track == ("a" in (lane.from_zone[0], lane.to_zone[0]))
        for agv in inst.agvs:
            assert agv.route[0] != agv.route[-1] and len(set(agv.route)) == len(agv.route)
            assert route_cost(inst, agv.route) == brute_force_quickest(inst, agv.route[0], agv.route[-1])
            # only aisles join the two cross-aisles: a route that reaches both drove through one
            through += {"t", "b"} <= {zone[0] for zone in agv.route}
        assert solve_with_rule(inst, "fcfs").status == "feasible"
    assert through > 0  # the aisles are through-routes, not only dead ends as the loop's spurs


def test_small_warehouses_still_have_two_aisles():
    inst = aisles_instance(8, 3, AislesLayout(aisles=(1, 1), picks=(0, 0)))
    assert sum(lane.single_track for lane in inst.lanes) == 4  # two aisles of one pick zone each
    assert solve_with_rule(inst, "fcfs").status == "feasible"


@pytest.mark.parametrize("family", ["line", "factory", "loop", "aisles"])
def test_window_slack_gives_own_windows_that_fcfs_need_not_just_fit(family):
    plain, slack = generate(family, 40, 3), generate(family, 40, 3, window_slack=1.0)
    assert [a.route for a in plain.agvs] == [a.route for a in slack.agvs]
    lows = slack.earliest_enter
    for agv in slack.agvs:
        route_time = lows[(agv.id, agv.route[-1])] + slack.zone_time - agv.release
        assert agv.d_max is not None and agv.d_max >= math.ceil(route_time)
    assert len({agv.d_max for agv in slack.agvs}) > 2  # windows differ between AGVs
    assert slack.d_max == max(agv.d_max for agv in slack.agvs)
    fcfs = solve_with_rule(slack, "fcfs")
    assert fcfs.status == "feasible" and fcfs.schedule.violations() == []
    # FCFS keeps the windows but no longer just fits: a guarded rule that departs from it does better
    assert solve_with_rule(slack, "least_slack@guard").objective < fcfs.objective
    assert slack.name.endswith("-slack1") and generate(family, 40, 3, window_slack=1.0) == slack


def test_window_slack_zero_still_admits_fcfs_and_bad_slack_is_refused():
    inst = generate("line", 30, 1, window_slack=0)
    assert solve_with_rule(inst, "fcfs").status == "feasible"
    with pytest.raises(InputError) as error:
        generate("line", 5, 1, window_slack=-1)
    assert error.value.field == "window_slack"


def test_generate_command_takes_the_loop_family_and_a_window_slack(tmp_path, capsys):
    out = tmp_path / "l.json"
    argv = [
        "generate",
        "--family",
        "loop",
        "--agvs",
        "9",
        "--seed",
        "1",
        "--window-slack",
        "1.5",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    assert Instance.from_json(out.read_text()) == generate("loop", 9, 1, window_slack=1.5)
    with pytest.raises(SystemExit) as exit_info:
        main(["generate", "--family", "loop", "--agvs", "3", "--window-slack", "-2"])
    assert exit_info.value.code == 2


def test_own_windows_lie_on_a_coarse_scale_that_cp_sat_accepts():
    from agv_rl.generators import window_step
    from agv_rl.solvers import solve

    assert [window_step(w) for w in (1, 6, 11, 16, 21, 31, 41, 61, 500)] == [
        5,
        10,
        15,
        20,
        30,
        40,
        60,
        80,
        640,
    ]
    inst = generate("factory", 12, 2, window_slack=1.0)
    assert all(window_step(agv.d_max) == agv.d_max for agv in inst.agvs)
    result = solve(inst, time_limit=2, workers=1).checked()
    assert result.objective is not None and result.objective <= solve_with_rule(inst, "fcfs").objective + 1e-9
