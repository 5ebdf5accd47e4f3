"""DAgger on the first-come guard: teach the raw network what the guarded policy would do.

The shipped network is trained with the first-come guard in the loop (agv_rl/policies/guard.py),
so it is never taught to keep windows itself: a choice the guard overrules costs it nothing.
Raw, it breaks a window on most held-out instances with windows not tuned to first come, first
served. Here (``imitation.expert = "guard_dagger"``) the *raw* network is rolled out, greedy and
sampled, on generated training instances, and every state it visits is labelled with the action
the *guarded* policy would carry out there: the network's own choice if the guard lets it stand
(its FCFS completion is at least as good as the standing one, the FCFS completion from that
state), else FCFS's choice, action 0. The rollout itself carries on with the raw choice (with
probability ``dagger_beta`` with the label instead), so the states are the learner's own, those
where its mistakes lead, which the guarded rollouts of expert iteration never visit (DAgger,
Ross, Gordon and Bagnell 2011). The labels of ``dagger_iterations`` rounds are pooled, each round
rolling out the network cloned on the pool so far.

Why the standing completion is resynchronised. Along a guarded rollout the guard's standing
completion is always the FCFS completion of the current state (a choice that stands becomes it,
and FCFS's own choice does not change it). Carrying out an overruled raw choice leaves that
trajectory, so the standing completion is then recomputed from the new state: each label is
exactly what a fresh :class:`FirstComeGuard` at that state returns for the raw choice.

Standing targets (``imitation.dagger_target = "standing"``). A hard label teaches FCFS's choice
wherever the network's is overruled, and the runs of training/configs/dagger-guard*.toml lost
guarded quality as the raw network learned to keep windows. Instead, every legal action of the
state is vetted against the state's standing completion (FCFS's choice always stands), and the
target is the network's own distribution there, cut to the actions that stand and renormalised:
cloning then removes only the probability the guard would refuse, and the network's order
among the choices that stand, the ranked guard's material, is kept.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.instance import Instance
from agv_rl.policies.base import Policy, _choose, ranked_by_probability
from agv_rl.policies.guard import (
    FIRST_COME,
    TOLERANCE,
    FirstComeGuard,
    Outcome,
    _finish_within,
    finish_first_come,
)
from training.config import TrainingConfig, stage_generator

ROW_BUCKET = 32  # a larger instance's rows are rounded up to this, so labels stack in few shapes
DAGGER_SEED = 6_000_000  # instance seeds of the DAgger rounds (validation: 20_000_000 on)
ROUND_SEEDS = 10_000  # seeds per round, so that no two rounds share an instance


@dataclass(frozen=True)
class LabelledRollout:
    """One raw rollout: the observation and guarded label of every state it visited."""

    observations: dict[str, np.ndarray]
    labels: np.ndarray  # what the guarded greedy policy carries out in that state
    raw: np.ndarray  # the network's greedy choice there
    followed: np.ndarray  # what the rollout carried out: the raw choice (greedy or sampled), or
    # with probability beta the label
    window_excess: float  # of the rollout's own timetable (0: every window kept)
    # with standing targets: per state, the network's distribution cut to the actions that stand
    targets: np.ndarray | None = None

    @property
    def overruled(self) -> int:
        return int(np.sum(self.labels != self.raw))


def label_rollout(
    policy: Policy,
    instance: Instance,
    encoder: Encoder,
    *,
    rng: np.random.Generator | None = None,
    beta: float = 0.0,
    beta_rng: np.random.Generator | None = None,
    alternatives: int = 0,
    standing_targets: bool = False,
    window_margin: float = 0.0,
) -> LabelledRollout:
    """Roll ``policy`` out raw (greedy, or sampled with ``rng``) and label each state it visits
    with the guarded greedy policy's action; with probability ``beta`` a step follows the label.

    A sampled rollout only picks the states: its label is still the guard's verdict on the
    network's greedy choice, not on the sample (a sampled choice that happens to stand would
    teach the network its own noise). With ``alternatives`` the label of an overruled choice is
    instead the first of the network's next ``alternatives`` choices that the guard lets stand
    (FCFS's if none does): what a guard that tries the runner-up before FCFS would carry out.
    With ``standing_targets`` each state also gets its standing target (module docstring).
    With ``window_margin`` a label that stands is FCFS's choice all the same where it leaves
    less room than that (:class:`MarginCheck`)."""
    process = DispatchProcess(instance)
    guard = FirstComeGuard(process, encoder)
    margin = MarginCheck(instance, window_margin) if window_margin > 0 else None
    rows: list[dict[str, np.ndarray]] = []
    labels, raws, followed, targets = [], [], [], []
    while not process.done:
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        choice, probabilities = _choose(policy, observation, mask, rng)
        raw = choice if probabilities is None else int(np.argmax(probabilities))  # greedy
        if standing_targets:  # before guarded_label, which may move the standing completion on
            targets.append(standing_target(guard, process, mask, probabilities))
        # the standing completion is this state's (see the module's docstring)
        label = guarded_label(guard, process, raw, probabilities, alternatives)
        if margin is not None and label != FIRST_COME and margin.breaks(label, encoder):
            label = FIRST_COME
        step = label if beta > 0 and beta_rng is not None and beta_rng.random() < beta else choice
        encoder.apply(process, step)
        if margin is not None:
            margin.follow(step, encoder)
        if step != label:  # off the guarded trajectory: its FCFS completion is the new standing
            guard.standing = finish_first_come(process)
        rows.append(observation)
        labels.append(label)
        raws.append(raw)
        followed.append(step)
    observations = {key: np.stack([row[key] for row in rows]) for key in rows[0]}
    as_array = lambda values: np.array(values, dtype=np.int64)  # noqa: E731
    return LabelledRollout(
        observations,
        as_array(labels),
        as_array(raws),
        as_array(followed),
        process.window_excess,
        np.stack(targets) if standing_targets else None,
    )


class MarginCheck:
    """Does a choice leave room to spare? The same rollout on the instance with every window cut
    by ``margin`` (:func:`agv_rl.generators.tightened_windows`; FCFS still keeps them there), and
    the window excess of the FCFS completion from its current state: a choice breaks the margin if
    the FCFS completion after it exceeds the cut windows by more than that.

    Why. A raw network that imitates the guard exactly keeps every window, but one that imitates
    it nearly errs at the guard's boundary, and raw nothing catches the error: DAgger's raw
    networks kept every window on 84 to 88 of 100 selection instances, however many rounds
    (training/configs/dagger-large-*.toml). Labels with room to spare put that boundary inside
    the windows (``imitation.dagger_window_margin``)."""

    def __init__(self, instance: Instance, margin: float) -> None:
        from agv_rl.generators import tightened_windows

        self.process = DispatchProcess(tightened_windows(instance, margin))
        self.standing = finish_first_come(self.process).window_excess
        self._checked: tuple[int, float] | None = None  # the last action breaks() ran to its end

    def breaks(self, action: int, encoder: Encoder) -> bool:
        """Whether ``action``'s FCFS completion exceeds the tightened windows more than FCFS's own."""
        outcome = _finish_within(self.process, action, Outcome(self.standing, math.inf), encoder)
        # with no objective limit a completion that keeps up with the standing one runs to its end
        self._checked = None if outcome is None else (action, outcome.window_excess)
        return outcome is None or outcome.window_excess > self.standing + TOLERANCE

    def follow(self, action: int, encoder: Encoder) -> None:
        """Carry out what the rollout carried out; FCFS's own choice keeps the standing completion,
        and an action just checked has its completion already."""
        checked, self._checked = self._checked, None
        encoder.apply(self.process, action)
        if action == FIRST_COME:
            return
        if checked is not None and checked[0] == action:
            self.standing = checked[1]
        else:
            self.standing = finish_first_come(self.process).window_excess


def standing_actions(guard: FirstComeGuard, process: DispatchProcess, mask: np.ndarray) -> np.ndarray:
    """Which legal actions the guard would let stand in this state: those whose FCFS completion
    is at least as good as the standing one (FCFS's own choice always), each vetted against the
    same standing completion, which is left as it was."""
    stands = np.zeros(len(mask), dtype=bool)
    for action in np.flatnonzero(mask):
        stands[action] = guard.would_stand(process, int(action))
    return stands


def standing_target(
    guard: FirstComeGuard,
    process: DispatchProcess,
    mask: np.ndarray,
    probabilities: np.ndarray | None,
) -> np.ndarray:
    """The network's distribution cut to the actions that stand, renormalised (uniform over them
    for a policy without probabilities); FCFS's choice alone if the network gives the others
    no probability at all."""
    stands = standing_actions(guard, process, mask)
    weights = np.where(stands, 1.0 if probabilities is None else probabilities, 0.0)
    if weights.sum() <= 0:
        weights = np.zeros(len(mask))
        weights[FIRST_COME] = 1.0
    return (weights / weights.sum()).astype(np.float32)


def guarded_label(
    guard: FirstComeGuard,
    process: DispatchProcess,
    raw: int,
    probabilities: np.ndarray | None,
    alternatives: int,
) -> int:
    """The guard's verdict on ``raw``; if it is overruled and ``alternatives`` > 0, the first of
    the network's next-ranked legal choices that stands (FCFS's choice, action 0, if none does):
    what the ranked guard (``@rankguard``) carries out."""
    if alternatives == 0 or probabilities is None or raw == FIRST_COME:
        return guard.vet(process, raw)
    return guard.vet_ranked(process, ranked_by_probability(raw, probabilities), alternatives)


def labelling_encoder(instance: Instance, trained_agvs: int, counts: str = "rows") -> Encoder:
    """How the bundle reads ``instance`` at inference (:meth:`Encoder.for_instance`: a row for
    every AGV, counts divided by the AGVs), with a larger instance's rows rounded up to a
    multiple of ROW_BUCKET. Padding rows change no score (agv_rl/policies/network.py), so the
    labels are those of inference, and the labels of many sizes stack into few arrays. (The
    DAgger runs kept in training/configs/dagger-large*.toml divided counts by ``trained_agvs``,
    as inference did then; ``counts="trained"`` still does, as the learned guard reads them.)"""
    agvs = len(instance.agvs)
    if agvs <= trained_agvs:
        return Encoder(trained_agvs)
    return Encoder(
        -(-agvs // ROW_BUCKET) * ROW_BUCKET, scale_agvs=trained_agvs if counts == "trained" else agvs
    )


def round_instances(config: TrainingConfig, round_index: int) -> list[Instance]:
    """The training instances of one round: the stages of ``imitation.dagger_stages`` (else the
    curriculum's) in turn, own seeds (never the loop family unless the config trains on it,
    never the validation seeds)."""
    base = DAGGER_SEED + config.seed * 100_000 + round_index * ROUND_SEEDS
    stages = config.imitation.dagger_stages or config.curriculum
    return [
        stage_generator(stages[index % len(stages)])(base + index)
        for index in range(config.imitation.instances)
    ]


def _label_job(job: tuple[str, Instance, int, int, float, int, bool, float, int]) -> list[LabelledRollout]:
    """All rollouts of one instance: one greedy, then ``samples - 1`` sampled."""
    import torch

    from agv_rl.policies.ppo import load_bundle

    torch.set_num_threads(1)
    bundle, instance, max_agvs, samples, beta, alternatives, standing, margin, seed = job
    policy = load_bundle(bundle)
    encoder = labelling_encoder(instance, max_agvs)
    rng = np.random.default_rng(seed)
    beta_rng = np.random.default_rng([seed, 1])
    options = {
        "beta": beta,
        "beta_rng": beta_rng,
        "alternatives": alternatives,
        "standing_targets": standing,
        "window_margin": margin,
    }
    rollouts = [label_rollout(policy, instance, encoder, **options)]
    for _ in range(samples - 1):
        rollouts.append(label_rollout(policy, instance, encoder, rng=rng, **options))
    return rollouts


def collect_round(config: TrainingConfig, bundle: Path, round_index: int) -> list[LabelledRollout]:
    """One round's labelled rollouts of the network in ``bundle`` (n_envs worker processes)."""
    settings = config.imitation
    jobs = [
        (
            str(bundle),
            instance,
            config.max_agvs,
            settings.expert_samples,
            settings.dagger_beta,
            settings.dagger_alternatives,
            settings.dagger_target == "standing",
            settings.dagger_window_margin,
            seed,
        )
        for seed, instance in enumerate(round_instances(config, round_index), start=config.seed * 1000)
    ]
    with ProcessPoolExecutor(max_workers=config.n_envs) as pool:
        return [rollout for rollouts in pool.map(_label_job, jobs) for rollout in rollouts]


def pooled(rollouts: list[LabelledRollout]) -> list[Any]:
    """The labels of ``rollouts`` as imitation.Demonstrations (observation -> guarded action),
    one per row count of their observations (one only, unless dagger_stages exceed max_agvs)."""
    from training.imitation import Demonstrations, pooled_by_rows

    return pooled_by_rows([Demonstrations(r.observations, r.labels, 1, r.targets) for r in rollouts])


def round_stats(rollouts: list[LabelledRollout]) -> dict[str, Any]:
    decisions = sum(len(r.labels) for r in rollouts)
    return {
        "rollouts": len(rollouts),
        "decisions": decisions,
        "overruled": sum(r.overruled for r in rollouts),
        "windows_kept": sum(r.window_excess == 0 for r in rollouts),
    }


def raw_windows_kept(model: Any, config: TrainingConfig, validation: list) -> int:
    """On how many validation instances the raw greedy network keeps every window."""
    from training.train import raw_config, score_policy

    scores = score_policy(model, raw_config(config), model.num_timesteps, validation)
    return sum(ratio is not None for ratio in scores.ratios.values())


def run(model: Any, config: TrainingConfig, keeper: Any, log: list[dict[str, Any]]) -> None:
    """The DAgger rounds: roll out, label, pool, clone; each round's network scored (guarded
    validation ratio and raw window keeping) and written as ``dagger-N.safetensors``."""
    from training.imitation import clone
    from training.train import write_bundle

    settings = config.imitation
    output = Path(config.output_dir)
    if keeper.validation is None:  # no start was scored (no init_bundle)
        keeper.model = model
        keeper.evaluate()
    kept = raw_windows_kept(model, config, keeper.validation)
    log[-1]["raw_windows_kept"] = kept
    start = output / "dagger-0.safetensors"
    write_bundle(model, config, start, keeper.best, {"raw_windows_kept": kept, "dagger_round": 0})
    print(f"start: raw greedy keeps every window on {kept}/{len(keeper.validation)} validation instances")
    pool: list[LabelledRollout] = []
    current = start
    for index in range(settings.dagger_iterations):
        fresh = collect_round(config, current, index)
        pool += fresh
        stats = round_stats(fresh)
        print(f"dagger round {index + 1}: {stats}", flush=True)
        losses = clone(
            model.policy,
            pooled(pool),
            epochs=settings.epochs,
            batch_size=settings.batch_size,
            seed=config.seed + index,
        )
        keeper.model = model
        scores = keeper.evaluate()
        kept = raw_windows_kept(model, config, keeper.validation)
        log[-1].update(
            {"dagger_round": index + 1, "rollouts": stats, "losses": losses, "raw_windows_kept": kept}
        )
        current = output / f"dagger-{index + 1}.safetensors"
        write_bundle(model, config, current, scores, {"raw_windows_kept": kept, "dagger_round": index + 1})
        print(
            f"dagger round {index + 1}: guarded validation mean ratio {scores.mean_ratio:.4f}, raw greedy "
            f"keeps every window on {kept}/{len(keeper.validation)}",
            flush=True,
        )
