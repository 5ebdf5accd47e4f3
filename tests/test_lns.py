"""Large-neighbourhood search: sub-models against the whole model, accepted steps, wiring."""

from __future__ import annotations

import json
import random
import time

import pytest

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.evaluation import Method, run_method
from agv_rl.generators import FactoryLayout, factory_instance, generate, line_instance
from agv_rl.instance import Instance
from agv_rl.lns import solve_lns
from agv_rl.lns.neighbourhoods import Context, default_neighbourhoods
from agv_rl.lns.search import LnsSettings
from agv_rl.policies.rules import solve_with_rule
from agv_rl.proposers import propose
from agv_rl.scheduler import Scheduler
from agv_rl.solvers.cpsat import solve_cpsat
from agv_rl.solvers.submodel import InstanceIndex, build_submodel, solve_submodel
from agv_rl.timetable import earliest_timetable
from agv_rl.warmstart import Proposal, solve_warm

SEARCH_ONLY = LnsSettings(whole_model_agvs=0)  # LNS steps even on small instances


def single_track_factory(agvs: int, seed: int) -> Instance:
    return factory_instance(agvs, seed, FactoryLayout(3, 3, 0.4, 0.6))


def fcfs_incumbent(instance: Instance):
    result = solve_with_rule(instance, "fcfs")
    assert result.schedule is not None
    return result.schedule


@pytest.mark.parametrize(
    "instance",
    [
        pytest.param(load_instance("paper-12agv"), marks=pytest.mark.slow),
        single_track_factory(14, 3),
        line_instance(14, 4),
    ],
    ids=lambda i: i.name,
)
def test_a_sub_model_is_exactly_the_whole_model_with_the_rest_fixed_in_time(instance):
    """Free a few AGVs: the sub-model's optimum equals CP-SAT's on the whole model with every
    other AGV's times fixed (which turns the dominance fixing off), and freeing everyone gives
    the whole model's optimum."""
    incumbent = fcfs_incumbent(instance)
    index = InstanceIndex.of(instance)
    rng = random.Random(1)
    ids = [agv.id for agv in instance.agvs]
    for freed in (rng.sample(ids, 4), rng.sample(ids, 6), ids):
        sub = solve_submodel(build_submodel(index, incumbent, freed), incumbent, time_limit=20)
        assert sub.status == "optimal" and sub.schedule is not None
        assert sub.schedule.violations() == []
        fixed = {
            (agv.id, zone, which): times[(agv.id, zone)]
            for agv in instance.agvs
            if agv.id not in freed
            for zone in agv.route
            for which, times in (("enter", incumbent.enter), ("leave", incumbent.leave))
        }
        whole = solve_cpsat(instance, fixed_times=fixed or None, time_limit=20, workers=1)
        assert whole.status == "optimal"
        assert sub.schedule.objective == pytest.approx(whole.objective, abs=1e-9)


def test_pruned_pairs_and_time_bands_keep_the_incumbent_feasible_and_never_worsen_it():
    """Every accepted LNS step on a small instance is valid and no worse than the one before."""
    instance = single_track_factory(30, 11)
    incumbent = fcfs_incumbent(instance)
    index = InstanceIndex.of(instance)
    rng = random.Random(2)
    kinds = default_neighbourhoods()
    accepted = 0
    for step in range(24):
        context = Context(instance, incumbent, {})
        kind = kinds[step % len(kinds)]
        if not kind.available(context):
            continue
        band = (None, 0, 3, 12)[step % 4]
        freed = kind.choose(context, 8, rng)
        sub = build_submodel(index, incumbent, freed, band=band)
        solution = solve_submodel(sub, incumbent, time_limit=5)
        assert solution.status == "optimal"  # the incumbent is always a solution
        assert solution.schedule.violations() == []
        assert solution.schedule.objective <= incumbent.objective + 1e-9
        shifted = earliest_timetable(instance, solution.schedule.zone_orders)
        assert shifted.violations() == [] and shifted.objective <= solution.schedule.objective + 1e-9
        if shifted.objective < incumbent.objective - 1e-9:
            accepted += 1
            incumbent = shifted
    assert accepted > 0


@pytest.mark.slow
def test_the_search_history_only_improves_and_its_result_passes_the_validator():
    instance = single_track_factory(40, 5)
    proposal = propose("rule:fcfs", instance)
    settings = LnsSettings(step_time=0.3, whole_model_agvs=0)  # the search itself, not the whole model
    result = solve_lns(instance, proposal, time_limit=4, workers=1, settings=settings)
    assert result.status == "feasible" and result.schedule.violations() == []
    objectives = [value for _, value in result.history]
    assert objectives == sorted(objectives, reverse=True) and len(set(objectives)) == len(objectives)
    assert result.objective == objectives[-1] <= solve_with_rule(instance, "fcfs").objective
    info = result.info["lns"]
    assert info["rejected_invalid"] == 0 and info["improvements"] == len(objectives) - 1
    # every step is a try of a kind, or an annealing chain
    assert sum(kind["tries"] for kind in info["kinds"].values()) + annealing_chains(info) == info["steps"] > 0


def annealing_chains(info: dict) -> int:
    """The annealing chains among an LNS run's steps."""
    return info["anneal"]["chains"] if "anneal" in info else 0


def test_rounds_solve_one_sub_model_per_worker_by_default():
    assert [LnsSettings().sub_models_per_round(w) for w in (1, 2, 3, 32)] == [1, 2, 3, 8]
    assert LnsSettings(sub_workers=2).sub_models_per_round(4) == 2
    assert LnsSettings(parallel=3).sub_models_per_round(1) == 3


@pytest.mark.slow
@pytest.mark.parametrize("pipelined", [False, True])
def test_parallel_sub_models_merge_into_valid_improvements(pipelined):
    """Two sub-models at once, in rounds or pipelined: every accepted step, merges included, is
    valid and improves."""
    instance = single_track_factory(40, 5)
    proposal = propose("rule:fcfs", instance)
    settings = LnsSettings(step_time=0.3, whole_model_agvs=0, parallel=2, size=8, pipelined=pipelined)
    result = solve_lns(instance, proposal, time_limit=4, workers=2, settings=settings)
    assert result.status == "feasible" and result.schedule.violations() == []
    objectives = [value for _, value in result.history]
    assert objectives == sorted(objectives, reverse=True) and len(set(objectives)) == len(objectives)
    info = result.info["lns"]
    assert info["parallel"] == 2 and info["rejected_invalid"] == 0
    assert info["improvements"] == len(objectives) - 1 >= info["merged"]
    # every step is a try of a kind, or an annealing chain
    assert sum(kind["tries"] for kind in info["kinds"].values()) + annealing_chains(info) == info["steps"] > 0


def test_pipelined_sub_models_in_flight_together_free_disjoint_agvs(monkeypatch):
    """Every two sub-models that solve at the same time free no AGV in common, and each was
    built on an incumbent the search had (so its merge has a base)."""
    import threading

    import agv_rl.lns.search as search_module

    calls, lock = [], threading.Lock()
    real = search_module.solve_submodel

    def recording(sub, incumbent, **options):
        began = time.perf_counter()
        found = real(sub, incumbent, **options)
        with lock:
            calls.append((began, time.perf_counter(), {agv for agv, _ in sub.enter}, incumbent))
        return found

    monkeypatch.setattr(search_module, "solve_submodel", recording)
    instance = single_track_factory(40, 5)
    settings = LnsSettings(step_time=0.2, whole_model_agvs=0, parallel=3, size=6)
    result = solve_lns(instance, propose("rule:fcfs", instance), time_limit=2, workers=3, settings=settings)
    moves = result.info["lns"]["kinds"].get("moves", {"tries": 0})["tries"]
    annealed = annealing_chains(result.info["lns"])
    assert result.info["lns"]["steps"] == len(calls) + moves + annealed and len(calls) > 3
    overlapping = 0
    for k, (began, ended, freed, _) in enumerate(calls):
        for other_began, other_ended, other_freed, _ in calls[k + 1 :]:
            if began < other_ended and other_began < ended:
                overlapping += 1
                assert not freed & other_freed
    assert overlapping > 0  # the pipeline did run sub-models at once
    assert all(base.violations() == [] for *_, base in calls)


def test_a_merge_is_kept_only_when_valid_and_better():
    """Two disjoint freed sets solved around one incumbent: after the first is accepted, the
    second is merged only if the earliest timetable of the merged orders is valid and better."""
    from agv_rl.lns.search import _Search

    instance = single_track_factory(30, 2)
    incumbent = fcfs_incumbent(instance)
    index = InstanceIndex.of(instance)
    ids = [agv.id for agv in instance.agvs]
    search = _Search(instance, incumbent, {}, LnsSettings(), 1, 0, deadline=0.0, started=0.0, offset=0.0)
    subs = []
    for freed in (ids[:6], ids[-6:]):
        found = solve_submodel(build_submodel(index, incumbent, freed), incumbent, time_limit=10)
        assert found.schedule is not None
        subs.append((freed, found.schedule))
    first_gain = search._accept(subs[0][1])
    before = search.incumbent.objective
    gain = search._merge(*subs[1], incumbent)
    assert search.incumbent.violations() == []
    assert gain >= 0 and search.incumbent.objective == pytest.approx(before - gain)
    assert search.merged == (1 if gain > 0 else 0) and first_gain >= 0
    # a sub-solution no better than its own base is never merged
    assert search._merge(ids[:6], incumbent, incumbent) == 0.0


@pytest.mark.slow
def test_a_start_that_breaks_windows_is_repaired_by_the_whole_model_first():
    instance = load_instance("paper-21agv")
    reversed_orders = {zone: list(reversed(order)) for zone, order in instance.agvs_at.items() if order}
    bad = Proposal("reversed", reversed_orders)
    try:
        result = solve_lns(instance, bad, time_limit=3, workers=1, settings=SEARCH_ONLY)
    except Exception as error:  # reversed orders may not be conflict-free at all
        pytest.skip(f"not a usable proposal here: {error}")
    assert result.schedule is not None and result.schedule.violations() == []
    assert "repair" in result.info["lns"]["start"]


def test_identical_agvs_out_of_release_order_are_not_contradicted():
    """Issue 14: an incumbent with identical AGVs the other way round is a valid start."""
    instance = load_instance("paper-12agv")
    fcfs = solve_with_rule(instance, "fcfs").schedule.zone_orders
    swapped = {zone: [1 if a == 0 else 0 if a == 1 else a for a in order] for zone, order in fcfs.items()}
    start = earliest_timetable(instance, swapped, check_windows=False)
    assert start.violations() == []  # AGVs 0 and 1 swapped: still valid (issue 14's example)
    for settings in (SEARCH_ONLY, LnsSettings()):  # the LNS steps, and the whole model
        result = solve_lns(instance, Proposal("swapped", swapped), time_limit=2, workers=1, settings=settings)
        assert result.schedule.violations() == [] and result.objective <= start.objective


@pytest.mark.slow
def test_a_small_instance_is_one_neighbourhood_the_whole_hinted_model():
    """Paper sizes: LNS steps reached 17.55 on paper-21agv later than the hinted whole model."""
    instance = load_instance("paper-12agv")
    proposal = propose("rule:fcfs", instance)
    result = solve_lns(instance, proposal, time_limit=10, workers=1)
    assert result.info["lns"]["whole_model"] is True and result.solver == "lns+rule:fcfs"
    assert result.status == "optimal" and result.objective == pytest.approx(9.175)
    assert (
        result.schedule.violations() == []
        and result.history[0][1] == solve_with_rule(instance, "fcfs").objective
    )
    assert [v for _, v in result.history] == sorted((v for _, v in result.history), reverse=True)


def test_a_slow_proposal_comes_after_a_first_come_fallback_that_the_search_may_start_from():
    instance = generate("factory", 60, 3)
    proposal = propose("rule:least_slack@guard", instance, fallback=True)
    assert proposal.fallback is not None and proposal.fallback.source == "rule:fcfs"
    assert proposal.seconds >= proposal.fallback.seconds
    assert propose("rule:fcfs", instance, fallback=True).fallback is None  # it is its own fallback
    fcfs = solve_with_rule(instance, "fcfs").objective
    result = solve_lns(instance, proposal, time_limit=0.5, workers=1, settings=SEARCH_ONLY)
    assert result.history[0] == (proposal.fallback.seconds, fcfs)  # a timetable before the proposal
    start = result.info["lns"]["start"]
    assert start["fallback"]["objective"] == fcfs and start["from"] in ("proposal", "fallback")
    reversed_orders = {zone: list(reversed(order)) for zone, order in instance.agvs_at.items() if order}
    bad = Proposal("reversed", reversed_orders, fallback=proposal.fallback)
    try:
        repaired = solve_lns(instance, bad, time_limit=0.5, workers=1, settings=SEARCH_ONLY)
    except Exception as error:  # reversed orders may not be conflict-free at all
        pytest.skip(f"not a usable proposal here: {error}")
    assert (
        repaired.info["lns"]["start"]["from"] == "fallback" and "repair" not in repaired.info["lns"]["start"]
    )
    assert repaired.schedule.violations() == [] and repaired.objective <= fcfs


@pytest.mark.slow
def test_lns_is_a_warm_start_mode_a_method_a_scheduler_option_and_a_cli_mode(tmp_path):
    instance = load_instance("paper-7agv")
    warm = solve_warm(instance, propose("rule:fcfs", instance), mode="lns", time_limit=1, workers=1)
    assert warm.solver == "lns+rule:fcfs" and warm.schedule.violations() == []
    method = Method.parse("rule:fcfs+lns")
    assert (method.proposer, method.solver, method.mode) == ("rule:fcfs", "cpsat", "lns")
    evaluated = run_method(method, instance, time_limit=1, workers=1, seed=0, samples=1)
    assert evaluated.schedule.violations() == []
    planned = Scheduler(policy="rule:fcfs", warm_start="lns", time_limit=1, workers=1).schedule(instance)
    assert planned.schedule.violations() == [] and planned.info["warm_start"]["mode"] == "lns"
    out = tmp_path / "plan.json"
    argv = ["solve", "paper-12agv", "--warm-start", "rule:fcfs@guard", "--mode", "lns", "--time-limit", "2"]
    assert main([*argv, "--workers", "1", "--out", str(out)]) == 0
    written = json.loads(out.read_text())
    assert written["violations"] == [] and written["solver"] == "lns+rule:fcfs@guard"
    assert main(["solve", "paper-12agv", "--mode", "lns"]) == 2  # lns needs --warm-start


@pytest.mark.parametrize(
    "bad",
    [
        {"step_time": 0},
        {"size": 2, "min_size": 4},
        {"band": -1},
        {"epsilon": 2},
        {"sub_probing_level": -1},
        {"sub_linearization_level": 1.5},
        {"parallel": 0},
        {"step_times": ()},
        {"step_times": (0.2, -1)},
    ],
)
def test_bad_settings_name_the_field(bad):
    with pytest.raises(Exception, match=next(iter(bad)).split("_")[0]):
        LnsSettings(**bad)


def test_with_log_every_new_incumbent_is_a_line_on_stderr(capsys):
    instance = single_track_factory(30, 5)
    result = solve_lns(
        instance, propose("rule:fcfs", instance), time_limit=1.5, workers=1, settings=SEARCH_ONLY, log=True
    )
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0].startswith("lns") and lines[0].endswith("start (proposal)")
    # the annealing step says how it ended, once
    annealing = [line for line in lines if line.startswith("lns annealing: ")]
    assert len(annealing) == ("anneal" in result.info["lns"]) and all(
        "moves in" in line for line in annealing
    )
    # besides: the start, each improvement, the summary
    assert len(lines) - len(annealing) == len(result.history) + 1
    assert lines[-1] == (
        f"lns done: {result.info['lns']['steps']} steps, {result.info['lns']['improvements']} improvements, "
        f"objective {result.objective:.4f}"
    )


def test_several_step_limits_are_chosen_among_each_with_its_own_size():
    instance = single_track_factory(40, 5)
    settings = LnsSettings(step_times=(0.05, 0.3), whole_model_agvs=0)
    result = solve_lns(instance, propose("rule:fcfs", instance), time_limit=3, workers=1, settings=settings)
    assert result.schedule.violations() == []
    lns = result.info["lns"]
    limits = lns["step_limits"]
    assert set(limits) == {"0.05s", "0.3s"} and all(arm["tries"] > 0 for arm in limits.values())
    sub_models = {name: kind for name, kind in lns["kinds"].items() if name != "moves"}  # no limit
    assert sum(arm["tries"] for arm in limits.values()) == sum(k["tries"] for k in sub_models.values())
    assert sum(arm["improvements"] for arm in limits.values()) == sum(
        k["improvements"] for k in sub_models.values()
    )
    one = solve_lns(instance, propose("rule:fcfs", instance), time_limit=1, workers=1, settings=SEARCH_ONLY)
    assert "step_limits" not in one.info["lns"]  # one limit: no second bandit, as before
