"""``qubo-sa`` and ``qubo-tabu``: dwave-samplers on the paper's QUBO, samples validated by us.

Cold, the samplers start from random states and see a landscape dominated by penalty walls: few
samples are feasible (the paper's QPU runs found none). Warm, a warm start's orders are fixed
(``fix_share`` of the AGV pairs; all by default, which leaves the timing part) and every read
starts from the warm timetable. Simulated annealing's default beta range begins hot enough to
melt any start, so a warm run anneals only at low temperature (:func:`warm_beta_range`); tabu
search keeps the best state it has seen, so its start survives anyway. ``polish`` ends every
read with steepest descent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from agv_rl.instance import Instance
from agv_rl.quantum import require_dimod, require_samplers
from agv_rl.quantum.decode import summarise
from agv_rl.quantum.qubo import (
    DEFAULT_PENALTY,
    Qubo,
    decode_bqm_sampleset,
    paper_qubo,
    qubo_stats,
    warm_state,
)
from agv_rl.quantum.warm import WarmSource, WarmStart, prepare_warm_start
from agv_rl.result import Result

DEFAULT_READS = 32
DEFAULT_SWEEPS = 1000
# seconds over all reads; the same 10 s as CP-SAT's default (and `agv-rl solve`'s): with 4 s,
# cold tabu on paper-2agv found no valid timetable in most seeds, and the user had asked for 10
DEFAULT_TABU_TIME_LIMIT = 10.0


def warm_beta_range(qubo: Qubo, num_sweeps: int = DEFAULT_SWEEPS) -> tuple[float, float]:
    """A low-temperature beta range that keeps a warm start, from the QUBO's energy scales.

    From a feasible state every single flip breaks some row (each bit sits in one), which costs
    at least about ``penalty``: a feasible state is a strict local minimum, and annealing can
    only leave it over a penalty wall. The range starts cold enough that over the whole anneal
    (``variables * num_sweeps`` flip attempts) fewer than 0.01 such flips are expected to be
    accepted, and ends where worsening the objective by its smallest step (the least
    ``weight / d_max``) is accepted with probability 0.01. dwave-samplers' default range starts
    hot enough to cross any wall, which melts the warm timetable.
    """
    attempts = max(1, qubo.bqm.num_variables) * max(1, num_sweeps)
    steps = [abs(c) for c in qubo.view.model.objective.values() if c] or [1.0]
    start = math.log(100 * attempts) / qubo.penalty
    return (start, max(start, math.log(100) / min(steps)))


def _prepare(
    instance: Instance,
    penalty: float,
    warm_start: WarmSource | None,
    fix_share: float,
    seed: int | None,
) -> tuple[Qubo, WarmStart | None, np.ndarray | None]:
    warm = prepare_warm_start(instance, warm_start, fix_share, seed) if warm_start is not None else None
    qubo = paper_qubo(instance, penalty, fixed=warm.fixed if warm is not None else None)
    start = warm_state(qubo, warm.values) if warm is not None else None
    return qubo, warm, start


def _tiled(state: np.ndarray | None, reads: int) -> dict[str, Any]:
    """``initial_states`` keyword arguments: the warm state once per read, or nothing (random)."""
    if state is None:
        return {}
    return {"initial_states": np.tile(state, (reads, 1)), "initial_states_generator": "tile"}


def steepest_descent(qubo: Qubo, sampleset: Any) -> Any:
    samplers = require_samplers()
    return samplers.SteepestDescentSolver().sample(qubo.bqm, initial_states=sampleset)


def _info(
    qubo: Qubo, warm: WarmStart | None, sampling_s: float, parameters: dict[str, Any]
) -> dict[str, Any]:
    info: dict[str, Any] = {
        "formulation": "paper",
        "qubo": qubo_stats(qubo),
        "sampling_s": round(sampling_s, 4),
        "parameters": parameters,
        "warm_start": warm.describe() if warm is not None else None,
    }
    return info


def _timed_batches(sample_batch: Any, time_limit: float | None, seed: int | None) -> tuple[Any, int]:
    """Run ``sample_batch(seed)`` once, or repeatedly (seed + k) until ``time_limit`` seconds."""
    dimod = require_dimod()
    start = time.perf_counter()
    batches = [sample_batch(seed)]
    while time_limit is not None and time.perf_counter() - start < time_limit:
        batches.append(sample_batch(None if seed is None else seed + len(batches)))
    return dimod.concatenate(batches), len(batches)


def solve_qubo_sa(
    instance: Instance,
    *,
    penalty: float = DEFAULT_PENALTY,
    num_reads: int = DEFAULT_READS,
    num_sweeps: int = DEFAULT_SWEEPS,
    beta_range: Sequence[float] | None = None,
    seed: int | None = None,
    time_limit: float | None = None,
    warm_start: WarmSource | None = None,
    fix_share: float = 1.0,
    polish: bool = False,
) -> Result:
    """Simulated annealing (dwave-samplers) on the paper's QUBO.

    ``time_limit``: keep running batches of ``num_reads`` until that many seconds have passed
    (default: one batch). ``beta_range``: default dwave-samplers' own when cold and
    :func:`warm_beta_range` when warm.
    """
    samplers = require_samplers()
    started = time.perf_counter()
    qubo, warm, state = _prepare(instance, penalty, warm_start, fix_share, seed)
    if beta_range is None and state is not None:
        beta_range = warm_beta_range(qubo, num_sweeps)
    sampler = samplers.SimulatedAnnealingSampler()

    def batch(batch_seed: int | None) -> Any:
        return sampler.sample(
            qubo.bqm,
            num_reads=num_reads,
            num_sweeps=num_sweeps,
            beta_range=None if beta_range is None else tuple(beta_range),
            seed=batch_seed,
            **_tiled(state, num_reads),
        )

    sampling_start = time.perf_counter()
    sampleset, batches = _timed_batches(batch, time_limit, seed)
    if polish:
        sampleset = steepest_descent(qubo, sampleset)
    sampling_s = time.perf_counter() - sampling_start
    parameters = {
        "num_reads": num_reads * batches,
        "num_sweeps": num_sweeps,
        "beta_range": None if beta_range is None else [float(b) for b in beta_range],
        "seed": seed,
        "polish": polish,
    }
    decoded = decode_bqm_sampleset(qubo, sampleset)
    info = _info(qubo, warm, sampling_s, parameters)
    if not any(sample.valid for sample in decoded):
        reads = f"{num_reads * batches} annealing reads of {num_sweeps} sweeps ({sampling_s:.1f} s)"
        info["reason"] = _nothing_valid(reads, warm)
    return summarise("qubo-sa", decoded, time.perf_counter() - started, info)


def solve_qubo_tabu(
    instance: Instance,
    *,
    penalty: float = DEFAULT_PENALTY,
    num_reads: int = 8,
    time_limit: float = DEFAULT_TABU_TIME_LIMIT,
    seed: int | None = None,
    warm_start: WarmSource | None = None,
    fix_share: float = 1.0,
    polish: bool = False,
) -> Result:
    """Tabu search (dwave-samplers) on the paper's QUBO; ``time_limit`` seconds are shared
    evenly by the ``num_reads`` reads (tabu's ``timeout`` is per read, in milliseconds)."""
    samplers = require_samplers()
    started = time.perf_counter()
    qubo, warm, state = _prepare(instance, penalty, warm_start, fix_share, seed)
    timeout_ms = max(1, int(1000 * time_limit / num_reads))
    sampling_start = time.perf_counter()
    sampleset = samplers.TabuSampler().sample(
        qubo.bqm, num_reads=num_reads, timeout=timeout_ms, seed=seed, **_tiled(state, num_reads)
    )
    if polish:
        sampleset = steepest_descent(qubo, sampleset)
    sampling_s = time.perf_counter() - sampling_start
    parameters = {"num_reads": num_reads, "timeout_ms_per_read": timeout_ms, "seed": seed, "polish": polish}
    decoded = decode_bqm_sampleset(qubo, sampleset)
    info = _info(qubo, warm, sampling_s, parameters)
    if not any(sample.valid for sample in decoded):
        info["reason"] = _nothing_valid(
            f"{num_reads} tabu reads of {timeout_ms / 1000:g} s each ({sampling_s:.1f} s)", warm
        )
    return summarise("qubo-tabu", decoded, time.perf_counter() - started, info)


def _nothing_valid(searched: str, warm: WarmStart | None) -> str:
    """Why a sampler stopped without a timetable, and what to try, for the user's summary."""
    hint = "a longer --time-limit, more --option num_reads=N" + (
        "" if warm is not None else " or a --warm-start (e.g. rule:fcfs)"
    )
    return (
        f"{searched} ended with no sample that keeps every constraint (the QUBO's penalty walls "
        f"trap cold starts); try {hint}"
    )
