"""Time to a guarded 200-AGV proposal (issue 10: at most 2 s), today's against a reference.

Each proposer makes its proposal ``--repeats`` times on each instance, warm (the bundle loaded
and the compiled look-ahead ready, one proposal made first), alternating with a reference run
in the same process, and the table gives the median seconds of each, their ratio and whether
both proposed the same zone orders (they must). A proposal is the warm start's
(:func:`agv_rl.proposers.propose`: ``ppo`` under the ranked guard), or with ``--as-solver`` the
greedy rollout ``agv-rl solve --solver SPEC`` makes (``ppo`` under the auto guard). The
reference (``--reference``):

* ``python-bounds``: the finish bounds refreshed by the Python recurrence at every size, as
  before large instances refreshed them compiled (:mod:`agv_rl.finish_bounds_jit`);
* ``full-bounds``: the dispatch process refreshes its finish bounds by the full recurrence over
  each AGV's remaining route, as before the refresh resumed at the zone that changed
  (:meth:`agv_rl.dispatch.DispatchProcess._bound_finish`);
* ``all-candidate-rows``: the policy scores every candidate row of the observation (one per
  AGV, padding included), as before it scored only the real candidates
  (:meth:`agv_rl.policies.ppo.PpoPolicy.probabilities`);
* ``torch-scores``: the policy's network runs in torch, as before it ran in numpy
  (:mod:`agv_rl.policies.numpy_scorer`);
* ``every-layer-per-agv``: the numpy scorer takes every AGV's row through all three layers of the
  AGV network and then averages, as before it averaged before the last, linear layer
  (:meth:`agv_rl.policies.numpy_scorer.Mlp.mean`; the choices may differ by float32 rounding);
* ``blas-threads``: BLAS (the numpy scorer's products) runs on as many threads as there are CPUs,
  as before loading a bundle limited it to one (:mod:`agv_rl.policies.blas`);
* ``none``: no reference; today's code alone.

    python benchmarks/proposal_speed.py                         # factory and line-200, seed 7
    python benchmarks/proposal_speed.py --agvs 500 --repeats 3 --proposers ppo
    python benchmarks/proposal_speed.py --reference all-candidate-rows --proposers ppo ppo@guard
    python benchmarks/proposal_speed.py --reference python-bounds --as-solver --agvs 450 \
        --proposers ppo ppo@lookguard --repeats 3
    python benchmarks/proposal_speed.py --reference blas-threads --as-solver --agvs 150 \
        --proposers ppo rule:weighted_shortest_sampled@autoguard --repeats 5
    python benchmarks/proposal_speed.py --reference torch-scores --as-solver --samples 8 --agvs 100 \
        --proposers ppo rule:weighted_shortest_sampled@autoguard --repeats 3
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from agv_rl import finish_bounds_jit
from agv_rl.dispatch import DispatchProcess, reference_finish_bound
from agv_rl.generators import generate
from agv_rl.policies.numpy_scorer import Mlp
from agv_rl.policies.ppo import PpoPolicy, masked_softmax
from agv_rl.proposers import ProposerSpec, propose, resolve

PROPOSERS = ["ppo", "ppo@guard", "rule:least_slack@guard"]


def _full_refresh(self: DispatchProcess, zone: str, moved: int) -> None:
    self._bound_cache = None
    self._finish_bound[moved] = reference_finish_bound(self, moved)
    for index in self._remaining_at[zone]:
        self._finish_bound[index] = reference_finish_bound(self, index)


@contextmanager
def _patched(owner: Any, name: str, replacement: Any) -> Iterator[None]:
    """``owner.name`` (a class's method, a module's switch) replaced by ``replacement`` for the
    duration (the reference's code)."""
    today = getattr(owner, name)
    setattr(owner, name, replacement)
    try:
        yield
    finally:
        setattr(owner, name, today)


def python_bounds() -> Any:
    return _patched(finish_bounds_jit, "USE_COMPILED", False)


@contextmanager
def full_bounds() -> Iterator[None]:
    with python_bounds(), _patched(DispatchProcess, "_refresh_bounds", _full_refresh):
        yield


def _all_rows_probabilities(self: PpoPolicy, observation: Any, mask: np.ndarray) -> np.ndarray:
    import torch

    with torch.inference_mode():
        tensors = {key: torch.from_numpy(observation[key])[None] for key in ("agvs", "candidates", "globals")}
        features = self.network.pi_features_extractor(tensors)
        logits = self.network.mlp_extractor.forward_actor(features).numpy().reshape(-1)
    return masked_softmax(logits, mask.astype(bool))


def all_candidate_rows() -> Any:
    return _patched(PpoPolicy, "probabilities", _all_rows_probabilities)


def torch_scores() -> Any:
    return _patched(PpoPolicy, "numpy_scorer", lambda self: None)


def _mean_after_every_layer(self: Mlp, rows: np.ndarray) -> np.ndarray:
    return self(rows).sum(axis=0) / np.float32(max(len(rows), 1))


def every_layer_per_agv() -> Any:
    return _patched(Mlp, "mean", _mean_after_every_layer)


@contextmanager
def blas_threads() -> Iterator[None]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=len(os.sched_getaffinity(0)), user_api="blas"):
        yield


REFERENCES: dict[str, Callable[[], Any]] = {
    "python-bounds": python_bounds,
    "full-bounds": full_bounds,
    "all-candidate-rows": all_candidate_rows,
    "torch-scores": torch_scores,
    "every-layer-per-agv": every_layer_per_agv,
    "blas-threads": blas_threads,
}


def _timed(spec: str, instance: Any, as_solver: bool, samples: int = 1) -> tuple[float, str]:
    began = time.perf_counter()
    if as_solver:  # with samples=1 the greedy rollout alone, as agv-rl solve --solver SPEC makes
        policy, max_agvs = resolve(spec)
        best = ProposerSpec.parse(spec).best_rollout_of(
            policy, instance, max_agvs=max_agvs or 0, samples=samples, seed=0
        )
        orders = best.schedule.zone_orders
    else:
        orders = propose(spec, instance).zone_orders
    return time.perf_counter() - began, repr(sorted(orders.items()))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--families", nargs="*", default=["factory", "line"])
    parser.add_argument("--agvs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--proposers", nargs="*", default=PROPOSERS)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--reference", choices=[*REFERENCES, "none"], default="full-bounds")
    parser.add_argument(
        "--as-solver",
        action="store_true",
        help="time the rollout agv-rl solve --solver SPEC makes, not the warm start's proposal",
    )
    parser.add_argument(
        "--samples",
        type=int,
        default=1,
        help="with --as-solver: the best of this many rollouts, as agv-rl solve --samples K (1)",
    )
    args = parser.parse_args()
    if args.samples < 1 or (args.samples > 1 and not args.as_solver):
        parser.error(f"--samples {args.samples}: must be >= 1, and above 1 only with --as-solver")
    reference = REFERENCES.get(args.reference)
    rows = []
    for family in args.families:
        instance = generate(family, args.agvs, args.seed, window_slack=args.window_slack)
        for spec in args.proposers:
            # warm: the bundle, the kernel, the plan's static arrays
            _timed(spec, instance, args.as_solver, args.samples)
            today, before, same = [], [], True
            for _ in range(args.repeats):
                seconds, orders = _timed(spec, instance, args.as_solver, args.samples)
                today.append(seconds)
                if reference is not None:
                    with reference():
                        seconds, reference_orders = _timed(spec, instance, args.as_solver, args.samples)
                    before.append(seconds)
                    same = same and reference_orders == orders
            row = [f"{family}-{args.agvs}", spec, f"{statistics.median(today):.2f}"]
            if reference is not None:
                median = statistics.median(before)
                row += [f"{median:.2f}", f"{statistics.median(today) / median:.3f}", "yes" if same else "NO"]
            rows.append(row)
            print(" | ".join(row), flush=True)
    header = ["instance", "proposer", "today (s)"]
    if reference is not None:
        header += [f"{args.reference} (s)", "ratio", "same orders"]
    what = "solver rollouts" if args.as_solver else "warm-start proposals"
    if args.samples > 1:
        what = f"best of {args.samples} {what}"
    print(f"\n{what}, median of {args.repeats}, warm, seed {args.seed}, window slack {args.window_slack:g}")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
