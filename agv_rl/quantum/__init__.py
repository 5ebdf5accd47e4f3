"""The paper's hybrid path: the formulation as a D-Wave CQM, its QUBO, and the samplers.

Nothing here is imported by ``import agv_rl``: dimod and the D-Wave packages are optional
(``pip install 'agv-rl[quantum]'``) and are loaded inside the functions that need them, so a
missing package becomes one line (:class:`~agv_rl.errors.MissingDependency`), not a traceback.

Modules, one job each:

- ``transform``: LinearModel -> LinearModel rewrites (fix variables, shift times to lower bound 0);
- ``cqm``: LinearModel -> ``dimod.ConstrainedQuadraticModel`` (the one translation);
- ``export``: CQM / LP / MPS files;
- ``decode``: samples -> timetables, judged by our validator, summarised into a Result;
- ``warm``: zone orders from any source -> fixed order variables and a warm timetable;
- ``qubo``: CQM -> BQM with penalties and log-encoded slacks, and its initial states;
- ``exact``, ``annealing``, ``leap``: the solver backends registered in ``agv_rl.solvers``.
"""

from __future__ import annotations

from types import ModuleType

from agv_rl.errors import MissingDependency


def require_dimod() -> ModuleType:
    """The ``dimod`` module, or a one-line error naming the extra to install."""
    try:
        import dimod
    except ImportError:
        raise MissingDependency("dimod", "quantum") from None
    return dimod


def require_samplers() -> ModuleType:
    """The ``dwave.samplers`` module (simulated annealing, tabu, steepest descent)."""
    try:
        import dwave.samplers
    except ImportError:
        raise MissingDependency("dwave-samplers", "quantum") from None
    return dwave.samplers
