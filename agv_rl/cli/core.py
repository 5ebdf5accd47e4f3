"""Core subcommands: ``instances``, ``solve``, ``validate`` and ``stats``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agv_rl.catalog import bundled_names, load_instance, reference
from agv_rl.errors import InputError
from agv_rl.result import Result
from agv_rl.schedule import Schedule

FORMULATIONS = ("tight", "paper")


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_instances(subparsers)
    _register_solve(subparsers)
    _register_validate(subparsers)
    _register_stats(subparsers)


# ----- parsing helpers shared by subcommands -----------------------------------------------
def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {text!r}")
    return value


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
                "cplex_objective": reference(name).get("cplex_objective"),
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
        help="cpsat (default), rule:NAME (a dispatching rule), ppo / ppo:BUNDLE (the policy's own "
        "rollout; guarded unless it ends in @raw; --samples K for the best of K), or another "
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
        help="wall-clock limit in seconds (default 10)",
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
        "--log", action="store_true", default=None, help="print the solver's search log to stderr"
    )
    parser.add_argument(
        "--warm-start",
        metavar="PROPOSER",
        default=None,
        help="warm-start the solver with an ordering: ppo (the shipped policy), ppo:BUNDLE, rule:NAME; "
        "suffix @guard or @raw to run it under the first-come guard or not (default: ppo guarded, "
        "rules raw)",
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
        help="policy rollouts: 1 = greedy (default), K = best of greedy and K-1 sampled",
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
    parser.add_argument("--plot", type=Path, metavar="FILE", help="draw the space-time diagram (.png/.svg)")
    parser.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    parser.set_defaults(handler=_solve)


def fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number between 0 and 1, got {text!r}") from None
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must lie between 0 and 1, got {text!r}")
    return value


def key_value(text: str) -> tuple[str, Any]:
    key, equals, raw = text.partition("=")
    if not equals or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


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
        print_summary(result, instance.name)
        if args.out is not None:
            print(f"timetable written to {args.out}")
    return 0 if result.schedule is not None else 1


def _run_solve(instance: Any, args: argparse.Namespace, options: dict[str, Any]) -> Result:
    """A plain solve, or one warm-started by a proposer (CP-SAT: hint/fix; others: their own)."""
    from agv_rl.solvers import solve

    warm_flags = {"--mode": args.mode, "--fix-fraction": args.fix_fraction, "--samples": args.samples}
    if args.warm_start is None and _is_policy_solver(args.solver):
        from agv_rl.proposers import rollout_result

        seed = options.get("seed", 0)
        return rollout_result(instance, args.solver, seed=seed, samples=args.samples or 1).checked()
    if args.warm_start is None:
        given = [flag for flag, value in warm_flags.items() if value is not None]
        if given:
            raise InputError(given[0], warm_flags[given[0]], "only applies with --warm-start")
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
    from agv_rl.proposers import propose
    from agv_rl.warmstart import solve_warm

    proposal = propose(args.warm_start, instance, seed=options.get("seed", 0), samples=args.samples or 1)
    time_limit = float(options.pop("time_limit", 10.0))
    return solve_warm(
        instance,
        proposal,
        mode=args.mode or "hint",
        fix_fraction=0.5 if args.fix_fraction is None else args.fix_fraction,
        time_limit=max(0.05, time_limit - proposal.seconds),
        **options,
    ).checked()


def _is_policy_solver(solver: str) -> bool:
    """``ppo``, ``ppo:BUNDLE``, with ``@raw`` or ``@guard``: the policy's rollout as the solver."""
    from agv_rl.policies.guard import split_guard_suffix

    source = split_guard_suffix(solver)[0]
    return source == "ppo" or source.startswith("ppo:")


def print_summary(result: Result, name: str) -> None:
    print(f"{name}: {result.status} with solver {result.solver} in {result.runtime:.2f} s")
    if result.objective is None:
        print("  no timetable found")
        return
    line = f"  objective {result.objective:.6g}"
    if result.bound is not None:
        line += f", bound {result.bound:.6g}, gap {100 * (result.gap or 0):.2f}%"
    print(line)
    print("  " + compare_with_cplex(name, result.objective))
    warm = result.info.get("warm_start")
    if warm:
        print("  " + warm_start_text(warm))
    if result.schedule is not None:
        print(timetable_text(result.schedule))


def warm_start_text(warm: dict[str, Any]) -> str:
    """What the warm start contributed, from whichever backend's report (CP-SAT or annealers)."""
    source, mode = warm.get("source", "?"), warm.get("mode")
    if "unusable" in warm:
        return f"warm start {source} unusable ({warm['unusable']}); solved cold"
    own = "breaks the windows" if warm.get("objective") is None else f"objective {warm['objective']:.6g}"
    text = f"warm start {source}{f' ({mode})' if mode else ''}: its ordering {own}"
    if warm.get("first_objective") is not None:
        text += (
            f"; solver's first {warm['first_objective']:.6g} at {warm['first_s']:.2f} s, "
            f"best {warm['final_objective']:.6g} at {warm['final_s']:.2f} s"
        )
    return text


def compare_with_cplex(name: str, objective: float) -> str:
    published = reference(name).get("cplex_objective")
    if published is None:
        return "no published CPLEX objective for this instance"
    if objective < published - 1e-9:
        return (
            f"BETTER than the paper's published CPLEX objective {published:g} "
            f"(by {published - objective:.6g})"
        )
    if abs(objective - published) <= 1e-9:
        return f"equals the paper's published CPLEX objective {published:g}"
    return f"worse than the paper's published CPLEX objective {published:g}"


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
        "validator; one line per file. Exit 0 only if every timetable is feasible.",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument("schedules", metavar="SCHEDULE", nargs="+", type=Path)
    parser.set_defaults(handler=_validate)


def _validate(args: argparse.Namespace) -> int:
    instance = load_instance(args.instance)
    all_feasible = True
    for path in args.schedules:
        try:
            schedule = Schedule.from_json(path.read_text(encoding="utf-8"), instance)
        except (OSError, UnicodeDecodeError) as error:
            print(f"{path}: unreadable: {error}")
            all_feasible = False
            continue
        except InputError as error:
            print(f"{path}: invalid: {error}")
            all_feasible = False
            continue
        problems = schedule.violations()
        if problems:
            all_feasible = False
            listed = "; ".join(str(p) for p in problems)
            print(f"{path}: infeasible, {len(problems)} violations: {listed}")
        else:
            print(f"{path}: feasible, objective {schedule.objective:.6g}")
    return 0 if all_feasible else 1


# ----- stats -------------------------------------------------------------------------------
def _register_stats(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "stats",
        help="model sizes of an instance",
        description="Count variables and constraints of a formulation. For --formulation paper "
        "the counts follow the paper's Table 2 (int, bin, eq, ineq).",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument("--formulation", choices=FORMULATIONS, default="paper")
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
    published = reference(instance.name).get("ilp")
    if args.json:
        print(json.dumps(stats, indent=2))
        return 0
    print(f"{instance.name}, {args.formulation} formulation:")
    for key, value in stats.items():
        if key not in ("families", "qubo"):
            print(f"  {key:<12}{value}")
    for family, count in stats.get("families", {}).items():
        print(f"  rows {family:<20}{count}")
    if published and args.formulation == "paper":
        same = all(stats[key] == published[key] for key in published)
        print(f"  paper's Table 2: {published} ({'identical' if same else 'DIFFERENT'})")
    if "qubo" in stats:
        from agv_rl.cli.quantum import qubo_text

        print(qubo_text(stats["qubo"]))
    return 0
