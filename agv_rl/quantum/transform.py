"""Rewrites of a :class:`LinearModel` that the quantum backends need, and the way back.

A :class:`ModelView` is a rewritten model plus what it takes to map its samples back onto the
original variables: variables fixed to values (a warm start's zone orders) and integer variables
shifted to a lower bound of 0 (``dimod.cqm_to_bqm`` encodes integers as ``sum(c_k * bit_k)``
starting at 0). Nothing here imports dimod: these are plain sparse-row manipulations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from agv_rl.errors import OrdersInfeasible
from agv_rl.formulations.linear import Constraint, LinearModel


@dataclass(frozen=True)
class ModelView:
    """``model`` in rewritten coordinates: original value = value here + ``offsets`` (0 if absent);
    the variables in ``fixed`` are gone from ``model`` and take those original values."""

    model: LinearModel
    offsets: Mapping[str, int] = field(default_factory=dict)
    fixed: Mapping[str, int] = field(default_factory=dict)
    objective_offset: float = 0.0  # original objective = objective here + this

    @classmethod
    def of(cls, model: LinearModel) -> ModelView:
        return cls(model)

    def original(self, values: Mapping[str, float]) -> dict[str, float]:
        """A sample of ``model`` as values of the original model's variables."""
        restored = {name: value + self.offsets.get(name, 0) for name, value in values.items()}
        restored.update(self.fixed)
        return restored

    def rewritten(self, values: Mapping[str, float]) -> dict[str, float]:
        """Original values (all variables) in this view's coordinates (its variables only)."""
        return {name: values[name] - self.offsets.get(name, 0) for name in self.model.variables}

    def fixed_at(self, values: Mapping[str, int], switch_off_big_m: int | None = None) -> ModelView:
        """Remove the variables in ``values`` by substituting them into every row.

        A row left without variables is checked and dropped; if it fails, the values admit no
        solution and :class:`OrdersInfeasible` says which row. Call this before :meth:`shifted`
        (``values`` are in original coordinates).

        ``switch_off_big_m``: the model's M. A ``>=`` row in which a variable fixed to 1 carries
        the coefficient +M is a big-M row switched off by that order (``t' + M*y >= t`` with
        ``y = 1``): it is dropped instead of kept as ``t' - t >= -M``, which is M's artefact,
        not the problem's, and cuts valid timetables when M is small (paper-21agv's M = 50
        cuts the FCFS timetable).
        """
        if self.offsets:
            raise ValueError("fix variables before shifting them")
        _check_values_in_bounds(self.model, values)
        reduced = LinearModel()
        for name, variable in self.model.variables.items():
            if name not in values:
                reduced.add_variable(name, variable.kind, variable.lower, variable.upper)
        for constraint in self.model.constraints:
            if switch_off_big_m is not None and _switched_off(constraint, values, switch_off_big_m):
                continue
            terms = {var: coef for var, coef in constraint.terms if var not in values}
            rhs = constraint.rhs - sum(coef * values[var] for var, coef in constraint.terms if var in values)
            if terms:
                reduced.add_constraint(constraint.name, constraint.family, terms, constraint.sense, rhs)
            elif not _holds(0, constraint.sense, rhs):
                raise OrdersInfeasible(f"the fixed values break constraint {constraint.name}")
        objective_offset = self.objective_offset
        for name, coef in self.model.objective.items():
            if name in values:
                objective_offset += coef * values[name]
            else:
                reduced.objective[name] = coef
        return ModelView(reduced, {}, {**self.fixed, **values}, objective_offset)

    def shifted(self) -> ModelView:
        """Every integer variable moved to lower bound 0: ``t = lower + t'`` in every row."""
        offsets = {name: v.lower for name, v in self.model.variables.items() if v.lower != 0}
        shifted = LinearModel()
        for name, variable in self.model.variables.items():
            low = offsets.get(name, 0)
            shifted.add_variable(name, variable.kind, variable.lower - low, variable.upper - low)
        for constraint in self.model.constraints:
            rhs = constraint.rhs - sum(coef * offsets.get(var, 0) for var, coef in constraint.terms)
            shifted.add_constraint(
                constraint.name, constraint.family, dict(constraint.terms), constraint.sense, rhs
            )
        shifted.objective.update(self.model.objective)
        objective_offset = self.objective_offset + sum(
            coef * offsets.get(name, 0) for name, coef in self.model.objective.items()
        )
        merged = {**self.offsets}
        for name, low in offsets.items():
            merged[name] = merged.get(name, 0) + low
        return ModelView(shifted, merged, self.fixed, objective_offset)

    def small_integers_as_binary(self) -> ModelView:
        """Integers with domain {0, 1} declared binary (after :meth:`shifted`).

        ``dimod.generators.binary_encoding`` refuses upper bounds below 2, so a window of
        length 1 (``paper-tiny``) would stop ``cqm_to_bqm``; as a bit such a time is exact.
        """
        converted = LinearModel()
        for name, variable in self.model.variables.items():
            small = variable.kind == "int" and variable.lower == 0 and variable.upper == 1
            converted.add_variable(name, "bin" if small else variable.kind, variable.lower, variable.upper)
        converted.constraints.extend(self.model.constraints)
        converted.objective.update(self.model.objective)
        return ModelView(converted, self.offsets, self.fixed, self.objective_offset)

    def rows_that_never_hold(self) -> list[str]:
        """The rows no values within the variable bounds satisfy (the model is infeasible)."""
        return [c.name for c in self.model.constraints if _never_holds(self.model, c)]

    def without_redundant_rows(self) -> ModelView:
        """Drop the rows that every value within the variable bounds satisfies.

        Fixing orders turns many big-M rows into such rows (``t' - t >= -M``); dropping them
        here, not inside ``cqm_to_bqm``, keeps the BQM free of their slack bits and its
        conversion free of dimod's warnings about them.
        """
        kept = LinearModel()
        for name, variable in self.model.variables.items():
            kept.add_variable(name, variable.kind, variable.lower, variable.upper)
        for constraint in self.model.constraints:
            if not _always_holds(self.model, constraint):
                kept.add_constraint(
                    constraint.name,
                    constraint.family,
                    dict(constraint.terms),
                    constraint.sense,
                    constraint.rhs,
                )
        kept.objective.update(self.model.objective)
        return ModelView(kept, self.offsets, self.fixed, self.objective_offset)


def _switched_off(constraint: Constraint, values: Mapping[str, int], big_m: int) -> bool:
    return constraint.sense == ">=" and any(
        coef == big_m and values.get(name) == 1 for name, coef in constraint.terms
    )


def _holds(lhs: float, sense: str, rhs: float) -> bool:
    if sense == "==":
        return lhs == rhs
    return lhs >= rhs if sense == ">=" else lhs <= rhs


def _row_range(model: LinearModel, constraint: Constraint) -> tuple[int, int]:
    low = high = 0
    for name, coef in constraint.terms:
        variable = model.variables[name]
        ends = (coef * variable.lower, coef * variable.upper)
        low += min(ends)
        high += max(ends)
    return low, high


def _always_holds(model: LinearModel, constraint: Constraint) -> bool:
    low, high = _row_range(model, constraint)
    if constraint.sense == ">=":
        return low >= constraint.rhs
    if constraint.sense == "<=":
        return high <= constraint.rhs
    return low == high == constraint.rhs


def _never_holds(model: LinearModel, constraint: Constraint) -> bool:
    low, high = _row_range(model, constraint)
    if constraint.sense == ">=":
        return high < constraint.rhs
    if constraint.sense == "<=":
        return low > constraint.rhs
    return not low <= constraint.rhs <= high


def _check_values_in_bounds(model: LinearModel, values: Mapping[str, int]) -> None:
    for name, value in values.items():
        variable = model.variables.get(name)
        if variable is None:
            raise ValueError(f"cannot fix {name}: no such variable in the model")
        if not variable.lower <= value <= variable.upper:
            raise OrdersInfeasible(
                f"{name} = {value} lies outside its bounds [{variable.lower}, {variable.upper}]"
            )
