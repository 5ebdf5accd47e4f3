"""Speed of agv_rl/ZoneOrder-v0: steps per second and milliseconds of env time per decision.

Only the time spent inside ``reset`` and ``step`` counts (the policy's choice is not env time).
Two drivers: first-come-first-served (action 0) and random legal actions (waiting included,
which makes episodes longer). The bare dispatch process (no observations, no reward) is timed
too, to show where the time goes.

    python benchmarks/env_speed.py --episodes 20
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import envs
from agv_rl.catalog import load_instance
from agv_rl.dispatch import DispatchPlan, DispatchProcess
from agv_rl.generators import generate
from agv_rl.instance import Instance


@dataclass(frozen=True)
class Timing:
    instance: str
    agvs: int
    driver: str
    episodes: int
    steps: int
    env_seconds: float

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.env_seconds

    @property
    def ms_per_decision(self) -> float:
        return 1000 * self.env_seconds / self.steps


def time_env(instance: Instance, driver: str, episodes: int) -> Timing:
    env = gym.make(envs.ZONE_ORDER_ID, instance=instance).unwrapped
    rng = np.random.default_rng(0)
    steps, spent = 0, 0.0
    for seed in range(episodes):
        start = time.perf_counter()
        env.reset(seed=seed)
        spent += time.perf_counter() - start
        terminated = False
        while not terminated:
            mask = env.action_masks()
            action = 0 if driver == "fcfs" else int(rng.choice(np.flatnonzero(mask)))
            start = time.perf_counter()
            _, _, terminated, _, _ = env.step(action)
            spent += time.perf_counter() - start
            steps += 1
    return Timing(instance.name, len(instance.agvs), driver, episodes, steps, spent)


def time_process(instance: Instance, episodes: int) -> Timing:
    """The dispatch process alone, first come first served."""
    plan = DispatchPlan.of(instance)
    steps = 0
    start = time.perf_counter()
    for _ in range(episodes):
        process = DispatchProcess(plan)
        while not process.done:
            process.dispatch(0)
            steps += 1
    return Timing(
        instance.name, len(instance.agvs), "process only", episodes, steps, time.perf_counter() - start
    )


def instances() -> list[Instance]:
    return [
        load_instance("paper-21agv"),
        generate("line", 40, 0),
        generate("factory", 40, 0),
        generate("line", 64, 0),
        generate("factory", 64, 0),
    ]


def table(rows: list[Timing]) -> str:
    lines = [
        "| instance | AGVs | driver | episodes | decisions/episode | steps/s | ms per decision |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row.instance} | {row.agvs} | {row.driver} | {row.episodes} | "
            f"{row.steps / row.episodes:.0f} | {row.steps_per_second:,.0f} | {row.ms_per_decision:.3f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    rows = []
    for instance in instances():
        rows.append(time_env(instance, "fcfs", args.episodes))
        rows.append(time_env(instance, "random", args.episodes))
        rows.append(time_process(instance, args.episodes))
    print(table(rows))


if __name__ == "__main__":
    main()
