"""Core subcommands: ``instances``, ``solve``, ``validate`` and ``stats``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from agv_rl.catalog import bundled_names, load_instance, published, published_objective

# the option types live with the parser; re-exported here, where subcommand modules import them
from agv_rl.cli.parsing import (
    EXIT_BAD_INPUT,
    fraction,
    key_value,
    non_negative_int,
    positive_float,
    positive_int,
)
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.result import Result
from agv_rl.schedule import Schedule

FORMULATIONS = ("tight", "paper")


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_instances(subparsers)
    _register_solve(subparsers)
    _register_validate(subparsers)
    _register_stats(subparsers)


# ----- helpers shared by subcommands -------------------------------------------------------
def write_json(path: Path, data: Any) -> None:
    """Write atomically: a failed write never leaves a half-written file behind."""
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    temporary.replace(path)


# ----- instances ---------------------------------------------------------------------------
def _register_instances(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "instances",
        help="list the bundled instances",
        description="List the bundled instances; any command taking INSTANCE accepts these names.",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(handler=_instances)


def _instances(args: argparse.Namespace) -> int:
    rows = []
    for name in bundled_names():
        instance = load_instance(name)
        rows.append(
            {
                "name": name,
                "agvs": len(instance.agvs),
                "zones": len(instance.zones),
                "d_max": instance.d_max,
                "cplex_objective": published_objective(instance),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':<14}{'AGVs':>6}{'zones':>7}{'d_max':>7}  published CPLEX objective")
    for row in rows:
        cplex = "-" if row["cplex_objective"] is None else f"{row['cplex_objective']:g}"
        print(f"{row['name']:<14}{row['agvs']:>6}{row['zones']:>7}{row['d_max']:>7}  {cplex}")
    return 0


# ----- solve -------------------------------------------------------------------------------
def _register_solve(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "solve",
        help="solve an instance and print the timetable",
        description="Solve INSTANCE (a bundled name or an agv-instance/1 file). A summary goes "
        "to stdout; --out writes the validated agv-schedule/1 JSON.",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument(
        "--solver",
        default="cpsat",
        help="cpsat (default), rule:NAME (a dispatching rule: fcfs, earliest_release, highest_weight, "
        "least_slack, shortest_remaining, weighted_shortest; lookahead, each candidate finished first "
        "come, first served and the best taken; random), ppo / ppo:BUNDLE (the policy's own "
        "rollout; unsuffixed, under the auto guard: the better of the look-ahead and the ranked "
        "guard's rollouts, then look-aheads each finished by several heuristics, the best counting: "
        "the policy itself and five rules up to 40 AGVs, the rules up to 100, two of them up to 200; "
        "@lookguard, "
        "@rankguard, @guard or @raw for the look-ahead guard, the ranked guard, the first-come "
        "guard or none (@raw: the bundle's raw actor, if it carries one), @fullguard for the auto "
        "guard looking ahead from every legal action up to 100 AGVs (several times slower, "
        "better), @selfguard/@bestguard for a guard that finishes with the policy itself, "
        "@learnedguard for the bundle's learned guard; --samples K for the best of K; guarded, it "
        "reads Smith's rule as a prior, ppo-alone / ppo-alone:BUNDLE the network alone, ppo-race / "
        "ppo-race:BUNDLE its search raced against Smith's rule's, the K shared), or another "
        "registered solver",
    )
    parser.add_argument(
        "--formulation",
        choices=FORMULATIONS,
        default=None,
        help="CP-SAT model: tight (default; no big-M, strengthened) or paper (exactly MODEL.md)",
    )
    parser.add_argument(
        "--time-limit",
        type=positive_float,
        default=None,
        metavar="S",
        help="wall-clock limit in seconds (default 10; for qubo-sa one batch of reads, "
        "for dwave-cqm Leap's minimum for the model). A warm start's proposal may take 80%% of it, "
        "then finishes first come, first served; --solver ppo has no limit unless one is given",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="CP-SAT search workers (default 2)",
    )
    parser.add_argument(
        "--seed", type=non_negative_int, default=None, metavar="N", help="random seed (default 0)"
    )
    parser.add_argument(
        "--log",
        action="store_true",
        default=None,
        help="print the solver's search log to stderr "
        "(--mode lns: a line per improvement, and one as each annealing chain ends)",
    )
    parser.add_argument(
        "--warm-start",
        metavar="PROPOSER",
        default=None,
        help="warm-start the solver with an ordering: ppo (the shipped policy; guarded, with Smith's "
        "rule as a prior), ppo-alone (the network alone), ppo-race (with --samples: its search raced "
        "against Smith's rule's), ppo:BUNDLE, rule:NAME; "
        "suffix @rankguard, @guard or @raw to run it under the ranked guard, the first-come guard "
        "or none (ppo@raw: the bundle's raw actor, if it carries one; default: ppo under the ranked "
        "guard, rules raw); ppo also takes @autoguard (the better of the look-ahead and the "
        "ranked guard, then look-aheads finished by the policy and five rules up to 40 AGVs, by "
        "the rules up to 100, by two of them up to 200), @fullguard (the auto guard looking ahead "
        "from every legal action up to 100 AGVs), @selfguard or "
        "@bestguard (look-ahead with the policy itself) or @learnedguard (the bundle's learned "
        "guard, no look-ahead)",
    )
    parser.add_argument(
        "--mode",
        choices=("hint", "fix", "lns"),
        default=None,
        help="CP-SAT warm start: hint = complete hint (default); fix = fix the most confident orders, "
        "then release them; lns = large-neighbourhood search from the proposal (large fleets)",
    )
    parser.add_argument(
        "--fix-fraction",
        type=fraction,
        default=None,
        metavar="F",
        help="share of order pairs fixed in --mode fix (default 0.5)",
    )
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        metavar="K",
        help="policy rollouts: 1 = greedy (default), K = best of greedy and K-1 sampled "
        "(rule:random: the best of K draws; rule:weighted_shortest_sampled: Smith's rule and K-1 draws)",
    )
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        type=key_value,
        help="a solver-specific option (e.g. --option num_reads=64 --option penalty=5); "
        "VALUE is read as JSON when it parses, else as a string",
    )
    parser.add_argument("--out", type=Path, metavar="FILE", help="write agv-schedule/1 JSON here")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="FILE",
        help="also draw the timetable's space-time diagram (.png, .svg, .pdf)",
    )
    parser.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    parser.set_defaults(handler=_solve)


def solver_options(args: argparse.Namespace, names: tuple[str, ...]) -> dict[str, Any]:
    """The options the user actually gave, so a backend keeps its own defaults."""
    return {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}


def _solve(args: argparse.Namespace) -> int:
    instance = load_instance(args.instance)
    options = solver_options(args, ("formulation", "time_limit", "workers", "seed", "log"))
    if args.out is not None and not args.out.parent.exists():
        raise InputError("--out", str(args.out), "its folder does not exist")
    if args.plot is not None:
        from agv_rl.cli.plot import check_target

        check_target(args.plot, "--plot")
    options.update(dict(args.option))
    result = _run_solve(instance, args, options)
    if args.out is not None:
        write_json(args.out, result.to_dict())
    if args.plot is not None and result.schedule is not None:
        from agv_rl.plot import save

        save(result.schedule, args.plot)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print_summary(result, instance)
        if args.out is not None:
            print(f"timetable written to {args.out}")
    if args.plot is not None:
        # on stderr with --json, so that stdout stays one JSON document
        where = sys.stderr if args.json else sys.stdout
        if result.schedule is not None:
            print(f"diagram written to {args.plot}", file=where)
        else:
            print(f"no diagram written to {args.plot}: no timetable", file=where)
    return 0 if result.schedule is not None else 1


def _run_solve(instance: Any, args: argparse.Namespace, options: dict[str, Any]) -> Result:
    """A plain solve, or one warm-started by a proposer (CP-SAT: hint/fix; others: their own)."""
    from agv_rl.solvers import solve

    warm_flags = {"--mode": args.mode, "--fix-fraction": args.fix_fraction, "--samples": args.samples}
    sampled_rule = args.samples is not None and _is_sampled_rule(args.solver)
    if args.warm_start is None and (_is_policy_solver(args.solver) or sampled_rule):
        from agv_rl.cli.progress import share_bar
        from agv_rl.proposers import rollout_result

        seed, budget = options.get("seed", 0), options.get("time_limit")  # no limit unless given
        # a policy's rollout can take half a minute at 200 AGVs: a bar where someone is watching
        with share_bar(f"{args.solver} rollout", enabled=sys.stderr.isatty()) as progress:
            found = rollout_result(
                instance,
                args.solver,
                seed=seed,
                samples=args.samples or 1,
                time_budget=budget,
                progress=progress,
            )
        return found.checked()
    if args.warm_start is None:
        given = [flag for flag, value in warm_flags.items() if value is not None]
        if given:
            where = "with --warm-start" if given[0] != "--samples" else SAMPLED_SOLVERS
            raise InputError(given[0], warm_flags[given[0]], f"only applies {where}")
        if _is_policy_guarded_rule(args.solver):
            from agv_rl.cli.progress import share_bar

            # rule:NAME@autoguard (ppo's control) looks ahead as long as ppo does, @fullguard longer
            with share_bar(f"{args.solver} rollout", enabled=sys.stderr.isatty()) as progress:
                return solve(instance, solver=args.solver, progress=progress, **options)
        return solve(instance, solver=args.solver, **options)
    if args.solver != "cpsat":
        if args.mode is not None or args.fix_fraction is not None:
            raise InputError(
                "--mode",
                args.mode,
                f"applies to cpsat only; {args.solver} takes "
                "--warm-start alone (and its own --option fix_share=...)",
            )
        return solve(instance, solver=args.solver, warm_start=args.warm_start, **options)
    from agv_rl.proposers import proposal_budget, propose
    from agv_rl.warmstart import solve_warm

    time_limit = float(options.pop("time_limit", 10.0))
    proposal = propose(
        args.warm_start,
        instance,
        seed=options.get("seed", 0),
        samples=args.samples or 1,
        fallback=args.mode == "lns",
        time_budget=proposal_budget(time_limit),
    )
    return solve_warm(
        instance,
        proposal,
        mode=args.mode or "hint",
        fix_fraction=0.5 if args.fix_fraction is None else args.fix_fraction,
        time_limit=max(0.05, time_limit - proposal.seconds),
        **options,
    ).checked()


SAMPLED_SOLVERS = (
    "to --solver ppo (or ppo:BUNDLE, ppo-alone, ppo-race), to --solver rule:random and "
    "rule:weighted_shortest_sampled, or with --warm-start"
)


def _is_sampled_rule(solver: str) -> bool:
    """``rule:random`` or ``rule:weighted_shortest_sampled``, any guard suffix: its best of
    ``--samples`` draws."""
    from agv_rl.policies.rules import is_sampled_rule

    return is_sampled_rule(solver)


def _is_policy_guarded_rule(solver: str) -> bool:
    """``rule:NAME@selfguard``, ``@bestguard``, ``@autoguard`` or ``@fullguard``: a rule under a
    policy guard."""
    from agv_rl.policies.policy_guard import SUFFIXES

    return solver.startswith("rule:") and any(solver.endswith(suffix) for suffix in SUFFIXES)


def _is_policy_solver(solver: str) -> bool:
    """``ppo``, ``ppo-alone``, ``ppo-race`` (each also ``:BUNDLE``), with or without a guard
    suffix (``@raw``, ``@autoguard``, ...): the policy's rollout as the solver."""
    from agv_rl.proposers import ProposerSpec, bundle_source, split_suffix

    named = bundle_source(split_suffix(solver)[0]) is not None
    if named or bundle_source(solver.partition("@")[0]) is not None:  # or a suffix that is not one
        try:  # a suffix this policy does not take (ppo-race@learnedguard) is the solver's fault
            ProposerSpec.parse(solver)
        except InputError as error:
            raise InputError("solver", solver, error.problem) from None
    return named


def print_summary(result: Result, instance: Instance) -> None:
    print(f"{instance.name}: {result.status} with solver {result.solver} in {result.runtime:.2f} s")
    if result.objective is None:
        reason = result.info.get("reason")
        print("  no timetable found" + (f": {reason}" if reason else ""))
        return
    line = f"  objective {result.objective:.6g}"
    if result.bound is not None:
        line += f", bound {result.bound:.6g}, gap {100 * (result.gap or 0):.2f}%"
    print(line)
    print("  " + compare_with_cplex(instance, result.objective))
    warm = result.info.get("warm_start")
    if warm:
        print("  " + warm_start_text(warm))
    guard = result.info.get("guard")
    if guard is not None and "decisions" in result.info:  # a guarded rollout was the solver
        print(f"  guarded: {guard['overruled']} of {result.info['decisions']} choices overruled by the guard")
    if "cut_after" in result.info and "decisions" in result.info:
        print(f"  out of time after {result.info['cut_after']} decisions: the rest first come, first served")
    if result.schedule is not None:
        print(timetable_text(result.schedule))


def warm_start_text(warm: dict[str, Any]) -> str:
    """What the warm start contributed, from whichever backend's report (CP-SAT or annealers)."""
    source, mode = warm.get("source", "?"), warm.get("mode")
    if "unusable" in warm:
        return f"warm start {source} unusable ({warm['unusable']}); solved cold"
    own = "breaks the windows" if warm.get("objective") is None else f"objective {warm['objective']:.6g}"
    text = f"warm start {source}{f' ({mode})' if mode else ''}: its ordering {own}"
    if warm.get("propose_cut_after") is not None:
        text += f" (its own choices up to decision {warm['propose_cut_after']}, then FCFS: out of time)"
    if warm.get("first_objective") is not None:
        text += (
            f"; solver's first {warm['first_objective']:.6g} at {warm['first_s']:.2f} s, "
            f"best {warm['final_objective']:.6g} at {warm['final_s']:.2f} s"
        )
    return text


def compare_with_cplex(instance: Instance, objective: float) -> str:
    """The objective against the paper's CPLEX figure for exactly this problem (matched by
    content, so an edited copy of a paper instance is not judged by the paper's number)."""
    cplex = published_objective(instance)
    if cplex is None:
        return "no published CPLEX objective for this instance"
    if objective < cplex - 1e-9:
        return f"BETTER than the paper's published CPLEX objective {cplex:g} (by {cplex - objective:.6g})"
    if abs(objective - cplex) <= 1e-9:
        return f"equals the paper's published CPLEX objective {cplex:g}"
    return f"worse than the paper's published CPLEX objective {cplex:g}"


def timetable_text(schedule: Schedule) -> str:
    lines = ["  timetable (zone enter-leave):"]
    for agv in schedule.instance.agvs:
        visits = "  ".join(
            f"{zone} {schedule.enter[(agv.id, zone)]}-{schedule.leave[(agv.id, zone)]}" for zone in agv.route
        )
        lines.append(f"    AGV {agv.id!s:>3}: {visits}")
    return "\n".join(lines)


# ----- validate ----------------------------------------------------------------------------
def _register_validate(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "validate",
        help="check timetables against an instance",
        description="Check each agv-schedule/1 file against INSTANCE with agv-rl's own "
        "validator; one line per file on stdout. Exit status: 0 if every timetable is feasible, "
        "1 if one breaks a constraint, 2 if a file cannot be read or is not an agv-schedule/1 "
        "document for INSTANCE (reported on stderr).",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument(
        "schedules", metavar="SCHEDULE", nargs="+", type=Path, help="agv-schedule/1 JSON file(s)"
    )
    parser.set_defaults(handler=_validate)


def _validate(args: argparse.Namespace) -> int:
    instance = load_instance(args.instance)
    unreadable = infeasible = False
    for path in args.schedules:
        schedule = _read_schedule(path, instance)
        if isinstance(schedule, str):
            print(f"agv-rl validate: error: {path}: {schedule}", file=sys.stderr)
            unreadable = True
            continue
        problems = schedule.violations()
        if problems:
            infeasible = True
            listed = "; ".join(str(p) for p in problems)
            print(f"{path}: infeasible, {len(problems)} violations: {listed}")
        else:
            print(f"{path}: feasible, objective {schedule.objective:.6g}")
    # bad input outranks a verdict: a script must not read "some file is infeasible" from a typo
    return EXIT_BAD_INPUT if unreadable else int(infeasible)


def _read_schedule(path: Path, instance: Instance) -> Schedule | str:
    """The timetable in ``path``, or why it cannot be read as one for ``instance``."""
    try:
        return Schedule.from_json(path.read_text(encoding="utf-8"), instance)
    except OSError as error:
        return f"cannot be read: {error.strerror or error}"
    except UnicodeDecodeError:
        return "cannot be read: not UTF-8 text"
    except InputError as error:
        return f"not an agv-schedule/1 timetable for {instance.name}: {error}"


# ----- stats -------------------------------------------------------------------------------
def _register_stats(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "stats",
        help="model sizes of an instance",
        description="Count variables and constraints of a formulation. For --formulation paper "
        "the counts follow the paper's Table 2 (int, bin, eq, ineq).",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument(
        "--formulation",
        choices=FORMULATIONS,
        default="tight",
        help="the model to count: tight (default, the one solve uses) or paper (the paper's "
        "big-M model, next to its Table 2)",
    )
    parser.add_argument(
        "--qubo", action="store_true", help="add the paper QUBO's size (its Table 1; needs dimod)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(handler=_stats)


def _stats(args: argparse.Namespace) -> int:
    instance = load_instance(args.instance)
    if args.formulation == "paper":
        from agv_rl.formulations.paper import build_paper_model

        model = build_paper_model(instance)
        stats: dict[str, Any] = {**model.stats(), "families": model.family_counts()}
    else:
        from agv_rl.formulations.tight import tight_stats

        stats = tight_stats(instance)
    if args.qubo:  # always the paper model's QUBO, whichever formulation is counted above
        from agv_rl.cli.quantum import qubo_figures

        stats["qubo"] = qubo_figures(instance)
    table_2 = published(instance).get("ilp")
    if args.json:
        print(json.dumps(stats, indent=2))
        return 0
    print(f"{instance.name}, {args.formulation} formulation:")
    rows = [(key, value) for key, value in stats.items() if key not in ("families", "qubo")]
    rows += [(f"rows {family}", count) for family, count in stats.get("families", {}).items()]
    width = max(len(key) for key, _ in rows) + 2  # the longest name still leaves a gap
    for key, value in rows:
        print(f"  {key:<{width}}{value}")
    if table_2 and args.formulation == "paper":
        same = all(stats[key] == table_2[key] for key in table_2)
        print(f"  paper's Table 2: {table_2} ({'identical' if same else 'DIFFERENT'})")
    if "qubo" in stats:
        from agv_rl.cli.quantum import qubo_text

        print(qubo_text(stats["qubo"]))
    return 0
