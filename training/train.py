"""Train a MaskablePPO zone-order policy from a config, and write a policy bundle.

    python -m training --config training/configs/bundled.toml
    agv-rl train --config training/configs/bundled.toml

The curriculum's stages run one after another on generated instances. Every
``evaluation.every_steps`` the greedy policy (under the first-come guard when ``guard`` is set;
or the search ``evaluation.proposer`` names, best of ``evaluation.samples``, read as that proposer
reads a bundle) is rolled out on the validation instances of ``[evaluation]`` and scored by its
objective (not while the actor is frozen: its scores are the last ones):
against the paper's CPLEX objective for named paper instances, against FCFS for generated ones
(their own seeds). The best policy so far, the behaviour-cloned one included, is kept as the
bundle. The shipped config validates on generated instances only, so that the paper instances
stay held out for the benchmarks. Checkpoints (SB3's own format, for ``--resume`` only;
they never ship) and TensorBoard logs go to ``output_dir``.

``init_bundle`` starts PPO from a bundle's actor (the shipped behaviour-cloned policy, say)
instead of cloning again; its score is the first entry of the log, the one PPO must beat.
Its critic is dropped, and for ``critic_warmup_steps`` only the critic learns (the actor's
weights are frozen), so that the first policy updates see advantages from a fitted critic.
With ``ppo.rule_prior`` PPO samples from, and updates, the network with Smith's rule's prior
added, the distribution ``ppo`` draws from at inference (agv_rl/policies/network.py).
The critic's explained variance (SB3's ``train/explained_variance``) is recorded after every
update, in ``evaluations.json`` and in the bundle's evaluation metadata.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from agv_rl.catalog import load_instance, published_objective
from agv_rl.generators import Generator
from agv_rl.instance import Instance
from agv_rl.policies.base import Rollout
from agv_rl.policies.network import CandidateScoringPolicy
from agv_rl.policies.ppo import PpoPolicy, save_bundle
from agv_rl.policies.rule_prior import RULE_PRIOR_STRENGTH
from agv_rl.proposers import best_rollout, read_as, rollout_result
from envs.zone_order import ZoneOrderEnv
from training.config import TrainingConfig, stage_generator


@dataclass
class EvaluationScores:
    """Greedy rollouts on held-out instances: objective and ratio to the published one."""

    steps: int
    objectives: dict[str, float | None] = field(default_factory=dict)
    ratios: dict[str, float | None] = field(default_factory=dict)

    @property
    def mean_ratio(self) -> float:
        """Mean objective / published objective; an infeasible rollout counts as ratio 2."""
        values = [2.0 if r is None else r for r in self.ratios.values()]
        return float(np.mean(values)) if values else float("inf")

    def to_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "objectives": self.objectives,
            "ratios": self.ratios,
            "mean_ratio": self.mean_ratio,
        }


def imitate(
    model: MaskablePPO, config: TrainingConfig, keeper: EvaluateAndKeepBest, log: list[dict[str, Any]]
) -> None:
    """Clone CP-SAT's decisions before PPO; the cloned policy is scored and may be the bundle."""
    from training.imitation import clone, collect

    if config.imitation.expert == "guard_dagger":  # rounds of its own rollouts, each scored
        from training.dagger import run

        run(model, config, keeper, log)
        return

    data = collect(config)
    with _cloned_parameters(model, config.imitation.trained):
        losses = clone(
            model.policy,
            data,
            epochs=config.imitation.epochs,
            batch_size=config.imitation.batch_size,
            seed=config.seed,
        )
    keeper.model = model
    scores = keeper.evaluate()
    groups = data if isinstance(data, list) else [data]  # one per row count
    decisions = sum(len(group) for group in groups)
    instances = sum(group.instances for group in groups)
    log[-1]["imitation"] = {"instances": instances, "decisions": decisions, "losses": losses}
    print(f"imitation: held-out mean ratio {scores.mean_ratio:.4f}", flush=True)


VALIDATION_SEED = 20_000_000  # generated validation instances; benchmarks use 10_000_000+


def validation_instances(config: TrainingConfig) -> list[tuple[Instance, float | None]]:
    """(instance, yardstick): the paper's CPLEX objective for exactly that problem (matched by
    content, so an edited file that keeps a paper name is not judged by the paper's number), or
    else, as for the generated ones, FCFS's."""
    pairs: list[tuple[Instance, float | None]] = []
    for instance in map(load_instance, config.evaluation.instances):
        yardstick = published_objective(instance)
        if yardstick is None:
            yardstick = rollout_result(instance, "rule:fcfs").objective
        pairs.append((instance, yardstick))
    low, high = config.evaluation.generated_agvs
    for index in range(config.evaluation.generated):
        stage = config.curriculum[index % len(config.curriculum)]
        instance = replace_size(stage_generator(stage), (low, high))(VALIDATION_SEED + index)
        pairs.append((instance, rollout_result(instance, "rule:fcfs").objective))
    return pairs


def replace_size(generator: Generator, agvs: tuple[int, int]) -> Generator:
    return Generator(generator.family, agvs, window_slack=generator.window_slack)


@dataclass(frozen=True)
class StageMixture:
    """Each seed's instance from one of several generators, drawn by share (``mix_stages``)."""

    generators: tuple[Generator, ...]
    shares: tuple[float, ...]

    def __call__(self, seed: int) -> Instance:
        weights = np.asarray(self.shares) / sum(self.shares)
        pick = int(np.random.default_rng([seed, 2]).choice(len(self.generators), p=weights))
        return self.generators[pick](seed)


def score_policy(
    model: MaskablePPO, config: TrainingConfig, steps: int, validation: list[tuple[Instance, float | None]]
) -> EvaluationScores:
    # the network being trained, seen as a loaded bundle would be (same probabilities)
    view = PpoPolicy(model.policy, {"max_agvs": config.max_agvs}, "(training)")
    scores = EvaluationScores(steps)
    for instance, target in validation:
        outcome = _validation_rollout(view, config, instance)
        feasible = outcome.window_excess == 0 and not outcome.schedule.violations()
        objective = outcome.schedule.objective if feasible else None
        scores.objectives[instance.name] = objective
        scores.ratios[instance.name] = None if objective is None or not target else objective / target
    return scores


def _validation_rollout(view: PpoPolicy, config: TrainingConfig, instance: Instance) -> Rollout:
    """The greedy rollout under the env's guard, or the search ``evaluation.proposer`` names."""
    if config.evaluation.proposer:
        read, parsed = read_as(view, config.evaluation.proposer)
        return parsed.best_rollout_of(
            read, instance, max_agvs=config.max_agvs, samples=config.evaluation.samples, seed=0
        )
    return best_rollout(
        view,
        instance,
        max_agvs=config.max_agvs,
        samples=1,
        seed=0,
        guard=config.guard,
        look_ahead=config.look_ahead,
    )


def raw_config(config: TrainingConfig) -> TrainingConfig:
    """``config`` with validation reading the raw greedy network: no guard, no proposer."""
    evaluation = dataclasses.replace(config.evaluation, proposer="", samples=1)
    return dataclasses.replace(config, guard=False, evaluation=evaluation)


# called after every held-out evaluation, e.g. by a Ray Tune trial (training/sweep.py)
OnEvaluation = Callable[[EvaluationScores, MaskablePPO], None]


class EvaluateAndKeepBest(BaseCallback):
    """Periodic held-out evaluation; the best policy so far is written as the bundle."""

    def __init__(
        self,
        config: TrainingConfig,
        bundle: Path,
        log: list[dict[str, Any]],
        on_evaluation: OnEvaluation | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.bundle = bundle
        self.log = log
        self.on_evaluation = on_evaluation
        self.best: EvaluationScores | None = None
        self.validation: list[tuple[Instance, float | None]] | None = None
        self.next_at = config.evaluation.every_steps
        self.scored_at: int | None = None  # the step count of the last evaluation

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_at:
            every = self.config.evaluation.every_steps  # the next multiple, also after a resume
            self.next_at = (self.num_timesteps // every + 1) * every
            # while the actor is frozen its scores are the last ones (a sampled read costs
            # minutes: 90 s for best of 8 on 16 instances)
            if self.scored_at is None or self.num_timesteps > self.config.critic_warmup_steps:
                self.evaluate()
        return True

    def evaluate_unless_scored(self) -> None:
        """The final policy competes too, unless it was just scored at this step count."""
        if self.scored_at != self.model.num_timesteps:
            self.evaluate()

    def evaluate(self) -> EvaluationScores:
        if self.validation is None:  # built once: FCFS yardsticks cost a rollout each
            self.validation = validation_instances(self.config)
        scores = score_policy(self.model, self.config, self.num_timesteps, self.validation)
        self.scored_at = self.num_timesteps
        entry = scores.to_dict()
        entry["actor_steps"] = max(0, self.num_timesteps - self.config.critic_warmup_steps)
        self.log.append(entry)
        if getattr(self.model, "_logger", None) is not None:  # none before the first learn()
            self.logger.record("eval/mean_ratio_to_published", scores.mean_ratio)
            for name, ratio in scores.ratios.items():
                self.logger.record(f"eval/{name}", 2.0 if ratio is None else ratio)
        if self.best is None or scores.mean_ratio < self.best.mean_ratio:
            self.best = scores
            write_bundle(self.model, self.config, self.bundle, scores)
        if self.on_evaluation is not None:  # after the bundle is written (a sweep copies it)
            self.on_evaluation(scores, self.model)
        return scores


class ExplainedVariance(BaseCallback):
    """Keeps SB3's ``train/explained_variance`` (and value loss) of every PPO update.

    SB3 records them in ``train()`` and dumps its logger at the start of the next iteration,
    after the rollout; at rollout start they are still there to read."""

    def __init__(self) -> None:
        super().__init__()
        self.history: list[dict[str, float]] = []

    def _on_rollout_start(self) -> None:
        self._record()

    def _on_training_end(self) -> None:  # the last update of a learn() call, before its logger goes
        self._record()

    def _record(self) -> None:
        values = getattr(self.model, "_logger", None) and self.logger.name_to_value
        if values and "train/explained_variance" in values:
            self.history.append(
                {
                    "steps": self.num_timesteps,
                    "explained_variance": float(values["train/explained_variance"]),
                    "value_loss": float(values.get("train/value_loss", float("nan"))),
                }
            )

    def _on_step(self) -> bool:
        return True

    def summary(self) -> dict[str, float | None]:
        if not self.history:
            return {"updates": 0, "mean": None, "last_quarter_mean": None}
        values = [h["explained_variance"] for h in self.history]
        tail = values[-max(1, len(values) // 4) :]
        return {
            "updates": len(values),
            "mean": float(np.mean(values)),
            "last_quarter_mean": float(np.mean(tail)),
        }


def write_bundle(
    model: MaskablePPO,
    config: TrainingConfig,
    path: Path,
    scores: EvaluationScores,
    extra: dict[str, Any] | None = None,
) -> Path:
    evaluation = scores.to_dict() | (extra or {})
    evaluation["actor_steps"] = max(0, model.num_timesteps - config.critic_warmup_steps)
    return save_bundle(
        model.policy,
        path,
        max_agvs=config.max_agvs,
        network=network(config),
        config=config.to_dict(),
        training_steps=model.num_timesteps,
        evaluation=evaluation,
    )


def network(config: TrainingConfig) -> dict[str, Any]:
    return {
        "hidden": config.ppo.hidden,
        "value_hidden": config.ppo.value_hidden,
        "critic_globals": config.ppo.critic_globals,
        "pooling": config.ppo.pooling,
    }


def phases(config: TrainingConfig) -> list[tuple[Any, int]]:
    """(generator, cumulative step count it trains until): the stages one after another, or
    one mixture of them all when ``mix_stages``."""
    ends = list(itertools.accumulate(stage_steps(config)))
    if config.mix_stages:
        mixture = StageMixture(
            tuple(stage_generator(s) for s in config.curriculum), tuple(s.share for s in config.curriculum)
        )
        return [(mixture, ends[-1])]
    return [(stage_generator(stage), until) for stage, until in zip(config.curriculum, ends, strict=True)]


def stage_env(config: TrainingConfig, generator: Any, index: int) -> Any:
    """Vectorised envs of one phase: one process per env when there are several."""
    # the class itself, not the registered id: env processes need not have imported `envs`
    return make_vec_env(
        ZoneOrderEnv,
        n_envs=config.n_envs,
        seed=config.seed + 1000 * index,
        env_kwargs={
            "instance": generator,
            "max_agvs": config.max_agvs,
            "window_penalty": config.window_penalty,
            "guard": config.guard,
            "reward": config.reward,
            "look_ahead": config.look_ahead,
        },
        vec_env_cls=SubprocVecEnv if config.n_envs > 1 else DummyVecEnv,
    )


def new_model(config: TrainingConfig, env: Any, output: Path) -> MaskablePPO:
    ppo = config.ppo
    return MaskablePPO(
        CandidateScoringPolicy,
        env,
        learning_rate=ppo.learning_rate,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        seed=config.seed,
        policy_kwargs={**network(config), "rule_prior": RULE_PRIOR_STRENGTH if ppo.rule_prior else 0.0},
        tensorboard_log=str(output / "tensorboard"),
        verbose=0,
    )


def stage_steps(config: TrainingConfig) -> list[int]:
    total_share = sum(stage.share for stage in config.curriculum)
    return [round(config.total_timesteps * stage.share / total_share) for stage in config.curriculum]


def train(
    config: TrainingConfig,
    *,
    resume: Path | None = None,
    progress_bar: bool = True,
    bundle: Path | None = None,
    on_evaluation: OnEvaluation | None = None,
) -> Path:
    """Run the whole curriculum; returns the path of the bundle with the best evaluation."""
    torch.set_num_threads(1)  # envs take the other cores; tiny networks gain nothing from more
    output = Path(config.output_dir)
    output.mkdir(parents=True, exist_ok=True)
    bundle = bundle or output / "policy.safetensors"
    (output / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    log: list[dict[str, Any]] = []
    keeper = EvaluateAndKeepBest(config, bundle, log, on_evaluation)
    checkpoints = CheckpointCallback(
        config.checkpoint_every_steps // config.n_envs or 1, str(output / "checkpoints"), name_prefix="ppo"
    )
    variance = ExplainedVariance()
    model: MaskablePPO | None = None
    started = time.perf_counter()
    # each phase trains until the cumulative step count it ends at (so a resume skips ahead)
    for index, (generator, until) in enumerate(phases(config)):
        env = stage_env(config, generator, index)
        if model is None and resume is not None:
            model = MaskablePPO.load(str(resume), env=env)
        elif model is None:
            model = new_model(config, env, output)
            if config.init_bundle:
                start_from_bundle(model, config.init_bundle)
                keeper.model = model
                scores = keeper.evaluate()
                log[-1]["start"] = config.init_bundle
                print(
                    f"start ({config.init_bundle}): held-out mean ratio {scores.mean_ratio:.4f}", flush=True
                )
            if config.imitation.instances:  # after the start: expert iteration labels with it
                imitate(model, config, keeper, log)
        else:
            model.set_env(env)
        for chunk_end, frozen in _chunks(model.num_timesteps, until, config.critic_warmup_steps):
            _freeze_actor(model, frozen)
            model.learn(
                chunk_end - model.num_timesteps,
                callback=CallbackList([keeper, checkpoints, variance]),
                progress_bar=progress_bar,
                reset_num_timesteps=False,
                tb_log_name=config.name,
            )
        _freeze_actor(model, False)
        env.close()
    if model is None:  # load_config refuses an empty curriculum; this guards direct callers
        raise ValueError("the curriculum has no stage")
    keeper.model = model
    keeper.evaluate_unless_scored()
    summary = variance.summary()
    (output / "evaluations.json").write_text(
        json.dumps(
            {
                "log": log,
                "seconds": time.perf_counter() - started,
                "explained_variance": summary,
                "explained_variance_history": variance.history,
            },
            indent=2,
        )
    )
    print(f"critic explained variance: {summary}", flush=True)
    return bundle


def _chunks(now: int, until: int, warmup: int) -> list[tuple[int, bool]]:
    """(end, actor frozen) pieces of the steps from ``now`` to ``until``."""
    pieces = []
    if now < min(until, warmup):
        pieces.append((min(until, warmup), True))
        now = min(until, warmup)
    if now < until:
        pieces.append((until, False))
    return pieces


@contextlib.contextmanager
def _cloned_parameters(model: MaskablePPO, trained: str) -> Iterator[None]:
    """Only the attention correction trains inside (``imitation.trained = "attention"``; Adam
    leaves a parameter without a gradient as it is), every parameter again after."""
    if trained == "all":
        yield
        return
    attention = {id(p) for p in model.policy.features_extractor.attention.parameters()}
    frozen = [p for p in model.policy.parameters() if id(p) not in attention and p.requires_grad]
    for parameter in frozen:
        parameter.requires_grad_(False)
    try:
        yield
    finally:
        for parameter in frozen:
            parameter.requires_grad_(True)


def _freeze_actor(model: MaskablePPO, frozen: bool) -> None:
    """Freeze (or free) everything but the critic's own layers: the shared AGV encoder and
    the candidate and wait scorers."""
    for parameter in model.policy.features_extractor.parameters():
        parameter.requires_grad_(not frozen)


def start_from_bundle(model: MaskablePPO, path: str) -> None:
    """Load a bundle's actor into ``model``; its critic is left freshly initialised, and a learned
    guard the bundle carries is left behind (it judged that network's choices, not the new one's:
    train one for the new bundle with training/learned_guard.py), as is a raw actor (another
    network: training/raw_actor.py gives the new bundle one)."""
    from safetensors.torch import load_file

    from agv_rl.policies.network import widened
    from agv_rl.policies.ppo import LEARNED_GUARD_PREFIX, RAW_ACTOR_PREFIX

    tensors = load_file(path)
    skipped = ("mlp_extractor.value_net", "value_net", LEARNED_GUARD_PREFIX, RAW_ACTOR_PREFIX)
    # a mean-pooled actor starts a mean_max network as the same policy (network.py)
    actor = widened(
        {k: v for k, v in tensors.items() if not k.startswith(skipped)}, model.policy.state_dict()
    )
    missing, unexpected = model.policy.load_state_dict(actor, strict=False)
    # pi_/vf_features_extractor are the shared features_extractor under other names
    allowed = ("mlp_extractor.value_net", "value_net", "pi_features_extractor", "vf_features_extractor")
    # new in a widened network (mean_max), or in one that attends (attention)
    allowed += ("features_extractor.candidate_embedding", "features_extractor.attention")
    if unexpected or any(not k.startswith(allowed) for k in missing):
        raise ValueError(f"{path}: not this network's actor (missing {missing}, unexpected {unexpected})")
