"""Shared helpers for building small instances and timetables by hand."""

from __future__ import annotations

from typing import Any

import pytest

from agv_rl.instance import Instance
from agv_rl.schedule import Schedule


def make_instance(lanes: list[dict[str, Any]], agvs: list[dict[str, Any]], **fields: Any) -> Instance:
    data = {
        "format": "agv-instance/1",
        "name": fields.pop("name", "hand-made"),
        "d_max": fields.pop("d_max", 100),
        "big_m": fields.pop("big_m", 500),
        "zone_time": fields.pop("zone_time", 2),
        "lanes": lanes,
        "agvs": agvs,
        **fields,
    }
    return Instance.from_dict(data)


def lane(a: str, b: str, length: int = 3, headway: int = 0, single_track: bool = False) -> dict:
    return {"from": a, "to": b, "length": length, "headway": headway, "single_track": single_track}


def agv(agv_id: int, route: list[str], release: int = 0, weight: float = 1) -> dict:
    return {"id": agv_id, "route": route, "release": release, "weight": weight}


def timetable(instance: Instance, visits: dict[int, list[tuple[str, int, int]]]) -> Schedule:
    """A schedule from {agv id: [(zone, enter, leave), ...]}."""
    enter = {(a, zone): t_in for a, rows in visits.items() for zone, t_in, _ in rows}
    leave = {(a, zone): t_out for a, rows in visits.items() for zone, _, t_out in rows}
    return Schedule(instance, enter, leave)


@pytest.fixture
def paper_instance_json(tmp_path):
    """Write a bundled instance to a file and return its path (for path-based CLI tests)."""

    def write(name: str = "paper-4agv") -> str:
        from agv_rl.catalog import load_instance

        path = tmp_path / f"{name}.json"
        path.write_text(load_instance(name).to_json())
        return str(path)

    return write


def fcfs(instance: Instance) -> Schedule:
    """The FCFS rule's timetable of ``instance`` (it keeps the windows of the generated ones)."""
    from agv_rl.policies.rules import solve_with_rule

    result = solve_with_rule(instance, "fcfs")
    assert result.schedule is not None
    return result.schedule


def _small_fleets() -> dict[str, Instance]:
    from agv_rl.generators import FactoryLayout, factory_instance, generate

    return {
        "factory": generate("factory", 60, 3, window_slack=1),
        "line": generate("line", 60, 2, window_slack=1),
        "single-track": factory_instance(40, 5, FactoryLayout(3, 3, 0.4, 0.6)),
    }


# three small instances for local searches on zone orders (tests of order moves and annealing)
SMALL_FLEETS = _small_fleets()


def random_walk_observations(instance: Instance, policy: Any, count: int) -> Any:
    """Up to ``count`` observations of ``instance`` as ``policy`` reads them, along a seeded walk
    of uniformly random legal actions (states a policy's own rollout may never reach)."""
    import numpy as np

    from agv_rl.dispatch import DispatchProcess
    from agv_rl.encoding import Encoder

    encoder = Encoder.for_instance(instance, policy.max_agvs)
    process = DispatchProcess(instance)
    rng = np.random.default_rng(0)
    while not process.done and count:
        observation = encoder.encode(process)
        yield observation
        count -= 1
        encoder.apply(process, int(rng.choice(np.flatnonzero(observation["action_mask"]))))
