"""``dimod-exact``: dimod's ExactCQMSolver, which enumerates every assignment of the CQM.

Exhaustive, hence exact, but the number of assignments is the product of all domain sizes:
``paper-tiny`` has 1024; ``paper-2agv`` already has 11^12 * 2^4. So the count is computed first
and a model past ``max_assignments`` is refused with a one-line message. Every assignment within
the windows is judged by our validator (not by the CQM's big-M rows), so the best valid one is
the instance's optimum, whatever M is.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

from agv_rl.errors import InputError
from agv_rl.formulations.linear import LinearModel
from agv_rl.formulations.paper import build_paper_model
from agv_rl.instance import Instance
from agv_rl.quantum import require_dimod
from agv_rl.quantum.cqm import build_cqm, cqm_stats
from agv_rl.quantum.decode import decode_cqm_sampleset, summarise
from agv_rl.quantum.transform import ModelView
from agv_rl.quantum.warm import WarmSource, prepare_warm_start
from agv_rl.result import Result

# dimod enumerates fast (about 1e6 assignments a second); our validator sees each distinct
# timetable once (about 1e4 a second), which is what bounds a sensible enumeration
DEFAULT_MAX_ASSIGNMENTS = 1_000_000


def assignment_count(model: LinearModel) -> int:
    """The number of assignments ExactCQMSolver would enumerate: the product of domain sizes."""
    return math.prod(v.upper - v.lower + 1 for v in model.variables.values())


def solve_dimod_exact(
    instance: Instance,
    *,
    max_assignments: int = DEFAULT_MAX_ASSIGNMENTS,
    warm_start: WarmSource | None = None,
    fix_share: float = 1.0,
    seed: int | None = None,
) -> Result:
    """Enumerate the paper CQM (optionally with a warm start's orders fixed) and return the best
    timetable our validator accepts: status optimal (cold) or feasible (orders fixed)."""
    dimod = require_dimod()
    start = time.perf_counter()
    view = ModelView.of(build_paper_model(instance))
    info: dict[str, Any] = {"formulation": "paper"}
    if warm_start is not None:
        warm = prepare_warm_start(instance, warm_start, fix_share, seed)
        view = view.fixed_at(warm.fixed, switch_off_big_m=instance.big_m)
        info["warm_start"] = warm.describe()
    count = assignment_count(view.model)
    if count > max_assignments:
        raise InputError(
            "instance",
            instance.name,
            f"dimod's exact solver would enumerate {count:.3g} assignments, more than "
            f"max_assignments={max_assignments}; use qubo-sa or qubo-tabu, or fix the orders "
            "with a warm start",
        )
    cqm = build_cqm(view.model, view.objective_offset)
    sampleset = dimod.ExactCQMSolver().sample_cqm(cqm)
    decoded = decode_cqm_sampleset(instance, sampleset, view)
    exhaustive = not view.fixed  # with orders fixed, only those orders were enumerated
    info.update(assignments=count, cqm=cqm_stats(cqm))
    result = summarise(
        "dimod-exact",
        decoded,
        time.perf_counter() - start,
        info,
        status_if_found="optimal" if exhaustive else "feasible",
        status_if_none="infeasible" if exhaustive else "unknown",
    )
    # an exhaustive enumeration proves its best objective: bound = objective, gap 0
    return replace(result, bound=result.objective) if result.status == "optimal" else result
