"""Policy gradient with a shared baseline over several sampled rollouts of one instance (issue 10,
item 1's "a shared baseline over several rollouts of one instance"; POMO, Kwon et al. 2020).

Each iteration draws ``--instances`` generated training instances (line and factory, tuned and
``window_slack`` 1 windows in turn, 40 to 160 AGVs by default: where the policy's own samples
spread most) and rolls the policy out ``--samples`` times on each, sampling its choices, under
the look-ahead guard with Smith's rule as the prior, as a guarded ``ppo`` reads the network. A
rollout's advantage is how much better its objective is than the mean of that instance's
rollouts, in standard deviations of them (window excess counted first), so the instance's own
difficulty cancels out. The gradient is REINFORCE's on the policy's *sampled* choices (the guard
is part of the environment: it may carry out another), their log-probabilities taken with the
prior added, as at inference. One Adam step per iteration.

    python -m training.shared_baseline --iterations 8 --instances 24 --samples 8 --lr 1e-4 \\
        --out runs/shared-baseline
    python -m training.shared_baseline --evaluate runs/shared-baseline/policy.safetensors

Measured outcome (the twentieth stop, 2 cores, 1,111 s for the 8 iterations of the command
above): it did not help; nothing shipped. The sampled rollouts spread a little more (the best of 8
was 0.9956 of their mean in iteration 1, 0.9936 in iteration 8), but the greedy policy hardly
moved: ``--evaluate`` (greedy, ``@lookguard`` with the prior, 30 selection instances of seeds
13,000,000 on, sizes by seed 7, against the shipped bundle) gave 0.9999 after 4 iterations (better
on 6, worse on 2) and 0.9996 after 8 (better on 7, worse on 3; 0.9995 at 131 to 200 AGVs); on 6
loop instances of other seeds 1.0000. A scratch run of the same method before it (other size
draws) gave 0.9998 and 1.0000. As with PPO under the same guard
(training/configs/ppo-lookguard*.toml), the actor's small steps leave the greedy policy where it
was; larger steps or many more iterations are untried.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agv_rl.generators import generate
from agv_rl.instance import Instance

SEED = 5_800_000  # instance seeds of these iterations, apart from every other set
FAMILIES = ("line", "factory")


@dataclass(frozen=True)
class SampledRollout:
    """One sampled rollout: its outcome, and per decision the observation (as inference encodes
    it, rows rounded up: training.dagger.labelling_encoder), the sampled action and the prior."""

    window_excess: float
    objective: float
    steps: list[tuple[dict[str, np.ndarray], int, np.ndarray]]

    @property
    def cost(self) -> float:
        return self.objective + 1e3 * self.window_excess  # window excess first


def sampled_rollouts(policy: Any, instance: Instance, samples: int, seed: int) -> list[SampledRollout]:
    """``samples`` rollouts of ``policy`` (with the prior) under the look-ahead guard, sampled."""
    from agv_rl.dispatch import DispatchProcess
    from agv_rl.policies.base import guard_for, own_choice, rollout_encoder, vetted
    from agv_rl.policies.guard import RUNNER_UPS
    from agv_rl.policies.rule_prior import rule_prior
    from training.dagger import labelling_encoder

    rng = np.random.default_rng(seed)
    found = []
    for _ in range(samples):
        encoder, labelling = rollout_encoder(policy, instance, 64), labelling_encoder(instance, 64)
        process = DispatchProcess(instance)
        guard = guard_for(process, encoder, look_ahead=True)
        steps = []
        while not process.done:
            sampled, probabilities, mask = own_choice(policy, process, encoder, rng)
            labelled = labelling.encode(process)
            action = labelling.wait_action if sampled == encoder.wait_action else sampled
            legal = labelled["action_mask"].astype(bool)
            steps.append((labelled, action, policy.strength * rule_prior(labelled["candidates"], legal)))
            encoder.apply(process, vetted(policy, process, guard, sampled, probabilities, mask, RUNNER_UPS))
        found.append(SampledRollout(process.window_excess, process.objective(), steps))
    return found


def _job(job: tuple[str | None, str | None, Instance, int, int]) -> list[SampledRollout]:
    import torch

    torch.set_num_threads(1)
    bundle, weights, instance, samples, seed = job
    return sampled_rollouts(_policy(bundle, weights), instance, samples, seed)


def _policy(bundle: str | None, weights: str | None) -> Any:
    """The bundle's policy with Smith's prior, its network's weights replaced by ``weights``."""
    import torch

    from agv_rl.policies.ppo import load_bundle
    from agv_rl.policies.rule_prior import WithRulePrior

    loaded = load_bundle(bundle)
    if weights is not None:
        loaded = copy.copy(loaded)
        loaded.network = copy.deepcopy(loaded.network)
        loaded.network.load_state_dict(torch.load(weights))
    return WithRulePrior(loaded)


def advantages(rollouts: list[SampledRollout]) -> np.ndarray | None:
    """Each rollout's advantage over the mean of one instance's rollouts, in their standard
    deviations; None when they all cost the same (nothing to learn from them)."""
    costs = np.array([r.cost for r in rollouts])
    if costs.std() < 1e-9:
        return None
    return (costs.mean() - costs) / costs.std()


def rollout_loss(network: Any, rollout: SampledRollout, advantage: float) -> Any:
    """REINFORCE's loss of one rollout: minus its advantage times the mean log-probability of its
    sampled choices, the prior added to the network's logits as at inference."""
    import torch

    from training.imitation import log_probabilities

    steps = rollout.steps
    observations = {key: np.stack([o[key] for o, _, _ in steps]) for key in steps[0][0]}
    tensors = {key: torch.as_tensor(values) for key, values in observations.items()}
    priors = torch.as_tensor(np.stack([p for _, _, p in steps]).astype(np.float32))
    actions = torch.as_tensor([a for _, a, _ in steps])
    masks = observations["action_mask"].astype(bool)
    return -float(advantage) * log_probabilities(network, tensors, actions, masks, priors).mean()


def loss(network: Any, rollouts: list[SampledRollout]) -> Any:
    """The mean of :func:`rollout_loss` over one instance's rollouts (0, no gradient, when they
    all cost the same). Training backpropagates rollout by rollout instead: one graph at a time."""
    import torch

    found = advantages(rollouts)
    if found is None:
        return torch.zeros(())
    return sum(rollout_loss(network, r, a) for r, a in zip(rollouts, found, strict=True)) / len(rollouts)


def train(args: argparse.Namespace) -> Path:
    import torch

    from agv_rl.policies.ppo import load_bundle, save_bundle

    torch.manual_seed(args.seed)
    start = load_bundle(args.bundle)
    network = copy.deepcopy(start.network)
    optimizer = torch.optim.Adam(network.parameters(), lr=args.lr)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    weights, began, decisions = None, time.perf_counter(), 0
    for iteration in range(args.iterations):
        jobs = []
        for index in range(args.instances):
            family, slack = FAMILIES[index % 2], (None, 1.0)[(index // 2) % 2]
            agvs = int(rng.integers(args.agvs[0], args.agvs[1] + 1))
            seed = SEED + args.seed * 100_000 + iteration * 1_000 + index
            instance = generate(family, agvs, seed, window_slack=slack)
            jobs.append((args.bundle, weights, instance, args.samples, seed))
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            batches = list(pool.map(_job, jobs))
        network.set_training_mode(True)
        optimizer.zero_grad()
        stepped = False
        for rollouts in batches:  # one rollout's graph at a time: all of them would not fit
            found = advantages(rollouts)
            for rollout, advantage in zip(rollouts, [] if found is None else found, strict=False):
                (rollout_loss(network, rollout, advantage) / (len(rollouts) * len(batches))).backward()
                stepped = True
        if stepped:
            torch.nn.utils.clip_grad_norm_(network.parameters(), 0.5)
            optimizer.step()
        network.set_training_mode(False)
        weights = str(out / f"iteration-{iteration + 1}.pt")
        torch.save(network.state_dict(), weights)
        decisions += sum(len(r.steps) for rollouts in batches for r in rollouts)
        spread = np.mean([min(r.cost for r in rs) / np.mean([r.cost for r in rs]) for rs in batches])
        print(
            f"iteration {iteration + 1}/{args.iterations}: best of {args.samples} / mean {spread:.4f}, "
            f"{time.perf_counter() - began:.0f} s",
            flush=True,
        )
    settings = {"name": "zone-order-shared-baseline", "start": start.path, "args": vars(args)}
    return save_bundle(
        network,
        out / "policy.safetensors",
        max_agvs=start.max_agvs,
        network=start.metadata["network"],
        config=settings,
        training_steps=decisions,
        evaluation={"iterations": args.iterations},
    )


def evaluate(bundle: str, instances: int) -> None:
    """Greedy under ``@lookguard`` with the prior, against the shipped bundle, on selection
    instances (never the held-out ones)."""
    import sys

    sys.path.insert(0, "benchmarks")
    from learning import generated_instances

    from agv_rl.proposers import rollout_result

    chosen = generated_instances(instances, (20, 200), 1.0, 7, first_seed=13_000_000)
    ratios = []
    for instance in chosen:
        old = rollout_result(instance, "ppo@lookguard").objective
        new = rollout_result(instance, f"ppo:{bundle}@lookguard").objective
        ratios.append(new / old)
    better = sum(r < 1 - 1e-9 for r in ratios)
    worse = sum(r > 1 + 1e-9 for r in ratios)
    print(json.dumps({"ratio": round(float(np.mean(ratios)), 4), "better": better, "worse": worse}))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m training.shared_baseline",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--bundle", default=None, help="the start (default: the shipped bundle)")
    parser.add_argument("--iterations", type=int, default=8)  # a checkpoint after each
    parser.add_argument("--instances", type=int, default=24, help="instances an iteration")
    parser.add_argument("--samples", type=int, default=8, help="sampled rollouts an instance")
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--agvs", type=int, nargs=2, default=(40, 160), metavar=("LOW", "HIGH"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="rollout processes")
    parser.add_argument("--out", default="runs/shared-baseline")
    parser.add_argument("--evaluate", metavar="BUNDLE", help="only score BUNDLE on selection instances")
    parser.add_argument("--evaluate-instances", type=int, default=30)
    args = parser.parse_args(argv)
    for name in ("iterations", "instances", "samples", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: must be at least 1 (got {getattr(args, name)})")
    if args.samples < 2:
        parser.error(f"--samples: must be at least 2, a baseline needs several (got {args.samples})")
    if not args.lr > 0:
        parser.error(f"--lr: must be > 0 (got {args.lr})")
    if not 2 <= args.agvs[0] <= args.agvs[1]:
        parser.error(f"--agvs: must be LOW HIGH with 2 <= LOW <= HIGH (got {args.agvs[0]} {args.agvs[1]})")
    if args.evaluate:
        evaluate(args.evaluate, args.evaluate_instances)
        return
    print(f"wrote {train(args)}")


if __name__ == "__main__":
    main()
