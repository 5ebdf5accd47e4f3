"""Does the learned policy earn its place? The policy against the strongest cheap alternatives.

One process, every figure a ratio against baselines of the same run and the same instance.

Instances (none seen in training: training draws its seeds from the envs' own generators,
validation from 20_000_000 on; these start at 10_000_000):

* ``paper``: paper-12agv, paper-15agv, paper-21agv (best known from the README: CP-SAT's).
* ``generated``: line and factory layouts in turn, ``--agvs`` AGVs (20 to 200 by default) and
  windows not tuned to FCFS (``window_slack``, agv_rl/generators.py).
* ``held-out family``: the loop family (ring with single-track spurs), which no training
  config draws from, with the same windows.
* ``aisles family`` (``--aisles-instances``, none by default): held-out seeds of the warehouse
  family, which the shipped bundle never saw and training/configs/look-ahead-values-aisles.toml
  and its successors trained on.

Methods: the policy greedy and best-of-K, raw (``ppo@raw``), under the first-come guard
(``ppo@guard``), under the ranked guard (``ppo@rankguard``: an overruled choice is followed by
the policy's next two preferences before FCFS's choice) and under its default, the auto guard
(``ppo``: the better of the look-ahead and the ranked guard's rollouts, then on instances of
at most 200 AGVs the policy guard ``best`` starting from both, its look-aheads finished by the
policy up to 40 AGVs and by Smith's rule above; its control, the same guard for
Smith's rule: ``rule:weighted_shortest@autoguard``, not a yardstick); the FCFS hint
(``rule:fcfs``, which is also every guarded rollout's floor); the one-step look-ahead
(``rule:lookahead``: each candidate finished FCFS, the best completion taken; never worse than
FCFS, so it needs no guard); every other rule under both guards (``rule:NAME@guard``,
``rule:NAME@rankguard``: the rule's runner-ups) and uniform random choices under both
(``rule:random@guard``, ``rule:random@rankguard``: random runner-ups, the control for what the
policy's ranking is worth); the policy, every rule and random under the look-ahead guard
(``@lookguard``: the ranked guard with ``rule:lookahead`` deciding where no try stands or FCFS's
choice is wanted); with ``--samples`` K > 1, random choices with the same search, the best of K
draws under the ranked and the look-ahead guard (``rule:random@rankguard best-of-K``,
``rule:random@lookguard best-of-K``), and Smith's rule with K - 1 draws near it under the auto
guard (``rule:weighted_shortest_sampled@autoguard best-of-K``): not yardsticks, the controls of
the policy's best-of-K; and
the policy greedy under the guards that finish with the policy
itself (``ppo@selfguard``, ``ppo@bestguard``: agv_rl/policies/policy_guard.py; greedy only,
their look-aheads make best-of-K too slow here); and, for a bundle that carries a learned guard,
the policy greedy under it (``ppo@learnedguard``: agv_rl/policies/learned_guard.py, no
look-ahead). A rollout that breaks a window counts as infeasible.

Yardsticks, per instance: the *best guarded heuristic* (the best of ``rule:fcfs``,
``rule:lookahead``, every ``rule:NAME@guard`` and ``rule:random@guard``, and their ``@rankguard``
and ``@lookguard`` forms unless ``--no-rank-guard``) and the *best known*: the best objective of any
method here, improved by a CP-SAT solve of ``--cpsat-seconds`` hinted by the best start of any
method (0: no CP-SAT), or the README's best known for the paper instances.

Reported per group and method: feasible count, mean ratio to the best guarded heuristic, mean
gap to the best known, instances where it beats every guarded heuristic (strictly), and mean
seconds. Then the issue's criterion: the policy's mean gap to the best known against half the
best guarded heuristic's (for ``ppo``, ``ppo@rankguard`` and ``ppo@guard``, greedy and best-of-K).

    python benchmarks/learning.py --instances 50 --loop-instances 10 --samples 8 --cpsat-seconds 30

A changed method can be read against a saved run without running it all again: ``--report
runs/x.json --rerun ppo`` runs ``ppo`` on that run's instances and reports it against that run's
yardsticks and best known (lowered where it beats it); the other methods are as saved. A method
the saved run lacked (say ``--rerun rule:weighted_shortest@autoguard``) is reported too, and
``--save-rerun runs/y.json`` keeps the result, to ``--report`` it again without running anything.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from agv_rl.catalog import load_instance
from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.policies import rule_names
from agv_rl.proposers import rollout_result

HELD_OUT_SEED = 10_000_000
LOOP_SEED = 11_000_000
AISLES_SEED = 11_500_000  # held-out aisles instances (training draws its own seeds: training/)
FAMILY_SEEDS = {"loop": LOOP_SEED, "aisles": AISLES_SEED}
BEST_KNOWN = {"paper-12agv": 9.175, "paper-15agv": 10.975, "paper-21agv": 17.55}  # README (CP-SAT)


def generated_instances(
    count: int, agvs: tuple[int, int], slack: float, seed: int, *, first_seed: int = HELD_OUT_SEED
) -> list[Instance]:
    """Line and factory in turn, sizes drawn by ``seed``, instance seeds from ``first_seed`` on
    (the held-out ones by default; benchmarks/rule_prior.py draws its tuning set apart)."""
    rng = np.random.default_rng(seed)
    families = ("line", "factory")
    return [
        generate(families[i % 2], int(rng.integers(agvs[0], agvs[1] + 1)), first_seed + i, window_slack=slack)
        for i in range(count)
    ]


def add_generated_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that pick the generated instances (:func:`chosen_generated`), as every benchmark
    that reads this set takes them."""
    parser.add_argument("--instances", type=int, default=50, help="held-out generated instances")
    parser.add_argument("--agvs", type=int, nargs=2, default=(20, 200), metavar=("LOW", "HIGH"))
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0, help="draws the sizes of the instances")
    parser.add_argument(
        "--first-seed",
        type=int,
        default=HELD_OUT_SEED,
        help=f"seed of the first generated instance (default: {HELD_OUT_SEED:_}, the held-out set; "
        "choose networks on another, e.g. 12_000_000 or 13_000_000, so that the held-out set stays unseen)",
    )


def chosen_generated(args: argparse.Namespace) -> list[Instance]:
    """The generated instances that :func:`add_generated_arguments`' options pick."""
    return generated_instances(
        args.instances, tuple(args.agvs), args.window_slack, args.seed, first_seed=args.first_seed
    )


def family_instances(
    family: str, count: int, agvs: tuple[int, int], slack: float, seed: int
) -> list[Instance]:
    """``count`` held-out instances of ``family`` (one of :data:`FAMILY_SEEDS`), sizes drawn by
    ``seed``, instance seeds from the family's own first seed on."""
    rng = np.random.default_rng([seed, 1])
    first = FAMILY_SEEDS[family]
    return [
        generate(family, int(rng.integers(agvs[0], agvs[1] + 1)), first + i, window_slack=slack)
        for i in range(count)
    ]


# what each family's --FAMILY-instances option reads (FAMILY_SEEDS' families)
FAMILY_HELP = {
    "loop": "instances of the held-out loop family (a layout no training saw)",
    "aisles": "held-out instances of the aisles family (seeds of their own; trained on since "
    "training/configs/look-ahead-values-aisles.toml, never by the shipped bundle)",
}


def add_family_arguments(parser: argparse.ArgumentParser, *, loop_instances: int = 0) -> None:
    """``--loop-instances``/``--loop-agvs`` and ``--aisles-instances``/``--aisles-agvs``: the
    held-out families' sets (``--window-slack`` and ``--seed`` are :func:`add_generated_arguments`')."""
    for family, text in FAMILY_HELP.items():
        default = loop_instances if family == "loop" else 0
        parser.add_argument(f"--{family}-instances", type=int, default=default, help=f"{text} ({default})")
        parser.add_argument(f"--{family}-agvs", type=int, nargs=2, default=(20, 100), metavar=("LOW", "HIGH"))


def chosen_families(args: argparse.Namespace) -> dict[str, list[Instance]]:
    """Each family of :func:`add_family_arguments` with the instances its options pick ([] for 0)."""
    return {
        family: family_instances(
            family,
            getattr(args, f"{family}_instances"),
            tuple(getattr(args, f"{family}_agvs")),
            args.window_slack,
            args.seed,
        )
        for family in FAMILY_HELP
    }


def heuristics(ranked: bool = True) -> list[str]:
    # fcfs under the guard is fcfs itself (the guard only vets choices other than FCFS's)
    # under @lookguard every rule and random hand what FCFS would do to the look-ahead: the
    # control for what the policy's choices add to it (rule:fcfs@lookguard is rule:lookahead)
    guards = ["@guard", "@rankguard", "@lookguard"] if ranked else ["@guard"]
    rules = [f"rule:{r}{g}" for g in guards for r in rule_names() if r != "fcfs"]
    # the look-ahead needs no guard: FCFS's choice is always among those it weighs
    return ["rule:fcfs", "rule:lookahead", *rules, *(f"rule:random{g}" for g in guards)]


def policies(policy: str, samples: int) -> list[str]:
    # no suffix: the auto guard, the policy's default (agv_rl/proposers.py): the better of the
    # look-ahead and the ranked guard's rollouts, improved by the policy guard on instances of at
    # most 200 AGVs
    names = [f"{policy}@raw", f"{policy}@guard", f"{policy}@rankguard", f"{policy}@lookguard", policy]
    learned = [f"{policy}@learnedguard"] if has_learned_guard(policy) else []  # greedy only
    return names + ([f"{name} best-of-{samples}" for name in names] if samples > 1 else []) + learned


def search_controls(samples: int) -> list[str]:
    """The policy's search budget for cheap choices: the best of ``samples`` random draws under the
    ranked and the look-ahead guard, and of Smith's rule and ``samples - 1`` draws near it under
    the auto guard (``rule:weighted_shortest_sampled``, the strongest; not yardsticks: the
    controls of the policy's best-of-K)."""
    if samples <= 1:
        return []
    random = [f"rule:random{guard} best-of-{samples}" for guard in ("@rankguard", "@lookguard")]
    return [*random, f"rule:weighted_shortest_sampled@autoguard best-of-{samples}"]


# Smith's rule, the strongest rule, under the policy's own default guard (the auto guard, its
# policy look-ahead included): the control for what the policy adds to that search (not a yardstick)
GUARD_CONTROL = "rule:weighted_shortest@autoguard"


def has_learned_guard(policy: str) -> bool:
    """Whether the bundle ``policy`` names (ppo or ppo:PATH) carries a learned guard."""
    from agv_rl.proposers import resolve

    return getattr(resolve(policy)[0], "learned_guard", None) is not None


def policy_guards(policy: str) -> list[str]:
    return [f"{policy}@selfguard", f"{policy}@bestguard"]


def run_instance(
    instance: Instance, methods: list[str], cpsat_seconds: float, known: float | None, yardsticks: list[str]
) -> dict:
    row: dict = {"instance": instance.name, "agvs": len(instance.agvs), "objectives": {}, "seconds": {}}
    orders = {}
    for method in methods:
        spec, _, best_of = method.partition(" best-of-")
        result = rollout_result(instance, spec, samples=int(best_of or 1))
        row["objectives"][method] = result.objective
        row["seconds"][method] = result.runtime
        if result.schedule is not None:
            orders[method] = result.schedule.zone_orders
    found = {m: v for m, v in row["objectives"].items() if v is not None}
    row["best_guarded"] = _best(row, yardsticks)
    best = min(found.values()) if found else None
    if cpsat_seconds > 0 and found:
        best_method = min(found, key=found.get)
        row["cpsat_hint"] = best_method
        best = min(best, _hinted_cpsat(instance, best_method, orders[best_method], cpsat_seconds) or best)
    if known is not None:
        best = known if best is None else min(best, known)
    row["best_known"] = best
    return row


def _hinted_cpsat(instance: Instance, method: str, orders: dict, seconds: float) -> float | None:
    from agv_rl.warmstart import Proposal, solve_warm

    proposal = Proposal(method, orders)
    return solve_warm(instance, proposal, mode="hint", time_limit=seconds, workers=1).checked().objective


def summary(rows: list[dict], methods: list[str]) -> str:
    lines = [
        "| method | feasible | mean ratio to best guarded heuristic | mean gap to best known "
        "| beats every guarded heuristic | mean s |",
        "|---|---|---|---|---|---|",
    ]
    for method in methods:
        ratios, gaps, wins, feasible = [], [], 0, 0
        for row in rows:
            value = row["objectives"][method]
            if value is None:
                continue
            feasible += 1
            if row["best_guarded"]:
                ratios.append(value / row["best_guarded"])
                wins += _beats(row, method)
            if row["best_known"]:
                gaps.append(100 * (value / row["best_known"] - 1))
        seconds = statistics.mean(row["seconds"][method] for row in rows)
        ratio = f"{statistics.mean(ratios):.4f}" if ratios else "-"
        gap = f"{statistics.mean(gaps):+.2f}%" if gaps else "-"
        lines.append(f"| {method} | {feasible}/{len(rows)} | {ratio} | {gap} | {wins} | {seconds:.2f} |")
    return "\n".join(lines)


def criterion(rows: list[dict], policy: str) -> str:
    """The issue's test: the guarded greedy policy's mean gap at most half the best guarded heuristic's."""
    pairs = [
        (row["objectives"][policy] / row["best_known"] - 1, row["best_guarded"] / row["best_known"] - 1)
        for row in rows
        if row["objectives"][policy] is not None and row["best_guarded"] and row["best_known"]
    ]
    if not pairs:
        return "no instance where both are feasible"
    mine, theirs = (statistics.mean(p) for p in zip(*pairs, strict=True))
    verdict = "met" if mine <= theirs / 2 else "not met"
    # where the best guarded heuristic is the best known there is no gap to close a share of
    closes = f"closes {100 * (1 - mine / theirs):.0f}% of the gap" if theirs > 0 else "no gap to close"
    return (
        f"{policy}: mean gap to best known {100 * mine:+.2f}%, best guarded heuristic {100 * theirs:+.2f}% "
        f"-> {closes} (half needed: {verdict}; {len(pairs)} instances)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_generated_arguments(parser)  # --window-slack is the held-out families' too
    add_family_arguments(parser, loop_instances=10)
    parser.add_argument("--samples", type=int, default=8, help="K of the best-of-K policy rollouts")
    parser.add_argument(
        "--policy",
        default="ppo",
        help="ppo (the shipped bundle, guarded with the rule prior), ppo-alone or ppo:PATH",
    )
    parser.add_argument(
        "--compare-policy", default=None, help="another policy (ppo-alone, ppo:PATH), greedy only"
    )
    parser.add_argument("--cpsat-seconds", type=float, default=0.0, help="hinted CP-SAT for the best known")
    parser.add_argument("--no-paper", action="store_true")
    parser.add_argument(
        "--no-policy-guards", action="store_true", help="leave out POLICY@selfguard and POLICY@bestguard"
    )
    parser.add_argument(
        "--no-rank-guard",
        action="store_true",
        help="leave the heuristics' ranked-guard forms (rule:NAME@rankguard, rule:random@rankguard) out",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/learning.json"))
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="print the tables of a saved --out file again, running nothing (but --rerun)",
    )
    parser.add_argument(
        "--rerun",
        action="append",
        default=[],
        metavar="METHOD",
        help="with --report: run METHOD (say ppo, after its default changed) again on the saved run's "
        "instances, and report it against the saved run's yardsticks and best known (repeatable)",
    )
    parser.add_argument(
        "--save-rerun",
        type=Path,
        default=None,
        metavar="PATH",
        help="with --rerun: write the saved run with the methods run again (and any best known they "
        "lowered) to PATH, to --report it later without running them again",
    )
    args = parser.parse_args()
    if args.rerun and not args.report:
        parser.error("--rerun needs --report: the saved run whose instances and yardsticks it reads")
    if args.save_rerun and not args.rerun:
        parser.error("--save-rerun needs --rerun: without it there is nothing new to save")
    if args.report:  # the saved run's own arguments say which methods it ran
        saved = json.loads(args.report.read_text())
        rerun, save_to = args.rerun, args.save_rerun
        args = argparse.Namespace(**(vars(args) | saved["args"]))
        rerun_methods(saved["results"], rerun, args)
        methods = method_names(args)  # methods run again that the saved run lacked are reported too
        extra = [m for m in dict.fromkeys(saved["args"].get("extra_methods", []) + rerun) if m not in methods]
        methods += extra
        if save_to is not None:
            saved["args"]["extra_methods"] = extra
            save_to.parent.mkdir(parents=True, exist_ok=True)
            save_to.write_text(json.dumps(saved, indent=2))
        report(saved["results"], methods, args, saved["args"].get("total_s"))
        if rerun:
            print(f"({', '.join(rerun)}: run again now, on the saved run's instances; the rest as saved)")
        return
    ranked = not args.no_rank_guard
    methods = method_names(args)
    groups = instance_groups(args)
    started = time.perf_counter()
    results: dict[str, list[dict]] = {}
    for group, instances in groups.items():
        results[group] = []
        for index, instance in enumerate(instances):
            cpsat = 0.0 if group == "paper" else args.cpsat_seconds
            row = run_instance(instance, methods, cpsat, BEST_KNOWN.get(instance.name), heuristics(ranked))
            results[group].append(row)
            print(
                f"[{group} {index + 1}/{len(instances)}] {instance.name}: best guarded "
                f"{row['best_guarded']}, best known {row['best_known']} "
                f"({time.perf_counter() - started:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    total = time.perf_counter() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    saved_args = vars(args) | {"out": str(args.out), "report": None, "total_s": round(total)}
    args.out.write_text(json.dumps({"args": saved_args, "results": results}, indent=2))
    report(results, methods, args, total)


def instance_groups(args: argparse.Namespace) -> dict[str, list[Instance]]:
    families = chosen_families(args)
    return {
        "paper": [] if args.no_paper else [load_instance(n) for n in BEST_KNOWN],
        "generated": chosen_generated(args),
        "held-out family (loop)": families["loop"],
        "aisles family": families["aisles"],  # held out for the shipped bundle, not for every network
    }


def rerun_methods(results: dict[str, list[dict]], methods: list[str], args: argparse.Namespace) -> None:
    """Run ``methods`` again on a saved run's instances (rebuilt from its arguments), in place:
    their objectives and seconds replaced, the best known lowered where they beat it."""
    if not methods:
        return
    yardsticks = heuristics(not args.no_rank_guard)
    started = time.perf_counter()
    for group, instances in instance_groups(args).items():
        for index, (instance, row) in enumerate(zip(instances, results.get(group, []), strict=True)):
            print(
                f"[rerun {group} {index + 1}/{len(instances)}] {instance.name} "
                f"({time.perf_counter() - started:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
            if instance.name != row["instance"]:
                raise SystemExit(f"--rerun: the saved instance {row['instance']} is not {instance.name}")
            for method in methods:
                spec, _, best_of = method.partition(" best-of-")
                result = rollout_result(instance, spec, samples=int(best_of or 1))
                row["objectives"][method] = result.objective
                row["seconds"][method] = result.runtime
                if result.objective is not None and row["best_known"] is not None:
                    row["best_known"] = min(row["best_known"], result.objective)
            row["best_guarded"] = _best(row, yardsticks)


def method_names(args: argparse.Namespace) -> list[str]:
    methods = policies(args.policy, args.samples) + heuristics(not args.no_rank_guard)
    methods += [*search_controls(args.samples), GUARD_CONTROL]
    methods += [] if args.no_policy_guards else policy_guards(args.policy)
    return methods + (policies(args.compare_policy, 1) if args.compare_policy else [])


def report(
    results: dict[str, list[dict]], methods: list[str], args: argparse.Namespace, total: float | None
) -> None:
    ran = [row["objectives"] for rows in results.values() for row in rows]
    methods = [m for m in methods if all(m in objectives for objectives in ran)]  # an older --report
    for group, rows in results.items():
        if not rows:
            continue
        sizes = [r["agvs"] for r in rows]
        print(f"\n### {group}: {len(rows)} instances, {min(sizes)}-{max(sizes)} AGVs\n")
        print(summary(rows, methods))
        print()
        names = [args.policy, f"{args.policy}@rankguard", f"{args.policy}@guard", f"{args.policy}@lookguard"]
        names += [f"{name} best-of-{args.samples}" for name in names] if args.samples > 1 else []
        names += [] if args.no_policy_guards else policy_guards(args.policy)
        names += [GUARD_CONTROL] if GUARD_CONTROL in methods else []  # an older --report may lack it
        for name in names:
            print(criterion(rows, name))
        if not args.no_rank_guard:  # the yardstick of the issue: the first-come-guard heuristics
            plain = [dict(row, best_guarded=_best(row, heuristics(ranked=False))) for row in rows]
            print(
                "\nAgainst the first-come-guard heuristics only "
                "(fcfs, rule:lookahead, rule:NAME@guard, rule:random@guard):"
            )
            for name in names:
                wins = sum(1 for row in plain if _beats(row, name))
                print(f"{criterion(plain, name)}; beats all of them on {wins}/{len(plain)}")
        controls = [c for c in search_controls(args.samples) if c in methods]
        if controls:
            print("\nThe same search budget for cheap choices (per instance, objective to the control's):")
        for control in controls:
            for name in (args.policy, f"{args.policy}@lookguard"):
                print(head_to_head(rows, f"{name} best-of-{args.samples}", control))
    if total is not None:
        print(f"\n(total {total:.0f} s)")


def head_to_head(rows: list[dict], method: str, control: str) -> str:
    """``method`` against ``control`` on the instances where both keep every window."""
    pairs = [
        (row["objectives"][method], row["objectives"][control])
        for row in rows
        if row["objectives"].get(method) is not None and row["objectives"].get(control) is not None
    ]
    if not pairs:
        return f"{method} against {control}: no instance where both are feasible"
    better = sum(1 for mine, theirs in pairs if mine < theirs - 1e-9)
    worse = sum(1 for mine, theirs in pairs if mine > theirs + 1e-9)
    ratio = statistics.mean(mine / theirs for mine, theirs in pairs)
    return f"{method} against {control}: {ratio:.4f}, better on {better}, worse on {worse} of {len(pairs)}"


def _best(row: dict, yardsticks: list[str]) -> float | None:
    found = [row["objectives"][m] for m in yardsticks if row["objectives"].get(m) is not None]
    return min(found) if found else None


def _beats(row: dict, method: str) -> bool:
    value = row["objectives"].get(method)
    return value is not None and row["best_guarded"] is not None and value < row["best_guarded"] - 1e-9


if __name__ == "__main__":
    main()
