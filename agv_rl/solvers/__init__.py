"""One entry point for every solver: ``solve(instance, solver="cpsat", ...) -> Result``.

Solvers are named by string aliases (as in stable-baselines3), resolved lazily so that an
optional backend is only imported when it is asked for. ``rule:NAME`` runs a dispatching rule.
Whatever the backend, the returned timetable has passed our own validator.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.result import Result

# alias -> "module:function"; each function takes (instance, **options) and returns a Result
SOLVERS: dict[str, str] = {
    "cpsat": "agv_rl.solvers.cpsat:solve_cpsat",
    "dwave-cqm": "agv_rl.quantum.leap:solve_dwave_cqm",
    "dimod-exact": "agv_rl.quantum.exact:solve_dimod_exact",
    "qubo-sa": "agv_rl.quantum.annealing:solve_qubo_sa",
    "qubo-tabu": "agv_rl.quantum.annealing:solve_qubo_tabu",
}
PREFIXED: dict[str, str] = {
    "rule": "agv_rl.policies.rules:solve_with_rule",
}


def solver_names() -> list[str]:
    return sorted(SOLVERS) + [f"{prefix}:NAME" for prefix in PREFIXED]


def resolve_solver(solver: str) -> tuple[Callable[..., Result], dict[str, Any]]:
    prefix, _, argument = solver.partition(":")
    if solver in SOLVERS:
        target, extra = SOLVERS[solver], {}
    elif argument and prefix in PREFIXED:
        target, extra = PREFIXED[prefix], {"name": argument}
    else:
        raise InputError("solver", solver, f"unknown solver; choose from {', '.join(solver_names())}")
    module_name, _, function_name = target.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, function_name), extra


def solve(instance: Instance | str | Path, solver: str = "cpsat", **options: Any) -> Result:
    """Solve ``instance`` (an Instance, bundled name or path) with the named solver."""
    data = load_instance(instance)
    function, extra = resolve_solver(solver)
    _check_options(solver, function, options)
    return function(data, **extra, **options).checked()


def supported_options(solver: str, options: dict[str, Any]) -> dict[str, Any]:
    """The subset of ``options`` that the named solver takes (for running many solvers alike)."""
    function, _ = resolve_solver(solver)
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return dict(options)
    return {key: value for key, value in options.items() if key in parameters}


def _check_options(solver: str, function: Callable[..., Result], options: dict[str, Any]) -> None:
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return
    for option in options:
        if option not in parameters:
            raise InputError(option, options[option], f"is not an option of solver {solver}")
