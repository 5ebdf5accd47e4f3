"""Differential test: the tight model against the paper's, under random caller fixings.

With a big-M at least as large as any time in the model, the paper's formulation is exact, so
on every instance and every fixing both must give the same status and the same optimum. The
instances have identical AGVs on purpose: fixings that put them out of release order are what
the tight model's dominance fixing once contradicted.
"""

from __future__ import annotations

import random
from typing import Any

import pytest

from agv_rl.instance import Instance
from agv_rl.solvers import solve
from tests.conftest import agv, lane, make_instance

ROUTES = (["a", "b", "c"], ["c", "b", "a"], ["b", "c", "d"], ["d", "c", "b"], ["a", "b"], ["c", "d"], ["b"])
CASES = 320


def random_instance(rng: random.Random) -> Instance:
    lanes = [
        lane("a", "b", length=rng.randint(1, 3), headway=rng.randint(0, 1)),
        lane("b", "c", length=rng.randint(1, 3), single_track=rng.random() < 0.5),
        lane("c", "d", length=rng.randint(1, 3), headway=rng.randint(0, 1)),
    ]
    agvs: list[dict[str, Any]] = []
    for index in range(rng.randint(3, 5)):
        if agvs and rng.random() < 0.5:  # an identical twin of an earlier AGV, released apart
            twin = rng.choice(agvs)
            route, weight = twin["route"], twin["weight"]
        else:
            route, weight = rng.choice(ROUTES), rng.choice([1, 1, 2])
        agvs.append(agv(index, list(route), release=rng.randint(0, 6), weight=weight))
    d_max = rng.randint(4, 16)
    zone_time = rng.randint(1, 2)
    horizon = max(a["release"] for a in agvs) + 4 * (zone_time + 3) + d_max + zone_time
    # a big-M no smaller than any time difference in the model makes the paper's model exact
    return make_instance(lanes, agvs, d_max=d_max, zone_time=zone_time, big_m=horizon + 1)


def random_fixings(rng: random.Random, instance: Instance) -> dict[str, Any]:
    shared = [zone for zone, ids in instance.agvs_at.items() if len(ids) > 1]
    fixings: dict[str, Any] = {}
    if shared and rng.random() < 0.6:
        pairs = []
        for _ in range(rng.randint(1, 3)):
            zone = rng.choice(shared)
            first, second = rng.sample(instance.agvs_at[zone], 2)
            pairs.append((first, second, zone))
        fixings["fixed_pairs"] = pairs
    if shared and rng.random() < 0.5:
        zone = rng.choice(shared)
        ids = list(instance.agvs_at[zone])
        rng.shuffle(ids)
        fixings["fixed_orders"] = {zone: ids[: rng.randint(2, len(ids))]}
    if rng.random() < 0.2:
        chosen = rng.choice(instance.agvs)
        low, high = instance.enter_bounds(chosen, chosen.route[0])
        fixings["fixed_times"] = {(chosen.id, chosen.route[0], "enter"): rng.randint(low, high)}
    return fixings


def outcome(instance: Instance, formulation: str, fixings: dict[str, Any]) -> tuple[str, float | None]:
    result = solve(instance, formulation=formulation, time_limit=20, workers=1, **fixings)
    if result.schedule is not None:
        for first, second, zone in fixings.get("fixed_pairs", ()):
            order = result.schedule.zone_orders[zone]
            assert order.index(first) < order.index(second)
    return result.status, result.objective


@pytest.mark.slow
def test_tight_and_exact_paper_models_agree_under_random_fixings():
    disagreements = []
    statuses = {"optimal": 0, "infeasible": 0}
    for case in range(CASES):
        rng = random.Random(case)
        instance = random_instance(rng)
        fixings = random_fixings(rng, instance)
        tight = outcome(instance, "tight", fixings)
        paper = outcome(instance, "paper", fixings)
        statuses[tight[0]] = statuses.get(tight[0], 0) + 1
        same_status = tight[0] == paper[0]
        same_optimum = tight[1] is None or paper[1] is None or abs(tight[1] - paper[1]) < 1e-9
        if not (same_status and same_optimum and tight[0] in ("optimal", "infeasible")):
            disagreements.append((case, fixings, tight, paper))
    assert disagreements == []
    # the cases exercise both answers, so agreement is not agreement on one trivial status
    assert statuses["optimal"] >= CASES // 4 and statuses["infeasible"] >= CASES // 10
