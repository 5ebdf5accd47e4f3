"""Simulated annealing on zone orders (agv_rl.lns.anneal), alone and as the LNS's first step."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.jit import NUMBA
from agv_rl.lns import solve_lns
from agv_rl.lns.anneal import _anneal, anneal_orders
from agv_rl.lns.order_moves import MoveTables, better_than, improve_orders
from agv_rl.lns.search import LnsSettings
from agv_rl.proposers import propose
from agv_rl.timetable import earliest_timetable
from agv_rl.timetable_jit import tables_of
from tests.conftest import SMALL_FLEETS, fcfs

compiled_only = pytest.mark.skipif(NUMBA is None, reason="annealing in the search needs numba's kernel")


@pytest.mark.parametrize("instance", SMALL_FLEETS.values(), ids=SMALL_FLEETS.keys())
def test_annealing_improves_fcfs_and_returns_a_valid_earliest_timetable(instance):
    start = fcfs(instance)
    outcome = anneal_orders(instance, start, trials=4000, seed=1)
    better = outcome.schedule
    assert better.violations() == [] and better.objective < start.objective
    assert outcome.trials == 4000 and outcome.improved > 0
    assert better.enter == earliest_timetable(instance, better.zone_orders).enter
    again = anneal_orders(instance, start, trials=4000, seed=1)  # seeded: the same answer
    assert again.schedule.enter == better.enter and again.accepted == outcome.accepted


def test_annealing_takes_worse_moves_and_gets_past_where_improving_moves_stall():
    instance = generate("factory", 80, 4, window_slack=1)
    start = fcfs(instance)
    stalled = improve_orders(instance, start, trials=20_000, patience=3000, seed=0).schedule
    annealed = anneal_orders(instance, stalled, trials=20_000, seed=0)
    # more moves taken than improvements of the best: some were worse
    assert annealed.accepted > annealed.improved > 0
    assert annealed.schedule.objective < stalled.objective


def test_a_timed_run_tries_moves_and_is_never_worse():
    instance = generate("line", 60, 2, window_slack=1)
    start = fcfs(instance)
    outcome = anneal_orders(instance, start, seconds=0.3, seed=2)
    assert outcome.trials > 0
    assert outcome.schedule.violations() == [] and outcome.schedule.objective <= start.objective


def test_no_moves_return_the_start_and_bad_settings_name_their_field():
    instance = generate("factory", 30, 1, window_slack=1)
    start = fcfs(instance)
    assert anneal_orders(instance, start, trials=0).schedule is start
    for arguments, field in (
        ({}, "trials"),
        ({"trials": 10, "seconds": 1.0}, "trials"),
        ({"trials": -1}, "trials"),
        ({"seconds": 0}, "seconds"),
        ({"trials": 10, "reach": 0}, "reach"),
        ({"trials": 10, "temperatures": (0.01, 0.1)}, "temperatures"),
        ({"trials": 10, "temperatures": (0.1, 0.0)}, "temperatures"),
    ):
        with pytest.raises(InputError, match=field):
            anneal_orders(instance, start, **arguments)


@pytest.mark.skipif(NUMBA is None, reason="compares the compiled kernel with its plain Python")
def test_the_compiled_kernel_and_the_plain_one_agree():
    instance = generate("factory", 40, 2, window_slack=1)
    tables = tables_of(instance)
    start = fcfs(instance)
    offsets, visits = tables.ordered_visits(start.zone_orders)
    moves = MoveTables.of(instance, tables, offsets, visits)
    rng = np.random.default_rng(3)
    draws = rng.integers(0, 2**31 - 1, size=(1500, 3), dtype=np.int64)
    chances = rng.random(1500)
    scale = start.objective / len(instance.agvs)
    answers = []
    for kernel in (_anneal, _anneal.py_func):
        now, best = visits.copy(), visits.copy()
        figures = kernel(
            offsets,
            now,
            best,
            start.objective,
            start.objective,
            moves.arguments(),
            draws,
            chances,
            8,
            0.2 * scale,
            0.01 * scale,
            tables.kernel_arguments(),
        )
        answers.append((now.tolist(), best.tolist(), figures))
    fast, plain = answers
    assert fast[:2] == plain[:2] and fast[2][2:] == plain[2][2:]
    assert fast[2][0] == pytest.approx(plain[2][0]) and fast[2][1] == pytest.approx(plain[2][1])
    assert fast[2][3] > 0  # the best improved


@compiled_only
def test_the_search_anneals_first_and_every_step_stays_valid():
    instance = generate("factory", 60, 3, window_slack=1)
    proposal = propose("rule:fcfs", instance)
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0.5)
    result = solve_lns(instance, proposal, time_limit=3, workers=2, settings=settings)
    assert result.schedule.violations() == [] and result.info["lns"]["rejected_invalid"] == 0
    objectives = [value for _, value in result.history]
    assert objectives == sorted(objectives, reverse=True)
    anneal = result.info["lns"]["anneal"]
    # it improved on its start; taken or not (the sub-models may have done better meanwhile),
    # the answer is at least as good as what it ended at
    assert anneal["trials"] > 0 and anneal["ended"] < anneal["from"]
    assert result.objective <= anneal["ended"]
    # the sub-models and moves ran beside it
    assert sum(kind["tries"] for kind in result.info["lns"]["kinds"].values()) > 0
    without = solve_lns(
        instance, proposal, time_limit=1, workers=2, settings=LnsSettings(whole_model_agvs=0, anneal_share=0)
    )
    assert "anneal" not in without.info["lns"]


@compiled_only
def test_two_chains_anneal_at_once_and_the_best_is_kept():
    instance = generate("factory", 60, 3, window_slack=1)
    proposal = propose("rule:fcfs", instance)
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0.5, anneal_chains=2)
    result = solve_lns(instance, proposal, time_limit=2, workers=2, settings=settings)
    anneal = result.info["lns"]["anneal"]
    assert anneal["chains"] == 2 and anneal["taken"]
    assert result.schedule.violations() == [] and result.objective <= anneal["ended"] < anneal["from"]
    # one worker: one chain, whatever is asked
    alone = solve_lns(instance, proposal, time_limit=1, workers=1, settings=settings)
    assert alone.info["lns"]["anneal"]["chains"] == 1


@compiled_only
def test_the_chains_anneal_from_the_start_the_other_start_and_smith_s_rule():
    instance = generate("factory", 60, 3, window_slack=1)
    proposal = propose("rule:shortest_remaining@rankguard", instance, fallback=True)
    assert proposal.fallback is not None
    taken, other = sorted(
        earliest_timetable(instance, p.zone_orders).objective for p in (proposal, proposal.fallback)
    )
    smith = earliest_timetable(instance, propose("rule:weighted_shortest@rankguard", instance).zone_orders)
    assert len({taken, other, smith.objective}) == 3  # three starts, each keeping the windows
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0.5)
    result = solve_lns(instance, proposal, time_limit=2, workers=2, settings=settings)
    anneal = result.info["lns"]["anneal"]
    assert sorted(anneal["starts"]) == pytest.approx(sorted([taken, other, smith.objective]))
    assert anneal["chains"] == 3 and anneal["from"] == pytest.approx(taken)
    assert result.schedule.violations() == [] and result.objective <= anneal["ended"] < min(anneal["starts"])
    # two chains: the start and the other; without the other start, the start twice
    two = replace(settings, anneal_chains=2)
    found = solve_lns(instance, proposal, time_limit=1, workers=2, settings=two).info["lns"]["anneal"]
    assert sorted(found["starts"]) == pytest.approx([taken, other])
    same = replace(two, anneal_other_start=False)
    alike = solve_lns(instance, proposal, time_limit=1, workers=2, settings=same).info["lns"]["anneal"]
    assert alike["starts"] == pytest.approx([taken] * 2)
    # a larger fleet than anneal_chains_agvs: one chain, from the start
    large = replace(settings, anneal_chains_agvs=59)
    one = solve_lns(instance, proposal, time_limit=1, workers=2, settings=large).info["lns"]["anneal"]
    assert one["starts"] == pytest.approx([taken])


@compiled_only  # a timed run: in plain Python its first chunk of moves alone outlasts it
def test_annealing_offers_its_best_so_far_as_it_goes():
    instance = SMALL_FLEETS["factory"]
    start = fcfs(instance)
    offered = []
    outcome = anneal_orders(
        instance, start, seconds=0.5, seed=2, on_better=lambda value, visits: offered.append((value, visits))
    )
    values = [value for value, _ in offered]
    assert len(values) > 1 and values == sorted(values, reverse=True) and values[0] < start.objective
    assert outcome.schedule.objective == pytest.approx(values[-1])
    tables = tables_of(instance)
    offsets = tables.ordered_visits(start.zone_orders)[0]
    checked = better_than(instance, start, offsets, offered[-1][1])  # what the search would take
    assert checked is not None and checked.enter == outcome.schedule.enter


@compiled_only
def test_the_search_takes_the_annealing_s_best_before_its_chains_end():
    instance = generate("factory", 60, 3, window_slack=1)
    proposal = propose("rule:weighted_shortest@rankguard", instance, fallback=True)
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0.8, anneal_chains=2)
    result = solve_lns(instance, proposal, time_limit=3, workers=2, settings=settings)
    anneal = result.info["lns"]["anneal"]
    assert anneal["taken_early"] > 0 and anneal["taken"]
    # improvements recorded while both chains were annealing (they hold both workers until 2.4 s)
    during = [at for at, _ in result.history if proposal.seconds + 0.2 < at < proposal.seconds + 2.2]
    assert during
    objectives = [value for _, value in result.history]
    assert objectives == sorted(objectives, reverse=True) and result.schedule.violations() == []
    assert result.info["lns"]["rejected_invalid"] == 0


def test_the_other_starts_settings_are_checked():
    with pytest.raises(InputError, match="anneal_other_start"):
        LnsSettings(anneal_other_start="yes")
    for bad in ("rule:nonsense", 3):
        with pytest.raises(InputError, match="anneal_rule_start"):
            LnsSettings(anneal_rule_start=bad)
    assert LnsSettings(anneal_rule_start=None).anneal_rule_start is None


@compiled_only
def test_with_one_worker_the_search_anneals_before_the_sub_models():
    instance = generate("line", 60, 2, window_slack=1)
    proposal = propose("rule:fcfs", instance)
    settings = LnsSettings(whole_model_agvs=0, step_time=0.2, anneal_share=0.5)
    result = solve_lns(instance, proposal, time_limit=2, workers=1, settings=settings)
    assert result.schedule.violations() == []
    assert result.info["lns"]["anneal"]["taken"]
    assert sum(kind["tries"] for kind in result.info["lns"]["kinds"].values()) > 0


def test_annealing_settings_are_checked():
    for value in (-0.1, 1.5, True, "half"):
        with pytest.raises(InputError, match="anneal_share"):
            LnsSettings(anneal_share=value)
    for value in ((0.1,), (0.01, 0.1), (0.1, -1), (0.2, "x")):
        with pytest.raises(InputError, match="anneal_temperatures"):
            LnsSettings(anneal_temperatures=value)
    assert LnsSettings(anneal_temperatures=[0.3, 0.01]).anneal_temperatures == (0.3, 0.01)
    for value in (0, 1.5, True):
        with pytest.raises(InputError, match="anneal_chains"):
            LnsSettings(anneal_chains=value)


def test_a_rule_start_that_fails_leaves_its_chain_on_the_search_s_start(monkeypatch):
    import agv_rl.proposers as proposers
    from agv_rl.errors import AgvRlError
    from agv_rl.lns.chains import rolled_out

    instance = SMALL_FLEETS["factory"]
    smith = rolled_out(instance, "rule:weighted_shortest@rankguard")
    assert smith is not None and smith.violations() == []

    def failing(*args, **kwargs):
        raise AgvRlError("the rollout failed")

    monkeypatch.setattr(proposers, "propose", failing)
    assert rolled_out(instance, "rule:weighted_shortest@rankguard") is None
