"""Regenerate ``paper-2agv.cqm-sampleset.json``: a real dimod SampleSet made offline.

Leap's hybrid CQM solver returns a SampleSet over the CQM's variables with ``is_feasible`` and
``is_satisfied`` fields and timing ``info`` in microseconds. This file has the same shape: the
samples are qubo-sa reads on paper-2agv (cold ones, mostly infeasible, and warm-started ones,
feasible), mapped back to the CQM's variables; dimod computes the feasibility fields. The timing
fields are placeholders (no Leap run made them) so that the unit conversion can be tested.

Run: .venv/bin/python tests/data/make_samplesets.py (dimod's JSON serialisation, no pickles)
"""

from __future__ import annotations

import json
from pathlib import Path

import dimod
from dwave.samplers import SimulatedAnnealingSampler

from agv_rl.catalog import load_instance
from agv_rl.quantum.annealing import warm_beta_range
from agv_rl.quantum.cqm import paper_cqm
from agv_rl.quantum.qubo import cqm_values, paper_qubo, warm_state
from agv_rl.quantum.warm import prepare_warm_start

HERE = Path(__file__).parent
ORDERS = {"s0": [1], "s1": [0, 1], "s2": [0, 1], "s3": [0]}


def main() -> None:
    instance = load_instance("paper-2agv")
    qubo = paper_qubo(instance)
    sampler = SimulatedAnnealingSampler()
    cold = sampler.sample(qubo.bqm, num_reads=24, seed=7)
    start = warm_state(qubo, prepare_warm_start(instance, ORDERS, fix_share=0.0).values)
    warm = sampler.sample(
        qubo.bqm, num_reads=8, seed=7, beta_range=warm_beta_range(qubo), initial_states=[start] * 8
    )
    samples = [
        qubo.view.original(cqm_values(qubo, sample))
        for sampleset in (cold, warm)
        for sample in sampleset.samples()
    ]
    cqm = paper_cqm(instance)
    sampleset = dimod.SampleSet.from_samples_cqm([{v: s[v] for v in cqm.variables} for s in samples], cqm)
    sampleset.info.update(
        problem_id="offline-qubo-sa-paper-2agv",
        run_time=5_090_000,  # microseconds, as Leap reports them (placeholder values)
        charge_time=5_000_000,
        qpu_access_time=16_059,
    )
    path = HERE / "paper-2agv.cqm-sampleset.json"
    path.write_text(json.dumps(sampleset.to_serializable(), indent=1) + "\n", encoding="utf-8")
    feasible = int(sampleset.record.is_feasible.sum())
    print(f"wrote {path}: {len(sampleset)} samples, {feasible} feasible by dimod's check")


if __name__ == "__main__":
    main()
