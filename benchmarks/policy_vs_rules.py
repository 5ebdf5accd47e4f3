"""The PPO rollout alone against every dispatching rule, on held-out generated instances.

Instances are generated with seeds the training never draws from (training seeds come from
the envs' own generators; these start at 10_000_000) and 20 to 64 AGVs, half on the paper's
line, half on factory layouts. Each instance is rolled out by every rule and by the policy
(greedy, and best of K sampled). A rollout that breaks a window counts as infeasible. Figures
are ratios to the best rule on the same instance, all from one run.

    python benchmarks/policy_vs_rules.py --instances 50 --samples 8
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

from agv_rl.catalog import load_instance
from agv_rl.generators import generate
from agv_rl.policies import rule_names
from agv_rl.proposers import rollout_result

HELD_OUT_SEED = 10_000_000


def held_out_instances(count: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    instances = []
    for index in range(count):
        family = "line" if index % 2 == 0 else "factory"
        agvs = int(rng.integers(20, 65))
        instances.append(generate(family, agvs, HELD_OUT_SEED + index))
    return instances


def run(instances: list, policy: str, samples: int) -> list[dict]:
    methods = (
        [f"rule:{name}" for name in rule_names()]
        + [policy]
        + ([f"{policy} best-of-{samples}"] if samples > 1 else [])
    )
    rows = []
    for instance in instances:
        row = {"instance": instance.name, "agvs": len(instance.agvs), "objectives": {}, "seconds": {}}
        for method in methods:
            spec, _, best_of = method.partition(" best-of-")
            result = rollout_result(instance, spec, samples=int(best_of or 1))
            row["objectives"][method] = result.objective
            row["seconds"][method] = result.runtime
        rules = [v for k, v in row["objectives"].items() if k.startswith("rule:") and v is not None]
        row["best_rule"] = min(rules) if rules else None
        rows.append(row)
    return rows


def summary(rows: list[dict]) -> str:
    methods = list(rows[0]["objectives"])
    lines = [
        "| method | feasible | mean ratio to best rule | wins vs best rule | ties | mean s |",
        "|---|---|---|---|---|---|",
    ]
    for method in methods:
        ratios, wins, ties, feasible = [], 0, 0, 0
        for row in rows:
            value, best = row["objectives"][method], row["best_rule"]
            if value is None or best is None:
                continue
            feasible += 1
            ratios.append(value / best)
            wins += value < best - 1e-9
            ties += abs(value - best) <= 1e-9
        mean_s = statistics.mean(row["seconds"][method] for row in rows)
        ratio = f"{statistics.mean(ratios):.4f}" if ratios else "-"
        lines.append(f"| {method} | {feasible}/{len(rows)} | {ratio} | {wins} | {ties} | {mean_s:.3f} |")
    return "\n".join(lines)


def paper_table(policy: str, samples: int) -> str:
    lines = ["| instance | best rule | PPO greedy | PPO best-of-K |", "|---|---|---|---|"]
    for name in ("paper-12agv", "paper-15agv", "paper-21agv"):
        instance = load_instance(name)
        rules = [rollout_result(instance, f"rule:{r}").objective for r in rule_names()]
        best_rule = min(v for v in rules if v is not None)
        greedy = rollout_result(instance, policy).objective
        sampled = rollout_result(instance, policy, samples=samples).objective
        lines.append(f"| {name} | {best_rule} | {greedy} | {sampled} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", type=int, default=50)
    parser.add_argument("--samples", type=int, default=8, help="K of the best-of-K policy rollouts")
    parser.add_argument("--policy", default="ppo", help="ppo (the shipped bundle) or ppo:PATH")
    parser.add_argument("--seed", type=int, default=0, help="draws the sizes of the instances")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/policy_vs_rules.json"))
    args = parser.parse_args()
    rows = run(held_out_instances(args.instances, args.seed), args.policy, args.samples)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))
    print(summary(rows))
    print()
    print(paper_table(args.policy, args.samples))


if __name__ == "__main__":
    main()
