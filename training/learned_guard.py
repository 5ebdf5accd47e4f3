"""Train a bundle's learned guard (agv_rl/policies/learned_guard.py): which choices would the
first-come guard let stand?

Each round rolls the bundle's policy out greedily on new generated instances (the first round
raw, later rounds under the learned guard of the round before, so the states are those the
guarded network itself reaches: DAgger for the head) and labels every state: for every legal
action, whether the first-come guard, looking ahead from that state, would let it stand
(:meth:`agv_rl.policies.guard.FirstComeGuard.would_stand`; FCFS's choice always does). The head
is then fitted on the pooled labels by binary cross-entropy, the policy network frozen (it only
provides the context the head reads), and scored on the validation instances of
``validation_config``: how often the policy under its learned guard keeps every window, and its
mean objective there against the yardstick (FCFS's, or the paper's).

    python -m training.learned_guard --config training/configs/learned-guard/more-data.toml

writes ``output`` (a copy of ``bundle`` with the head and its settings in the metadata) after
every round, as ``output`` with ``-round-N`` before the suffix, and the last round as ``output``.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agv_rl.errors import InputError
from agv_rl.instance import Instance
from training.config import Stage, build_table, load_config, read_toml, stage_generator

LEARNED_GUARD_SEED = 7_000_000  # instance seeds (DAgger 6_000_000, validation 20_000_000)
ROUND_SEEDS = 10_000


@dataclass(frozen=True)
class LearnedGuardConfig:
    bundle: str = "agv_rl/data/policies/zone-order-ppo.safetensors"
    output: str = "runs/learned-guard/zone-order-ppo-learned-guard.safetensors"
    seed: int = 0
    rounds: int = 2
    instances: int = 60  # new instances a round, drawn from the stages in turn
    n_envs: int = 2  # labelling processes
    epochs: int = 30
    batch_size: int = 256
    learning_rate: float = 1e-3
    hidden: int = 64
    threshold: float = 1.0  # logit above which the head lets an action stand (0: more likely than not)
    validation_config: str = "training/configs/bundled.toml"  # whose validation instances score it
    stages: tuple[Stage, ...] = (Stage("factory", 10, 40, window_slack=1.0),)

    def __post_init__(self) -> None:
        for name in ("rounds", "instances", "n_envs", "epochs", "batch_size", "hidden"):
            if getattr(self, name) < 1:
                raise InputError(name, getattr(self, name), "must be at least 1")
        if not self.learning_rate > 0:
            raise InputError("learning_rate", self.learning_rate, "must be positive")
        if not self.stages:
            raise InputError("stages", [], "needs at least one stage")


def load(path: str | Path) -> LearnedGuardConfig:
    """Read a learned-guard config; InputError naming the offending field."""
    config: LearnedGuardConfig = build_table(LearnedGuardConfig, read_toml(path))
    return config


@dataclass(frozen=True)
class LabelledState:
    """One state: the candidates' rows, the policy's context, and per action legal / stands."""

    candidates: np.ndarray  # (found, candidate features)
    context: np.ndarray  # (context,)
    legal: np.ndarray  # (found + 1,) bool: the candidates, then WAIT
    stands: np.ndarray  # (found + 1,) bool


def label_rollout(policy: Any, instance: Instance, *, learned: bool) -> tuple[list[LabelledState], float]:
    """The greedy rollout of ``policy`` (under its learned guard with ``learned``), every state
    labelled with what the first-come guard would let stand there; and its window excess."""
    from agv_rl.dispatch import DispatchProcess
    from agv_rl.policies.guard import FirstComeGuard, finish_first_come
    from agv_rl.policies.learned_guard import LearnedGuarded
    from training.dagger import labelling_encoder, standing_actions

    chooser = LearnedGuarded(policy) if learned else policy
    encoder = labelling_encoder(instance, policy.max_agvs, LearnedGuarded.counts)  # as it reads them
    process = DispatchProcess(instance)
    guard = FirstComeGuard(process, encoder)
    states = []
    while not process.done:
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        found = int(np.count_nonzero(observation["candidates"][:, 0]))
        stands = standing_actions(guard, process, mask)
        states.append(
            LabelledState(
                observation["candidates"][:found].copy(),
                policy.context(observation),
                _by_action(mask, found),
                _by_action(stands, found),
            )
        )
        encoder.apply(process, int(np.argmax(chooser.probabilities(observation, mask))))
        guard.standing = finish_first_come(process)  # the next state's own standing completion
    return states, process.window_excess


def _by_action(values: np.ndarray, found: int) -> np.ndarray:
    """An action-indexed array cut to the ``found`` candidates, then WAIT."""
    return np.append(values[:found], values[-1])


LabelJob = tuple[str, Instance, dict[str, Any] | None, float, int]


def _label_job(job: LabelJob) -> tuple[list[LabelledState], float]:
    import torch

    from agv_rl.policies.ppo import load_bundle

    torch.set_num_threads(1)
    bundle, instance, head_state, threshold, hidden = job
    policy = load_bundle(bundle)
    if head_state is not None:
        policy = _with_head(policy, head_state, threshold, hidden)
    return label_rollout(policy, instance, learned=head_state is not None)


def _with_head(policy: Any, head_state: dict[str, Any], threshold: float, hidden: int) -> Any:
    from dataclasses import replace

    head = new_head(policy, hidden)
    head.load_state_dict(head_state)
    head.eval()
    return replace(policy, learned_guard=head, learned_guard_threshold=threshold)


def new_head(policy: Any, hidden: int) -> Any:
    from agv_rl.policies.learned_guard import LearnedGuardHead

    return LearnedGuardHead.for_network(policy.network, hidden)


def round_instances(config: LearnedGuardConfig, round_index: int) -> list[Instance]:
    base = LEARNED_GUARD_SEED + config.seed * 100_000 + round_index * ROUND_SEEDS
    stages = config.stages
    return [stage_generator(stages[i % len(stages)])(base + i) for i in range(config.instances)]


def fit(head: Any, states: list[LabelledState], config: LearnedGuardConfig, seed: int) -> list[float]:
    """Binary cross-entropy on every legal action but FCFS's (it always stands); mean loss per epoch."""
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    optimizer = torch.optim.Adam(head.parameters(), lr=config.learning_rate)
    head.train()
    losses = []
    for _ in range(config.epochs):
        order = rng.permutation(len(states))
        total = 0.0
        for start in range(0, len(order), config.batch_size):
            batch = [states[i] for i in order[start : start + config.batch_size]]
            candidates, context, legal, stands = _padded(batch)
            legal[:, 0] = False  # FCFS's choice: nothing to learn
            logits = head(torch.from_numpy(candidates), torch.from_numpy(context))
            chosen = torch.from_numpy(legal)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(
                logits[chosen], torch.from_numpy(stands.astype(np.float32))[chosen]
            )
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
        losses.append(total / len(states))
    head.eval()
    return losses


def _padded(batch: list[LabelledState]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A batch at one width: the candidates padded with zero rows, WAIT in the last column."""
    width = max(len(state.candidates) for state in batch)
    features = batch[0].candidates.shape[1]
    candidates = np.zeros((len(batch), width, features), dtype=np.float32)
    legal = np.zeros((len(batch), width + 1), dtype=bool)
    stands = np.zeros((len(batch), width + 1), dtype=bool)
    for row, state in enumerate(batch):
        found = len(state.candidates)
        candidates[row, :found] = state.candidates
        legal[row, :found], legal[row, width] = state.legal[:found], state.legal[-1]
        stands[row, :found], stands[row, width] = state.stands[:found], state.stands[-1]
    return candidates, np.stack([state.context for state in batch]), legal, stands


def score(policy: Any, validation: list[tuple[Instance, float | None]]) -> dict[str, Any]:
    """Under its learned guard on the validation instances: windows kept, mean ratio where kept."""
    from agv_rl.policies.base import rollout
    from agv_rl.policies.learned_guard import LearnedGuarded

    kept, ratios = 0, []
    for instance, yardstick in validation:
        outcome = rollout(LearnedGuarded(policy), instance, max_agvs=policy.max_agvs)
        if outcome.window_excess == 0 and not outcome.schedule.violations():
            kept += 1
            if yardstick:
                ratios.append(outcome.schedule.objective / yardstick)
    return {
        "windows_kept": kept,
        "instances": len(validation),
        "mean_ratio_where_kept": float(np.mean(ratios)) if ratios else None,
    }


def run(config: LearnedGuardConfig) -> Path:
    from agv_rl.policies.ppo import load_bundle, save_learned_guard
    from training.train import validation_instances

    began = time.perf_counter()
    validation = validation_instances(load_config(config.validation_config))
    policy = load_bundle(config.bundle)
    states: list[LabelledState] = []
    head_state = None
    log: list[dict[str, Any]] = []
    output = Path(config.output)
    for index in range(config.rounds):
        jobs = [
            (config.bundle, instance, head_state, config.threshold, config.hidden)
            for instance in round_instances(config, index)
        ]
        with ProcessPoolExecutor(max_workers=config.n_envs) as pool:
            labelled = list(pool.map(_label_job, jobs))
        fresh = [state for rollout_states, _ in labelled for state in rollout_states]
        states += fresh
        head = new_head(policy, config.hidden)
        losses = fit(head, states, config, seed=config.seed + index)
        guarded = _with_head(policy, head.state_dict(), config.threshold, config.hidden)
        entry = {
            "round": index + 1,
            "states": len(fresh),
            "refused": int(sum((~s.stands[1:] & s.legal[1:]).sum() for s in fresh)),
            "legal_beyond_fcfs": int(sum(s.legal[1:].sum() for s in fresh)),
            "rollouts_keeping_windows": sum(excess == 0 for _, excess in labelled),
            "rollouts": len(labelled),
            "losses": [round(loss, 4) for loss in losses],
            "validation": score(guarded, validation),
            "seconds": round(time.perf_counter() - began, 1),
        }
        log.append(entry)
        print(json.dumps(entry), flush=True)
        settings = {
            "hidden": config.hidden,
            "threshold": config.threshold,
            "config": asdict(config),
            "log": log,
        }
        checkpoint = output.with_stem(f"{output.stem}-round-{index + 1}")
        save_learned_guard(config.bundle, head, settings, checkpoint)
        head_state = head.state_dict()
    return save_learned_guard(config.bundle, head, settings, output)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", required=True, help="a TOML file of LearnedGuardConfig's fields")
    args = parser.parse_args()
    try:
        config = load(args.config)
    except InputError as error:
        raise SystemExit(f"error: {error}") from None
    print(f"wrote {run(config)}")


if __name__ == "__main__":
    main()
