"""How good is each method's one choice, decision by decision? The greedy choice of the policy and
of every rule, judged on the same states against look-ahead values, in one process.

The states are those of one rollout per instance (``--states``, by default ``ppo``'s own: the
shipped bundle under the auto guard). At every contested decision (more than one legal action)
each legal action is valued by the best completion after it, FCFS's or one of the first
``--finishers`` finishing rules' (:func:`training.look_ahead_values.action_values`: window excess
first, objective second). Each method then makes its greedy choice at that state, unguarded (a
guard suffix only says which network and prior it reads, as ``agv_rl.proposers.resolve`` does),
and is scored by:

- *best*: the share of decisions where its choice is among the best-valued actions;
- *regret*: the mean of (its choice's objective / the best one - 1), in per mille, over the
  decisions where its choice keeps the best window excess;
- *excess*: the share of decisions where its choice can only be finished with more window excess
  than the best action.

A search corrects one-step mistakes (every guard looks ahead from a choice before it stands), so
this measures what a method knows without search, not what it is worth under one: compare with
``benchmarks/learning.py`` for that.

    python benchmarks/choice_quality.py --instances 30 --agvs 20 100 --first-seed 13000000 --seed 7
    python benchmarks/choice_quality.py --loop-instances 10 --every 2   # learning.py's held-out sets
    python benchmarks/choice_quality.py --instances 0 --loop-instances 10 --methods ppo ppo:B.safetensors
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
from learning import add_family_arguments, add_generated_arguments, chosen_families, chosen_generated

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.instance import Instance
from agv_rl.policies.base import Policy, rollout_encoder
from agv_rl.policies.guard import TOLERANCE, Outcome
from agv_rl.policies.policy_guard import _greedy
from agv_rl.proposers import ProposerSpec, resolve
from training.look_ahead_values import action_values, best_valued

METHODS = (
    "ppo",
    "ppo-alone",
    "rule:weighted_shortest",
    "rule:least_slack",
    "rule:shortest_remaining",
    "rule:highest_weight",
    "rule:earliest_release",
    "rule:fcfs",
    "rule:random",
)


@dataclass
class Score:
    """One method's verdicts over the decisions judged."""

    best: list[bool] = field(default_factory=list)
    regret: list[float] = field(default_factory=list)  # where the choice keeps the best excess
    excess: list[bool] = field(default_factory=list)

    def add(self, values: dict[int, Outcome], choice: int, best: set[int]) -> None:
        """``best``: :func:`best_valued` of ``values``."""
        top = min(values.values(), key=lambda o: (o.window_excess, o.objective))
        got = values[choice]
        self.best.append(choice in best)
        more_excess = got.window_excess > top.window_excess + TOLERANCE
        self.excess.append(more_excess)
        if not more_excess:
            self.regret.append(max(0.0, got.objective / top.objective - 1) if top.objective > 0 else 0.0)

    def row(self) -> str:
        regret = 1000 * statistics.mean(self.regret) if self.regret else float("nan")
        return f"{np.mean(self.best):.3f} / {regret:.2f}‰ / {np.mean(self.excess):.3f}"


def judge(
    instances: list[Instance], methods: list[str], states: str, finishers: int, every: int
) -> tuple[dict[str, Score], dict[str, int]]:
    """Every method's scores over the contested decisions (each ``every``-th) of ``states``'s
    rollout of each instance, and counts of what was judged."""
    resolved = {name: resolve(name) for name in methods}
    driver, driver_agvs = resolve(states)
    spec = ProposerSpec.parse(states)
    scores = {name: Score() for name in methods}
    counts = {"decisions": 0, "all tied": 0, "wait best": 0}
    for instance in instances:
        start = time.perf_counter()
        actions = spec.best_rollout_of(driver, instance, max_agvs=driver_agvs, samples=1, seed=0).actions
        moving = rollout_encoder(driver, instance, driver_agvs)
        readers = {name: rollout_encoder(policy, instance, agvs) for name, (policy, agvs) in resolved.items()}
        process = DispatchProcess(instance, bounds=True)
        contested = 0
        for action in actions:
            if np.count_nonzero(moving.mask(process)) > 1:
                contested += 1
                if contested % every == 0:
                    _judge_state(process, moving, finishers, resolved, readers, scores, counts)
            moving.apply(process, action)
        print(
            f"{instance.name}: {contested} contested decisions, {time.perf_counter() - start:.1f} s",
            flush=True,
        )
    return scores, counts


def _judge_state(
    process: DispatchProcess,
    moving: Encoder,
    finishers: int,
    resolved: dict[str, tuple[Policy, int]],
    readers: dict[str, Encoder],
    scores: dict[str, Score],
    counts: dict[str, int],
) -> None:
    """One state judged: its actions valued, each method's greedy choice scored against them."""
    values = action_values(process, moving, finishers)
    counts["decisions"] += 1
    outcomes = list(values.values())
    counts["all tied"] += all(a.at_least_as_good_as(b) for a in outcomes for b in outcomes)
    best = best_valued(values)
    counts["wait best"] += moving.wait_action in best
    for name, (policy, _) in resolved.items():
        choice, _ = _greedy(policy, readers[name], process)
        if choice == readers[name].wait_action:  # each encoder numbers the wait after its own rows
            choice = moving.wait_action
        scores[name].add(values, choice, best)


def report(title: str, scores: dict[str, Score], counts: dict[str, int]) -> None:
    judged = counts["decisions"]
    print(
        f"\n{title}: {judged} decisions judged; every action tied on {counts['all tied']}, "
        f"the wait among the best on {counts['wait best']}"
    )
    print("| method | best / regret / excess |\n|---|---|")
    for name, score in sorted(scores.items(), key=lambda item: -np.mean(item[1].best)):
        print(f"| {name} | {score.row()} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_generated_arguments(parser)
    add_family_arguments(parser)
    parser.add_argument(
        "--methods", nargs="+", default=list(METHODS), help="proposer names (default: %(default)s)"
    )
    parser.add_argument(
        "--states", default="ppo", help="whose rollout gives the states (default: %(default)s)"
    )
    parser.add_argument("--finishers", type=int, default=2, choices=range(6), help="rules valuing an action")
    parser.add_argument("--every", type=int, default=1, help="judge every K-th contested decision")
    args = parser.parse_args()
    if args.every < 1:
        parser.error(f"--every must be at least 1, not {args.every}")
    for name in [*args.methods, args.states]:
        try:
            resolve(name)
        except Exception as error:  # an unknown name, a missing bundle: one line, exit 2
            parser.error(f"{name!r}: {error}")
    groups = []
    if args.instances:
        groups.append((f"generated ({args.instances})", chosen_generated(args)))
    families = chosen_families(args).items()
    groups += [(f"{family} ({len(found)})", found) for family, found in families if found]
    if not groups:
        parser.error("--instances, --loop-instances and --aisles-instances are all 0: nothing to judge")
    for title, instances in groups:
        scores, counts = judge(instances, args.methods, args.states, args.finishers, args.every)
        report(title, scores, counts)


if __name__ == "__main__":
    main()
