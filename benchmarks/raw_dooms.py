"""Where does the raw network lose its windows? The decisions after which FCFS can no longer finish.

The first-come guard lets a choice stand only if finishing first come, first served (FCFS) from
there keeps every window. Raw, nothing checks that, so this benchmark rolls each policy out
greedy and unguarded on the held-out generated instances of ``benchmarks/learning.py`` and, after
every decision, finishes a copy FCFS. A *doom* is a decision after which that completion breaks
a window where it kept them just before; a *recovery* is the other way round (the network's own
later choices, not FCFS's, may still keep the windows). Per policy: instances whose rollout
keeps every window, instances with a doom, where the first doom came (its decision, the rank of
the choice among the candidates by arrival, how many candidates there were and the probability
the network gave it) and how many dooms were recovered from.

    python benchmarks/raw_dooms.py --instances 50 \
        --policies ppo-alone ppo-alone:training/starts/zone-order-dagger-large-more-2.safetensors

One FCFS completion per decision: about as long as a first-come guarded rollout that disagrees
with FCFS at every decision (a few seconds at 200 AGVs).
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import dataclass, field

import numpy as np
from learning import add_generated_arguments, chosen_generated

from agv_rl.dispatch import DispatchProcess
from agv_rl.errors import AgvRlError
from agv_rl.instance import Instance
from agv_rl.policies.base import Policy, _choose, rollout_encoder
from agv_rl.policies.guard import TOLERANCE, finish_first_come
from agv_rl.proposers import resolve


@dataclass
class Doom:
    decision: int  # 1 for the first decision of the rollout
    rank: int  # the choice's index among the candidates, earliest arrival first (FCFS: 0); -1: WAIT
    candidates: int
    probability: float


@dataclass
class Trace:
    instance: str
    decisions: int
    window_excess: float
    dooms: list[Doom] = field(default_factory=list)
    recoveries: int = 0


def trace(policy: Policy, max_agvs: int, instance: Instance) -> Trace:
    """The greedy raw rollout of ``policy`` (as :func:`agv_rl.proposers.resolve` gives it, with the
    rows it reads) on ``instance``, its dooms and recoveries."""
    encoder = rollout_encoder(policy, instance, max_agvs)
    process = DispatchProcess(instance, bounds=True)
    safe = finish_first_come(process).window_excess <= TOLERANCE
    dooms: list[Doom] = []
    recoveries = decisions = 0
    while not process.done:
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        action, probabilities = _choose(policy, observation, mask, None)
        encoder.apply(process, action)
        decisions += 1
        now_safe = finish_first_come(process).window_excess <= TOLERANCE
        if safe and not now_safe:
            probability = float(probabilities[action]) if probabilities is not None else 1.0
            rank = -1 if action == len(mask) - 1 else int(action)
            dooms.append(Doom(decisions, rank, int(np.count_nonzero(mask[:-1])), probability))
        recoveries += now_safe and not safe
        safe = now_safe
    return Trace(instance.name, decisions, process.window_excess, dooms, recoveries)


def summary(traces: list[Trace]) -> str:
    kept = sum(t.window_excess <= TOLERANCE for t in traces)
    doomed = [t for t in traces if t.dooms]
    lines = [f"keeps every window on {kept}/{len(traces)}; doomed at some decision on {len(doomed)}"]
    if doomed:
        first = [t.dooms[0] for t in doomed]
        decisions = [d.decision for d in first]
        share = [d.decision / t.decisions for d, t in zip(first, doomed, strict=True)]
        lines.append(
            f"  first doom: decision median {statistics.median(decisions):g} (range {min(decisions)} to "
            f"{max(decisions)}), within the first 50 on {sum(d <= 50 for d in decisions)}/{len(first)}, "
            f"at {statistics.median(share):.0%} of the rollout (median)"
        )
        waits = sum(d.rank < 0 for d in first)
        ranks = [d.rank for d in first if d.rank >= 0] or [-1]
        lines.append(
            f"  its choice: WAIT on {waits}; else rank median {statistics.median(ranks):g}, among "
            f"{statistics.median(d.candidates for d in first):g} candidates (median), the network's "
            f"probability {statistics.median(d.probability for d in first):.2f} (median)"
        )
        lines.append(
            f"  dooms {sum(len(t.dooms) for t in doomed)}, recovered from "
            f"{sum(t.recoveries for t in doomed)}; still broken at the end "
            f"{sum(t.window_excess > TOLERANCE for t in doomed)}"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_generated_arguments(parser)  # the instances of benchmarks/learning.py
    parser.add_argument(
        "--policies",
        nargs="+",
        default=["ppo-alone"],
        help="ppo-alone (the shipped bundle, the default: its raw actor) or ppo-alone:PATH; run raw",
    )
    parser.add_argument("--verbose", action="store_true", help="a line per instance")
    args = parser.parse_args()
    instances = chosen_generated(args)
    for spec in args.policies:
        try:
            policy, max_agvs = resolve(spec + "@raw")
        except AgvRlError as error:  # a bad name or path: one line, before any rollout
            parser.error(f"--policies: {error}")
        traces = []
        for instance in instances:
            traces.append(trace(policy, max_agvs, instance))
            if args.verbose:
                t = traces[-1]
                first = t.dooms[:3]
                print(
                    f"  {t.instance}: excess {t.window_excess:.3f}, dooms {first}, recovered {t.recoveries}",
                    flush=True,
                )
        print(f"{spec}@raw: {summary(traces)}", flush=True)


if __name__ == "__main__":
    main()
