"""A solver-neutral sparse linear model: labelled variables and constraints.

The paper formulation is built into this form once; the CP-SAT backend, the CQM builder and
the LP/MPS writers all translate from it, so they cannot disagree about the model.
Each constraint keeps only its nonzero terms (never a dense row).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Sense = Literal["<=", ">=", "=="]
Kind = Literal["int", "bin"]


@dataclass(frozen=True)
class Variable:
    name: str
    kind: Kind
    lower: int
    upper: int


@dataclass(frozen=True)
class Constraint:
    """``sum(coef * var for var, coef in terms) <sense> rhs``; ``family`` names its kind."""

    name: str
    family: str
    terms: tuple[tuple[str, int], ...]
    sense: Sense
    rhs: int


@dataclass
class LinearModel:
    """Variables by name, constraints in build order, and a linear objective to minimise."""

    variables: dict[str, Variable] = field(default_factory=dict)
    constraints: list[Constraint] = field(default_factory=list)
    objective: dict[str, float] = field(default_factory=dict)

    def add_variable(self, name: str, kind: Kind, lower: int, upper: int) -> str:
        if name in self.variables:
            raise ValueError(f"variable {name} defined twice")
        self.variables[name] = Variable(name, kind, lower, upper)
        return name

    def add_constraint(self, name: str, family: str, terms: dict[str, int], sense: Sense, rhs: int) -> None:
        missing = [var for var in terms if var not in self.variables]
        if missing:
            raise ValueError(f"constraint {name} uses undefined variables {missing}")
        nonzero = tuple((var, coef) for var, coef in terms.items() if coef)
        self.constraints.append(Constraint(name, family, nonzero, sense, rhs))

    def stats(self) -> dict[str, int]:
        """Counts in the paper's Table 2 convention: variables by kind, rows by sense."""
        kinds = [variable.kind for variable in self.variables.values()]
        equalities = sum(1 for c in self.constraints if c.sense == "==")
        return {
            "int": kinds.count("int"),
            "bin": kinds.count("bin"),
            "eq": equalities,
            "ineq": len(self.constraints) - equalities,
        }

    def violated(self, values: dict[str, int]) -> list[Constraint]:
        """The rows (and variable bounds, as pseudo-rows) that ``values`` break."""
        broken = [
            Constraint(f"bounds[{v.name}]", "bounds", ((v.name, 1),), "==", values[v.name])
            for v in self.variables.values()
            if not v.lower <= values[v.name] <= v.upper
        ]
        for row in self.constraints:
            total = sum(coef * values[name] for name, coef in row.terms)
            holds = {"<=": total <= row.rhs, ">=": total >= row.rhs, "==": total == row.rhs}
            if not holds[row.sense]:
                broken.append(row)
        return broken

    def family_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for constraint in self.constraints:
            counts[constraint.family] = counts.get(constraint.family, 0) + 1
        return counts
