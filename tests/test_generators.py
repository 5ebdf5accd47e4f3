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
    FactoryLayout,
    Generator,
    factory_instance,
    generate,
    quickest_path,
)
from agv_rl.instance import Instance
from agv_rl.policies import solve_with_rule


@pytest.mark.parametrize("family", ["line", "factory"])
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
