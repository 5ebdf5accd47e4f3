"""Proposers (rules and PPO) and the evaluation pipeline."""

import dataclasses
import json

import pytest

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.errors import InputError
from agv_rl.evaluation import Method, evaluate, markdown_table, objective_at, write_outputs
from agv_rl.policies import make_policy, rollout
from agv_rl.proposers import propose, rollout_result
from training.config import load_config
from training.train import train


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny-policy")
    config = dataclasses.replace(load_config("training/configs/tiny.toml"), output_dir=str(out))
    return f"ppo:{train(config, progress_bar=False)}"


def test_rule_proposal_is_the_rule_rollout_with_full_confidence_coverage():
    instance = load_instance("paper-12agv")
    proposal = propose("rule:fcfs", instance)
    assert proposal.zone_orders == rollout(make_policy("fcfs"), instance).zone_orders
    pairs = sum(len(o) * (len(o) - 1) // 2 for o in proposal.zone_orders.values())
    assert len(proposal.confidence) == pairs
    assert all(0 < c <= 1 for c in proposal.confidence.values())


def test_rollout_result_is_validated_or_infeasible():
    feasible = rollout_result(load_instance("paper-21agv"), "rule:fcfs")
    assert feasible.status == "feasible" and feasible.objective == pytest.approx(18.325)
    assert feasible.schedule.violations() == []
    broken = rollout_result(load_instance("paper-12agv"), "rule:earliest_release")
    assert broken.status == "infeasible" and broken.schedule is None and "window" in broken.info["reason"]


def test_ppo_best_of_k_is_the_best_of_independent_rollouts(tiny_policy):
    import numpy as np

    from agv_rl.proposers import resolve

    instance = load_instance("paper-12agv")
    spec = f"{tiny_policy}@raw"
    sampled = propose(spec, instance, samples=6, seed=3)
    assert sampled.zone_orders == propose(spec, instance, samples=6, seed=3).zone_orders  # seeded
    contested = [c for c in propose(spec, instance).confidence.values() if c < 1]
    assert contested, "a PPO proposal reports the probabilities of its decisions"
    # the same six rollouts, run here one by one: the proposal must be the best of them
    policy, max_agvs = resolve(spec)
    rng = np.random.default_rng(3)
    greedy = rollout(policy, instance, max_agvs=max_agvs or None)
    draws = [rollout(policy, instance, max_agvs=max_agvs or None, rng=rng) for _ in range(5)]
    assert any(d.zone_orders != greedy.zone_orders for d in draws), "sampling should explore"
    best = min([greedy, *draws], key=lambda r: r.score)
    assert sampled.zone_orders == best.zone_orders


def test_unknown_proposers_and_methods_are_refused():
    with pytest.raises(InputError, match="rule:NAME, ppo, ppo:PATH, ppo-alone"):
        propose("greedy", load_instance("paper-2agv"))
    with pytest.raises(InputError, match="unknown method"):
        Method.parse("cold+hint")
    assert Method.parse("rule:fcfs+fix") == Method("rule:fcfs+fix", "rule:fcfs", "cpsat", "fix")
    assert Method.parse("qubo-sa+rule:fcfs").mode == "warm_start"


def test_evaluation_writes_results_table_and_plot(tmp_path, tiny_policy):
    instances = [load_instance("paper-4agv"), load_instance("paper-7agv")]
    methods = ["cold", "rule:fcfs", "rule:fcfs+hint", f"{tiny_policy}+fix"]
    records = evaluate(instances, methods, time_limit=2, repeats=2, workers=1)
    assert len(records) == 2 * 2 * 4
    cold_7 = [r for r in records if r.instance == "paper-7agv" and r.method == "cold"]
    assert all(r.objective == pytest.approx(4.25) and r.time_to_best_s is not None for r in cold_7)
    fcfs_7 = [r for r in records if r.instance == "paper-7agv" and r.method == "rule:fcfs"]
    assert all(r.objective == pytest.approx(4.35) and r.time_to_best_s is None for r in fcfs_7)
    assert objective_at(cold_7[0], 100.0) == pytest.approx(4.25)
    written = write_outputs(records, tmp_path)
    assert [p.name for p in written] == ["results.json", "table.md", "objective_over_time.png"]
    assert len(json.loads(written[0].read_text())) == 16
    table = markdown_table(records)
    assert "| paper-7agv | cold |" in table
    assert "| paper-7agv | best known (CPLEX, published) |  |  |  |  | 4.25 |  |  |  |" in table
    assert written[2].stat().st_size > 10_000


def test_evaluate_cli(tmp_path, capsys):
    code = main(
        [
            "evaluate",
            "--instances",
            "paper-2agv,paper-4agv",
            "--methods",
            "cold,rule:fcfs",
            "--time-limit",
            "1",
            "--workers",
            "1",
            "--out",
            str(tmp_path / "eval"),
            "--quiet",
            "--no-plot",
        ]
    )
    assert code == 0
    assert "| paper-4agv | rule:fcfs |" in capsys.readouterr().out
    assert (tmp_path / "eval" / "results.json").is_file()
    assert main(["evaluate", "--methods", "cold,bogus", "--out", str(tmp_path / "x")]) == 2


def test_solve_cli_with_warm_start(capsys):
    assert (
        main(["solve", "paper-12agv", "--warm-start", "rule:fcfs", "--time-limit", "5", "--workers", "1"])
        == 0
    )
    out = capsys.readouterr().out
    assert "warm start rule:fcfs (hint): its ordering objective 9.275" in out
    assert main(["solve", "paper-2agv", "--mode", "fix"]) == 2


def test_evaluation_reports_feasible_share_of_sampling_methods():
    methods = ["qubo-sa", "qubo-sa+rule:fcfs"]
    records = evaluate([load_instance("paper-2agv")], methods, time_limit=1, workers=1)
    table = markdown_table(records)
    assert "median feasible share (ours)" in table
    warm = next(r for r in records if r.method == "qubo-sa+rule:fcfs")
    assert warm.info["feasible_share"] == 1 and warm.objective == pytest.approx(4.0)
    assert f"| paper-2agv | qubo-sa+rule:fcfs | 1 | 1 | {warm.info['objective_spread']['min']:.4g}" in table


def test_the_shipped_bundle_reads_any_fleet_size():
    from agv_rl.dispatch import DispatchProcess
    from agv_rl.encoding import Encoder
    from agv_rl.generators import generate

    small = load_instance("paper-21agv")
    trained, wide = Encoder(64), Encoder(80, scale_agvs=64)
    observed, padded = trained.encode(DispatchProcess(small)), wide.encode(DispatchProcess(small))
    # more rows, same meaning: the real rows and the globals are equal, the rest is padding
    assert (padded["agvs"][:64] == observed["agvs"]).all() and not padded["agvs"][64:].any()
    assert (padded["globals"] == observed["globals"]).all()
    big = generate("line", 90, 0)
    assert Encoder.for_instance(big, 64).max_agvs == 90 and Encoder.for_instance(small, 64).max_agvs == 64
    # counts divided by the rows: as in training up to its 64 AGVs, by the fleet beyond
    assert (
        Encoder.for_instance(big, 64).count_scale == 90 and Encoder.for_instance(small, 64).count_scale == 64
    )
    result = rollout_result(big, "ppo@raw").checked()  # more AGVs than the bundle's 64 rows
    assert result.info["decisions"] > 0


def test_solve_cli_with_the_policy_as_solver(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["solve", "paper-12agv", "--solver", "ppo", "--samples", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "feasible with solver ppo" in printed
    overruled = json.loads(out.read_text())["info"]["guard"]["overruled"]
    assert f"guarded: {overruled} of " in printed  # the summary says the guard ran, and how often
    assert main(["validate", "paper-12agv", str(out)]) == 0
    capsys.readouterr()
    assert main(["solve", "paper-7agv", "--solver", "ppo@raw", "--json"]) == 0  # keeps its windows here
    assert json.loads(capsys.readouterr().out)["solver"] == "ppo@raw"
    assert main(["solve", "paper-7agv", "--solver", "ppo:/no/such.safetensors"]) == 2
    assert "no such policy bundle" in capsys.readouterr().err


def test_random_choices_sampled_are_the_best_of_that_many_draws():
    instance = load_instance("paper-21agv")
    draws = make_policy("random", seed=3)  # one stream: each rollout is its next draw
    objectives = [rollout(draws, instance, guard=True).schedule.objective for _ in range(6)]
    assert len(set(objectives)) > 1  # the draws differ, so the best of them is a real choice
    sampled = rollout_result(instance, "rule:random@guard", seed=3, samples=6).checked()
    assert sampled.objective == min(objectives)
    assert rollout_result(instance, "rule:random@guard", seed=3).objective == objectives[0]
    # a rule without randomness has one rollout, however many samples are asked for
    once = rollout_result(instance, "rule:weighted_shortest@guard").objective
    assert rollout_result(instance, "rule:weighted_shortest@guard", samples=6).objective == once


def test_each_rollout_of_a_best_of_k_is_seen_in_order_and_the_best_of_the_first_k_is_its_best_of_k():
    from agv_rl.proposers import ProposerSpec, resolve

    instance = load_instance("paper-21agv")
    spec = "rule:weighted_shortest_sampled@autoguard"
    policy, max_agvs = resolve(spec)
    seen = []
    best = ProposerSpec.parse(spec).best_rollout_of(
        policy, instance, max_agvs=max_agvs or 0, samples=5, seed=0, each=seen.append
    )
    assert len(seen) == 5 and len({r.objective for r in seen}) > 1
    assert best.objective == min(r.objective for r in seen)
    for k in (1, 3):  # a shorter search is the same search's first k rollouts
        shorter = rollout_result(instance, spec, samples=k).objective
        assert shorter == min(r.objective for r in seen[:k])


def test_solve_cli_samples_random_choices_and_refuses_samples_for_other_rules(tmp_path, capsys):
    out = tmp_path / "s.json"
    args = ["solve", "paper-12agv", "--solver", "rule:random@guard", "--samples", "4", "--out", str(out)]
    assert main(args) == 0
    assert (
        json.loads(out.read_text())["objective"]
        == rollout_result(load_instance("paper-12agv"), "rule:random@guard", samples=4).objective
    )
    assert main(["validate", "paper-12agv", str(out)]) == 0
    smith = ["solve", "paper-12agv", "--solver", "rule:weighted_shortest_sampled@lookguard", "--samples", "4"]
    assert main([*smith, "--out", str(out)]) == 0
    assert (
        json.loads(out.read_text())["objective"]
        == rollout_result(
            load_instance("paper-12agv"), "rule:weighted_shortest_sampled@lookguard", samples=4
        ).objective
    )
    assert main(["validate", "paper-12agv", str(out)]) == 0
    capsys.readouterr()
    assert main(["solve", "paper-12agv", "--solver", "rule:fcfs", "--samples", "4"]) == 2
    error = capsys.readouterr().err
    assert "--samples" in error and "rule:random" in error and "(got 4)" in error
    assert "rule:weighted_shortest_sampled" in error
