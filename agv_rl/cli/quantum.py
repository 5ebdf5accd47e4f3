"""Quantum-path subcommands: ``export`` (the paper model as CQM, LP or MPS), and the QUBO sizes
that ``stats --qubo`` reports.

dimod is imported only when a command runs, so ``agv-rl --help`` works without it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agv_rl.catalog import load_instance, published
from agv_rl.errors import InputError
from agv_rl.instance import Instance

FORMATS = ("cqm", "lp", "mps")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="write the paper model as a CQM, LP or MPS file",
        description="Write INSTANCE's paper formulation (big-M rows, Table 2 sizes) for other solvers: "
        "cqm (dimod's file, for D-Wave Leap), lp (CPLEX LP) or mps (free MPS), for CPLEX, Gurobi, "
        "HiGHS or SCIP. LP/MPS names use parentheses for brackets: enter[0,s1] -> _enter(0,s1).",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument(
        "--format", choices=FORMATS, default=None, help="file format (default: from the --out suffix)"
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE", help="where to write it")
    parser.set_defaults(handler=_export)


def export_format(path: Path, given: str | None) -> str:
    """The format asked for, or the one the file suffix names."""
    if given is not None:
        return given
    suffix = path.suffix.lstrip(".").lower()
    if suffix not in FORMATS:
        raise InputError(
            "--format", None, f"give --format {'|'.join(FORMATS)} (the suffix of {path} names none)"
        )
    return suffix


def _export(args: argparse.Namespace) -> int:
    from agv_rl.formulations.paper import build_paper_model
    from agv_rl.quantum.export import write_cqm, write_lp, write_mps

    instance = load_instance(args.instance)
    fmt = export_format(args.out, args.format)
    if not args.out.parent.exists():
        raise InputError("--out", str(args.out), "its folder does not exist")
    model = build_paper_model(instance)
    if fmt == "cqm":
        write_cqm(model, args.out)
    elif fmt == "lp":
        write_lp(model, args.out)
    else:
        write_mps(model, args.out, instance.name)
    sizes = model.stats()
    print(
        f"{instance.name}: paper formulation written to {args.out} ({fmt}): {sizes['int']} integer and "
        f"{sizes['bin']} binary variables, {sizes['eq']} equalities, {sizes['ineq']} inequalities"
    )
    return 0


# ----- stats --qubo ------------------------------------------------------------------------------
def qubo_figures(instance: Instance, penalty: float | None = None) -> dict[str, Any]:
    """The QUBO's sizes (``agv_rl.quantum.qubo.qubo_stats``) with the paper's Table 1 row."""
    from agv_rl.quantum.qubo import DEFAULT_PENALTY, paper_qubo, qubo_stats

    figures = qubo_stats(paper_qubo(instance, DEFAULT_PENALTY if penalty is None else penalty))
    figures["paper"] = published(instance).get("qubo")  # by content, not name
    return figures


def qubo_text(figures: dict[str, Any]) -> str:
    lines = [
        f"  QUBO (penalty {figures['penalty']:g}): {figures['variables']} variables "
        f"({figures['time_bits']} time, {figures['order_bits']} order, {figures['slack_bits']} slack bits), "
        f"{figures['couplings']} couplings, {figures['linear_terms']} linear terms"
    ]
    paper = figures.get("paper")
    if paper:
        lines.append(
            f"  paper's Table 1: {paper['variables']} variables, {paper['couplings']} couplings, "
            f"{paper['linear_fields']} linear fields"
        )
    return "\n".join(lines)
