"""Typed experiment configs, read from TOML (``training/configs/*.toml``).

Every field has a documented default; unknown keys and wrong types are refused with the
field's dotted name, so a typo never silently trains something else.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from agv_rl.encoding import MAX_FLEET_AGVS
from agv_rl.errors import InputError
from agv_rl.generators import FAMILIES, Generator


@dataclass(frozen=True)
class Stage:
    """One curriculum stage: generated instances of one family and size range."""

    family: str = "line"  # "line" (the paper's 7-zone line), "factory" (random layouts), "loop" or "aisles"
    min_agvs: int = 2
    max_agvs: int = 8
    share: float = 1.0  # share of the training steps spent in this stage (of episodes if mixed)
    window_slack: float = -1.0  # >= 0: own windows per AGV (agv_rl/generators.py); < 0: FCFS-sized


@dataclass(frozen=True)
class PpoSettings:
    learning_rate: float = 3e-4
    n_steps: int = 512  # rollout length per env between updates
    batch_size: int = 256
    n_epochs: int = 5
    gamma: float = 1.0  # episodic and undiscounted: the return is minus the objective
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    hidden: int = 64  # width of the candidate scorer (see agv_rl/policies/network.py)
    value_hidden: int = 64
    critic_globals: bool = False  # the critic reads the global features too (network.py)
    # "mean_max": the context also holds maxima over the AGVs and candidates; "attention": each
    # candidate's score is corrected by attention to the other candidates and the AGVs
    pooling: str = "mean"
    # PPO samples its rollouts, and takes its updates' log-probabilities, from the network with
    # Smith's rule's prior at the strength ``ppo`` reads a bundle with (RULE_PRIOR_STRENGTH): the
    # distribution the shipped search draws from, not the network alone. The bundle is the
    # network alone, as always.
    rule_prior: bool = False


@dataclass(frozen=True)
class EvaluationSettings:
    every_steps: int = 20_000
    instances: tuple[str, ...] = ("paper-7agv", "paper-12agv", "paper-15agv", "paper-21agv")
    # generated validation instances (seeds apart from training and from the benchmarks),
    # scored against FCFS on the same instance: they judge keeping tight windows
    generated: int = 0
    generated_agvs: tuple[int, ...] = (20, 40)  # inclusive size range
    # how validation reads the network: "" = greedy under the training env's guard (``guard``,
    # ``look_ahead``), no prior; or a PPO proposer name ("ppo@autoguard", ...), read as
    # agv_rl.proposers reads a bundle (Smith's rule as the prior unless "ppo-alone"), best of
    # ``samples`` rollouts (the greedy one first) as ``--samples`` searches
    proposer: str = ""
    samples: int = 1


# who labels the imitation data (training/imitation.py, training/look_ahead_values.py)
EXPERTS = ("cpsat", "rollout", "guard_dagger", "look_ahead_values")
# what a DAgger state is cloned towards (training/dagger.py): "guard", the guarded policy's one
# action; "standing", every legal action the guard would let stand, weighted by the network
DAGGER_TARGETS = ("guard", "standing")
# what cloning trains: every actor parameter, or only an attention network's correction
# (agv_rl/policies/network.py CandidateAttention), so the start's scores stay as they were
CLONED_PARAMETERS = ("all", "attention")
# what expert "rollout"'s (and "look_ahead_values"') rollouts run under
EXPERT_GUARDS = ("guard", "lookguard", "autoguard", "fullguard")


@dataclass(frozen=True)
class ImitationSettings:
    """Behaviour cloning from CP-SAT solutions before PPO (see training/imitation.py)."""

    instances: int = 0  # generated instances solved by CP-SAT; 0 = no imitation
    time_limit: float = 2.0  # CP-SAT seconds per instance (1 worker each, n_envs in parallel)
    epochs: int = 10
    batch_size: int = 256
    # CP-SAT work units per solve as well (0 = none): with it the labels are the same under any
    # load, locally and on Ray
    deterministic_time: float = 0.0
    # "" = local processes; "local", "auto" or "ray://HOST:PORT": one Ray task a solve (expert
    # "cpsat") or a labelled instance (expert "look_ahead_values")
    ray: str = ""
    # "cpsat": CP-SAT's orders; "rollout": expert iteration, the labels are the choices of the
    # init_bundle policy's guarded best-of-``expert_samples`` rollout on the states it visits;
    # "guard_dagger": DAgger (training/dagger.py), the raw network's own rollouts (one greedy,
    # ``expert_samples - 1`` sampled, on ``instances`` new instances a round) labelled with the
    # first-come guard's verdict, pooled over ``dagger_iterations`` rounds of ``epochs`` each;
    # "look_ahead_values": on the states of the init_bundle policy's greedy rollout under
    # ``expert_guard``, every legal action valued by a look-ahead, cloned towards the best-valued
    # (training/look_ahead_values.py)
    expert: str = "cpsat"
    expert_samples: int = 8
    # expert "rollout": the guard its rollouts run under ("guard": the first-come guard;
    # "lookguard": the look-ahead guard, as ppo@lookguard runs; "autoguard": the auto guard, as
    # ppo runs; "fullguard": the full guard,
    # agv_rl/policies/full_guard.py) and the strength of Smith's rule
    # as a prior on the init_bundle's choices (0: the network alone; 4: as a guarded ``ppo``
    # reads it, agv_rl/policies/rule_prior.py). With a prior, cloning adds it to the network's
    # logits too: the network learns what the policy *with* the prior should choose
    expert_guard: str = "guard"
    expert_prior: float = 0.0
    # expert "look_ahead_values" (training/look_ahead_values.py): every legal action of the states
    # of the init_bundle's greedy rollout under ``expert_guard`` is valued by the best completion
    # after it, FCFS's or one of the first this many finishing rules' (0 to 5)
    value_finishers: int = 2
    dagger_iterations: int = 3
    dagger_beta: float = 0.0  # probability that a DAgger step carries out the label, not the raw choice
    # > 0: an overruled choice's label is the first of the network's next this many choices that
    # the guard lets stand (FCFS's if none), instead of FCFS's
    dagger_alternatives: int = 0
    # a label that stands is FCFS's choice all the same if, with every window cut by this share,
    # its FCFS completion would exceed them more than FCFS's own (training/dagger.py MarginCheck)
    dagger_window_margin: float = 0.0
    # "guard": each state's label is the guarded policy's action (above); "standing": the target
    # is the network's own distribution cut to the actions the guard lets stand there (FCFS's
    # always does) and renormalised, so cloning removes only the mass on choices the guard
    # would overrule and keeps the network's preferences among the rest
    dagger_target: str = "guard"
    # where DAgger rounds (and expert "rollout"'s rollouts) draw their instances (in turn, ``share``
    # unused); empty: the curriculum.
    # Unlike curriculum stages these may exceed max_agvs: a larger instance is encoded with a row
    # for every AGV and counts divided by its AGVs, as the bundle reads it at inference
    # (Encoder.for_instance), so the network is taught on the fleet sizes it will serve
    dagger_stages: tuple[Stage, ...] = ()
    trained: str = "all"  # one of CLONED_PARAMETERS; "attention" needs ppo.pooling = "attention"


@dataclass(frozen=True)
class TrainingConfig:
    name: str = "zone-order-ppo"
    seed: int = 0
    total_timesteps: int = 100_000
    n_envs: int = 2  # one per core
    max_agvs: int = 64
    window_penalty: float = 1.0  # reward per unit of window excess (see envs/zone_order.py)
    guard: bool = False  # train under the first-come guard (agv_rl/policies/guard.py)
    # with guard: the guard's fallback is the one-step look-ahead, not FCFS's choice (@lookguard,
    # envs/zone_order.py "Look-ahead guard"); validation rollouts run under the same guard
    look_ahead: bool = False
    reward: str = "objective"  # or "fcfs_gain": improvement over the standing FCFS completion
    mix_stages: bool = False  # draw every episode's stage by share, instead of stage after stage
    # start from this bundle's actor (e.g. the shipped behaviour-cloned one) instead of imitation;
    # its critic is dropped (it was fitted to another return) and refitted first:
    init_bundle: str = ""
    critic_warmup_steps: int = 0  # PPO steps with the actor frozen, so the critic catches up
    output_dir: str = "runs/zone-order-ppo"
    checkpoint_every_steps: int = 20_000
    curriculum: tuple[Stage, ...] = (Stage(),)
    ppo: PpoSettings = field(default_factory=PpoSettings)
    imitation: ImitationSettings = field(default_factory=ImitationSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)

    def to_dict(self) -> dict[str, Any]:
        return _to_plain(self)


def stage_generator(stage: Stage) -> Generator:
    """The instance generator of a curriculum stage (its family, sizes and windows)."""
    slack = stage.window_slack if stage.window_slack >= 0 else None
    return Generator(stage.family, (stage.min_agvs, stage.max_agvs), window_slack=slack)


def load_config(path: str | Path) -> TrainingConfig:
    """Read and check a TOML config; raises InputError naming the offending field."""
    config = build_table(TrainingConfig, read_toml(path))
    _check(config)
    return config


def read_toml(path: str | Path) -> dict[str, Any]:
    """A ``--config`` file's tables; InputError for a missing or malformed file."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("--config", str(path), "no such file") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError("--config", str(path), f"malformed TOML: {error}") from None


def build_table(kind: type, data: Any) -> Any:
    """The dataclass ``kind`` from a TOML table, every field typed (InputError naming the field)."""
    return _build(kind, data, "")


def config_from_dict(data: dict[str, Any]) -> TrainingConfig:
    config = _build(TrainingConfig, data, "")
    _check(config)
    return config


def _build(kind: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise InputError(where or "config", data, "must be a table")
    hints = get_type_hints(kind)
    known = {f.name for f in fields(kind)}
    for key in data:
        if key not in known:
            raise InputError(f"{where}{key}", data[key], f"unknown key; known: {', '.join(sorted(known))}")
    values = {key: _value(hints[key], data[key], f"{where}{key}") for key in data}
    return kind(**values)


def _value(hint: Any, value: Any, where: str) -> Any:
    origin = get_origin(hint)
    if is_dataclass(hint):
        return _build(hint, value, where + ".")
    if origin is tuple:
        item = get_args(hint)[0]
        if not isinstance(value, list):
            raise InputError(where, value, "must be a list")
        return tuple(_value(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if hint in (int, str, bool) and type(value) is hint:
        return value
    raise InputError(where, value, f"must be of type {getattr(hint, '__name__', hint)}")


def _check_validation_proposer(name: str) -> None:
    """``name`` must read the network being trained: ppo or ppo-alone (a guard suffix or none), no path."""
    from agv_rl.proposers import ProposerSpec

    try:
        parsed = ProposerSpec.parse(name)
    except InputError as error:
        raise InputError("evaluation.proposer", name, error.problem) from None
    if parsed.source not in ("ppo", "ppo-alone") or parsed.policy_guard == "learned":
        raise InputError(
            "evaluation.proposer",
            name,
            "must read the network being trained: ppo or ppo-alone, optionally with a guard suffix "
            "other than @learnedguard",
        )


def _check(config: TrainingConfig) -> None:
    positive = {
        "total_timesteps": config.total_timesteps,
        "n_envs": config.n_envs,
        "checkpoint_every_steps": config.checkpoint_every_steps,
        "ppo.n_steps": config.ppo.n_steps,
        "ppo.batch_size": config.ppo.batch_size,
        "ppo.n_epochs": config.ppo.n_epochs,
        "evaluation.every_steps": config.evaluation.every_steps,
    }
    for name, value in positive.items():
        if value < 1:
            raise InputError(name, value, "must be at least 1")
    if not 2 <= config.max_agvs <= 512:
        raise InputError("max_agvs", config.max_agvs, "must lie between 2 and 512")
    if not config.curriculum:
        raise InputError("curriculum", [], "needs at least one stage")
    for i, stage in enumerate(config.curriculum):
        where = f"curriculum[{i}]"
        _check_stage(stage, where, config.max_agvs, f"max_agvs of the env ({config.max_agvs})")
        if stage.share <= 0:
            raise InputError(f"{where}.share", stage.share, "must be > 0")
    if config.look_ahead and not config.guard:
        raise InputError("look_ahead", True, "needs guard = true: it is the guard's fallback")
    if config.imitation.instances < 0 or config.imitation.epochs < 0:
        raise InputError("imitation", config.imitation, "instances and epochs must be >= 0")
    if config.imitation.expert not in EXPERTS:
        raise InputError("imitation.expert", config.imitation.expert, f"must be one of {', '.join(EXPERTS)}")
    if config.imitation.dagger_iterations < 1:
        rounds = config.imitation.dagger_iterations
        raise InputError("imitation.dagger_iterations", rounds, "must be at least 1")
    for i, stage in enumerate(config.imitation.dagger_stages):
        _check_stage(stage, f"imitation.dagger_stages[{i}]", MAX_FLEET_AGVS, str(MAX_FLEET_AGVS))
    if config.imitation.dagger_target not in DAGGER_TARGETS:
        target = config.imitation.dagger_target
        raise InputError("imitation.dagger_target", target, f"must be one of {', '.join(DAGGER_TARGETS)}")
    if config.imitation.dagger_alternatives < 0:
        alternatives = config.imitation.dagger_alternatives
        raise InputError("imitation.dagger_alternatives", alternatives, "must be >= 0")
    if not 0 <= config.imitation.dagger_window_margin < 1:
        margin = config.imitation.dagger_window_margin
        raise InputError("imitation.dagger_window_margin", margin, "must lie in [0, 1)")
    if not 0 <= config.imitation.dagger_beta <= 1:
        raise InputError("imitation.dagger_beta", config.imitation.dagger_beta, "must lie between 0 and 1")
    if config.imitation.expert in ("rollout", "look_ahead_values") and not config.init_bundle:
        expert = config.imitation.expert
        raise InputError("imitation.expert", expert, "needs init_bundle: the policy whose rollouts label")
    if not 0 <= config.imitation.value_finishers <= 5:
        finishers = config.imitation.value_finishers
        raise InputError("imitation.value_finishers", finishers, "must lie between 0 and 5")
    if config.imitation.expert_guard not in EXPERT_GUARDS:
        guard = config.imitation.expert_guard
        raise InputError("imitation.expert_guard", guard, f"must be one of {', '.join(EXPERT_GUARDS)}")
    if config.imitation.expert_prior < 0:
        raise InputError("imitation.expert_prior", config.imitation.expert_prior, "must be >= 0")
    if config.imitation.expert_samples < 1:
        raise InputError("imitation.expert_samples", config.imitation.expert_samples, "must be at least 1")
    if config.imitation.time_limit <= 0:
        raise InputError("imitation.time_limit", config.imitation.time_limit, "must be > 0")
    if config.imitation.deterministic_time < 0:
        raise InputError("imitation.deterministic_time", config.imitation.deterministic_time, "must be >= 0")
    evaluation = config.evaluation
    if evaluation.generated < 0:
        raise InputError("evaluation.generated", evaluation.generated, "must be >= 0")
    if (
        len(evaluation.generated_agvs) != 2
        or not 1 <= evaluation.generated_agvs[0] <= (evaluation.generated_agvs[1]) <= config.max_agvs
    ):
        raise InputError(
            "evaluation.generated_agvs",
            list(evaluation.generated_agvs),
            f"must be [low, high] with 1 <= low <= high <= max_agvs ({config.max_agvs})",
        )
    if evaluation.samples < 1:
        raise InputError("evaluation.samples", evaluation.samples, "must be at least 1")
    if evaluation.proposer:
        _check_validation_proposer(evaluation.proposer)
    elif evaluation.samples > 1:
        raise InputError("evaluation.samples", evaluation.samples, "needs evaluation.proposer")
    if config.reward not in ("objective", "fcfs_gain"):
        raise InputError("reward", config.reward, "must be 'objective' or 'fcfs_gain'")
    if config.critic_warmup_steps < 0:
        raise InputError("critic_warmup_steps", config.critic_warmup_steps, "must be >= 0")
    if config.init_bundle and not Path(config.init_bundle).is_file():
        raise InputError("init_bundle", config.init_bundle, "no such policy bundle")
    if config.window_penalty < 0:
        raise InputError("window_penalty", config.window_penalty, "must be >= 0")
    if config.ppo.learning_rate <= 0:
        raise InputError("ppo.learning_rate", config.ppo.learning_rate, "must be > 0")
    from agv_rl.policies.network import POOLINGS

    if config.ppo.pooling not in POOLINGS:
        raise InputError("ppo.pooling", config.ppo.pooling, f"must be one of {', '.join(POOLINGS)}")
    trained = config.imitation.trained
    if trained not in CLONED_PARAMETERS:
        raise InputError("imitation.trained", trained, f"must be one of {', '.join(CLONED_PARAMETERS)}")
    if trained == "attention" and config.ppo.pooling != "attention":
        raise InputError("imitation.trained", trained, 'needs ppo.pooling = "attention"')
    if trained != "all" and config.imitation.expert == "guard_dagger":  # its rounds clone every weight
        raise InputError("imitation.trained", trained, 'is for cloning, not for expert "guard_dagger"')


def _check_stage(stage: Stage, where: str, most: int, most_text: str) -> None:
    if stage.family not in FAMILIES:
        raise InputError(f"{where}.family", stage.family, f"must be one of {', '.join(FAMILIES)}")
    if not 1 <= stage.min_agvs <= stage.max_agvs <= most:
        needs = f"needs 1 <= min_agvs <= max_agvs <= {most_text}"
        raise InputError(f"{where}.max_agvs", stage.max_agvs, needs)


def _to_plain(value: Any) -> Any:
    if is_dataclass(value):
        return {f.name: _to_plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    return value
