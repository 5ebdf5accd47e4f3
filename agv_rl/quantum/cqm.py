"""The paper formulation as a ``dimod.ConstrainedQuadraticModel``.

One translation, from the solver-neutral :class:`LinearModel` (so the CQM, the CP-SAT model and
the LP/MPS files cannot disagree): variables keep their readable labels (``enter[3,s2]``,
``before[3,5,s2]``), constraints are labelled with the LinearModel's row names
(``exclusive[3,5,s2]``), integer times keep their windows as bounds and order variables are
binary. Its counts therefore equal the paper's Table 2 (``reference.json``'s ``ilp`` rows).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from agv_rl.formulations.linear import LinearModel
from agv_rl.instance import Instance
from agv_rl.quantum import require_dimod

if TYPE_CHECKING:
    import dimod


def build_cqm(model: LinearModel, objective_offset: float = 0.0) -> dimod.ConstrainedQuadraticModel:
    """The CQM of ``model``: same variables, bounds, rows (labelled by name) and objective."""
    dimod = require_dimod()
    cqm = dimod.ConstrainedQuadraticModel()
    for variable in model.variables.values():
        if variable.kind == "bin":
            cqm.add_variable("BINARY", variable.name)
        else:
            cqm.add_variable("INTEGER", variable.name, lower_bound=variable.lower, upper_bound=variable.upper)
    objective = [(name, coef) for name, coef in model.objective.items()]
    cqm.set_objective([*objective, (objective_offset,)])
    for constraint in model.constraints:
        cqm.add_constraint_from_iterable(
            constraint.terms, constraint.sense, rhs=constraint.rhs, label=constraint.name
        )
    return cqm


def paper_cqm(instance: Instance) -> dimod.ConstrainedQuadraticModel:
    """The paper formulation of ``instance`` as a CQM (big-M rows, M = ``instance.big_m``)."""
    from agv_rl.formulations.paper import build_paper_model

    return build_cqm(build_paper_model(instance))


def cqm_stats(cqm: dimod.ConstrainedQuadraticModel) -> dict[str, int]:
    """Counts in the paper's Table 2 convention: int / bin variables, eq / ineq rows."""
    dimod = require_dimod()
    vartypes = [cqm.vartype(v) for v in cqm.variables]
    equalities = sum(1 for c in cqm.constraints.values() if c.sense.value == "==")
    return {
        "int": vartypes.count(dimod.INTEGER),
        "bin": vartypes.count(dimod.BINARY),
        "eq": equalities,
        "ineq": len(cqm.constraints) - equalities,
    }
