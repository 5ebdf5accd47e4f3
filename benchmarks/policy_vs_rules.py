"""The PPO rollout alone against every dispatching rule, on held-out generated instances.

Instances are generated with seeds the training never draws from (training seeds come from
the envs' own generators; these start at 10_000_000) and 20 to 64 AGVs, half on the paper's
line, half on factory layouts. Each instance is rolled out by every rule and by the policy
(greedy, and best of K sampled), the policy both raw (``ppo@raw``) and under the first-come
guard (``ppo``, the default). What the guard alone buys is measured by the same guard over
other choosers: each rule (``rule:NAME@guard``) and uniformly random choices
(``rule:random@guard``). A rollout that breaks a window counts as infeasible. Figures are
ratios to the best *raw* rule on the same instance, all from one run.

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
# the best objectives known (proven optimal for 12 and 15 AGVs by CP-SAT, see the README;
# for 21 AGVs the best CP-SAT has found, below the paper's CPLEX 17.625)
BEST_KNOWN = {"paper-12agv": 9.175, "paper-15agv": 10.975, "paper-21agv": 17.55}


def held_out_instances(count: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    instances = []
    for index in range(count):
        family = "line" if index % 2 == 0 else "factory"
        agvs = int(rng.integers(20, 65))
        instances.append(generate(family, agvs, HELD_OUT_SEED + index))
    return instances


def methods_for(policy: str, samples: int) -> list[str]:
    rules = [f"rule:{name}" for name in rule_names()]
    policies = [f"{policy}@raw", policy]
    if samples > 1:
        policies += [f"{spec} best-of-{samples}" for spec in policies]
    # fcfs under the guard is fcfs itself (the guard only vets choices other than FCFS's)
    guarded = [f"{rule}@guard" for rule in rules if rule != "rule:fcfs"] + ["rule:random@guard"]
    return rules + policies + guarded


def run(instances: list, methods: list[str]) -> list[dict]:
    rows = []
    for instance in instances:
        row = {"instance": instance.name, "agvs": len(instance.agvs), "objectives": {}, "seconds": {}}
        for method in methods:
            spec, _, best_of = method.partition(" best-of-")
            result = rollout_result(instance, spec, samples=int(best_of or 1))
            row["objectives"][method] = result.objective
            row["seconds"][method] = result.runtime
        rules = [row["objectives"][f"rule:{name}"] for name in rule_names()]
        rules = [value for value in rules if value is not None]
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
    columns = {
        "PPO raw greedy": (f"{policy}@raw", 1),
        f"PPO raw best-of-{samples}": (f"{policy}@raw", samples),
        "PPO guarded greedy": (policy, 1),
        f"PPO guarded best-of-{samples}": (policy, samples),
        "random guarded": ("rule:random@guard", 1),
    }
    lines = [
        f"| instance | best-known | best rule | {' | '.join(columns)} |",
        "|---|---|---|" + "---|" * len(columns),
    ]
    for name in ("paper-12agv", "paper-15agv", "paper-21agv"):
        instance = load_instance(name)
        rules = [rollout_result(instance, f"rule:{r}").objective for r in rule_names()]
        best_rule = min(v for v in rules if v is not None)
        known = BEST_KNOWN[name]
        found = [rollout_result(instance, spec, samples=k).objective for spec, k in columns.values()]
        cells = [_gap(value, known) for value in found]
        lines.append(f"| {name} | {known} | {_gap(best_rule, known)} | {' | '.join(cells)} |")
    return "\n".join(lines)


def _gap(value: float | None, known: float) -> str:
    return "breaks a window" if value is None else f"{value:.4g} ({100 * (value / known - 1):+.1f}%)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", type=int, default=50)
    parser.add_argument("--samples", type=int, default=8, help="K of the best-of-K policy rollouts")
    parser.add_argument("--policy", default="ppo", help="ppo (the shipped bundle) or ppo:PATH")
    parser.add_argument("--seed", type=int, default=0, help="draws the sizes of the instances")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/policy_vs_rules.json"))
    args = parser.parse_args()
    rows = run(held_out_instances(args.instances, args.seed), methods_for(args.policy, args.samples))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))
    print(summary(rows))
    print()
    print(paper_table(args.policy, args.samples))


if __name__ == "__main__":
    main()
