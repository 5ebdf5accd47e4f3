"""The paper model as files for other solvers: a CQM for Leap, LP and MPS for CPLEX or Gurobi.

* CQM: dimod's own serialisation (``cqm.to_file``), readable labels kept.
* LP: dimod's LP writer (``dimod.lp.dump``, coefficients written with ``repr``, so the
  fractional objective weights ``weight / d_max`` survive exactly).
* MPS: dimod has no MPS writer and OR-Tools' exporter rounds coefficients to six digits
  (1/3 -> 0.333333), so a small free-format MPS writer works from the LinearModel directly.

LP and MPS names may not contain brackets (the LP format uses ``[`` for quadratic terms), and
CPLEX reserves names starting with ``e`` or a digit, so both files use the same LP-safe names:
``enter[0,s1]`` becomes ``_enter(0,s1)``, ``before[0,1,s1]`` becomes ``before(0,1,s1)``.
"""

from __future__ import annotations

import io
import shutil
import string
from collections.abc import Iterable
from pathlib import Path
from typing import IO

from agv_rl.formulations.linear import LinearModel
from agv_rl.quantum import require_dimod
from agv_rl.quantum.cqm import build_cqm

FORMATS = ("cqm", "lp", "mps")
# the characters dimod's LP writer accepts (a subset of CPLEX's), and those no name may start with
_VALID = set(string.ascii_letters + string.digits + "!\"#$%&(),.;?@_{}~'")
_INVALID_FIRST = set("eE." + string.digits)
OBJECTIVE_ROW = "obj"


def lp_name(name: str) -> str:
    """``name`` in characters every LP/MPS reader accepts (brackets become parentheses)."""
    text = name.replace("[", "(").replace("]", ")")
    text = "".join(c if c in _VALID else "_" for c in text) or "_"
    return "_" + text if text[0] in _INVALID_FIRST else text


def lp_names(names: Iterable[str]) -> dict[str, str]:
    """LP-safe names, made unique (``~2``, ``~3``, ... on the rare collision)."""
    mapping: dict[str, str] = {}
    used: set[str] = {OBJECTIVE_ROW}
    for name in names:
        candidate = base = lp_name(name)
        suffix = 2
        while candidate in used:
            candidate = f"{base}~{suffix}"
            suffix += 1
        used.add(candidate)
        mapping[name] = candidate
    return mapping


def write_cqm(model: LinearModel, path: Path) -> None:
    """dimod's CQM file (load it with ``dimod.ConstrainedQuadraticModel.from_file``)."""
    cqm = build_cqm(model)
    with cqm.to_file() as source, _atomic(path, binary=True) as target:
        shutil.copyfileobj(source, target)


def write_lp(model: LinearModel, path: Path) -> None:
    """A CPLEX-format LP file, through dimod's LP writer."""
    dimod = require_dimod()
    cqm = build_cqm(model)
    cqm.relabel_variables(lp_names(model.variables))
    cqm.relabel_constraints(lp_names(c.name for c in model.constraints))
    with _atomic(path) as target:
        dimod.lp.dump(cqm, target)


def mps_text(model: LinearModel, name: str = "agv") -> str:
    """A free-format MPS model: integers between INTORG/INTEND markers with LO/UP bounds,
    binaries as BV; coefficients with ``repr`` (exact round trip of Python floats)."""
    variables = lp_names(model.variables)
    rows = lp_names(c.name for c in model.constraints)
    columns: dict[str, list[tuple[str, float]]] = {v: [] for v in model.variables}
    for variable, coef in model.objective.items():
        columns[variable].append((OBJECTIVE_ROW, coef))
    for constraint in model.constraints:
        for variable, coef in constraint.terms:
            columns[variable].append((rows[constraint.name], coef))
    out = io.StringIO()
    out.write(f"NAME {lp_name(name)}\nROWS\n N  {OBJECTIVE_ROW}\n")
    sense = {"==": "E", ">=": "G", "<=": "L"}
    for constraint in model.constraints:
        out.write(f" {sense[constraint.sense]}  {rows[constraint.name]}\n")
    out.write("COLUMNS\n    MARKER 'MARKER' 'INTORG'\n")
    for variable, entries in columns.items():
        # a column without entries must still be declared: give it a zero objective entry
        for row, coef in entries or [(OBJECTIVE_ROW, 0)]:
            out.write(f"    {variables[variable]} {row} {_number(coef)}\n")
    out.write("    MARKER 'MARKER' 'INTEND'\nRHS\n")
    for constraint in model.constraints:
        if constraint.rhs:
            out.write(f"    RHS {rows[constraint.name]} {_number(constraint.rhs)}\n")
    out.write("BOUNDS\n")
    for variable in model.variables.values():
        label = variables[variable.name]
        if variable.kind == "bin":
            out.write(f" BV BND {label}\n")
        else:
            out.write(f" LO BND {label} {variable.lower}\n UP BND {label} {variable.upper}\n")
    out.write("ENDATA\n")
    return out.getvalue()


def write_mps(model: LinearModel, path: Path, name: str = "agv") -> None:
    with _atomic(path) as target:
        target.write(mps_text(model, name))


def _number(value: float) -> str:
    return repr(int(value)) if float(value).is_integer() else repr(float(value))


class _atomic:
    """Write to ``path.tmp`` and rename on success: no half-written file after a failure."""

    def __init__(self, path: Path, binary: bool = False) -> None:
        self.path = path
        self.temporary = path.with_name(path.name + ".tmp")
        self.binary = binary

    def __enter__(self) -> IO:
        self.file = open(
            self.temporary, "wb" if self.binary else "w", encoding=None if self.binary else "utf-8"
        )
        return self.file

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        self.file.close()
        if kind is None:
            self.temporary.replace(self.path)
        else:
            self.temporary.unlink(missing_ok=True)
