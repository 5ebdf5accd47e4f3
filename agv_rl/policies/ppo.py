"""PPO policy bundles: weights plus the metadata that says what they were trained for.

A bundle is one ``.safetensors`` file (no pickles): the tensors of the policy network and, in
the file's metadata, the bundle format, the environment id, the observation spec (array
shapes and feature names), ``max_agvs``, the network settings, the training config, the
number of training steps and the evaluation scores. Loading refuses a bundle whose
observation spec differs from the current environment's, with a message saying what differs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agv_rl.encoding import AGV_FEATURES, CANDIDATE_FEATURES, GLOBAL_FEATURES, Encoder
from agv_rl.errors import AgvRlError, InputError, MissingDependency
from agv_rl.policies.blas import limit_blas_threads

BUNDLE_FORMAT = "agv-rl-policy/1"
ENV_ID = "agv_rl/ZoneOrder-v0"
BUNDLED_NAME = "zone-order-ppo.safetensors"
_NETWORK_INPUTS = ("agvs", "candidates", "globals")  # what CandidateSetEncoder reads


class IncompatibleBundle(AgvRlError):
    """A policy bundle made for another environment or observation spec."""


def observation_spec(max_agvs: int) -> dict[str, Any]:
    """What a policy's inputs mean: shapes and feature names, in order."""
    return {
        "agvs": [max_agvs, len(AGV_FEATURES)],
        "candidates": [max_agvs, len(CANDIDATE_FEATURES)],
        "globals": [len(GLOBAL_FEATURES)],
        "actions": max_agvs + 1,
        "agv_features": list(AGV_FEATURES),
        "candidate_features": list(CANDIDATE_FEATURES),
        "global_features": list(GLOBAL_FEATURES),
    }


def bundled_policy_path() -> Path:
    return Path(str(resources.files("agv_rl").joinpath("data", "policies", BUNDLED_NAME)))


def _torch() -> Any:
    try:
        import torch
    except ImportError:
        raise MissingDependency("torch", "rl") from None
    return torch


def save_bundle(
    policy: Any,
    path: str | Path,
    *,
    max_agvs: int,
    network: Mapping[str, Any],
    config: Mapping[str, Any],
    training_steps: int,
    evaluation: Mapping[str, Any],
) -> Path:
    """Write ``policy`` (an SB3 policy module) and its metadata to ``path``."""
    from safetensors.torch import save_model

    metadata = {
        "format": BUNDLE_FORMAT,
        "env_id": ENV_ID,
        "observation_spec": json.dumps(observation_spec(max_agvs)),
        "max_agvs": str(max_agvs),
        "network": json.dumps(dict(network)),
        "config": json.dumps(dict(config)),
        "training_steps": str(training_steps),
        "evaluation": json.dumps(dict(evaluation)),
    }
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    save_model(policy, str(target), metadata=metadata)
    return target


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The bundle's metadata, decoded; raises IncompatibleBundle for a non-bundle file."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as handle:
            raw = handle.metadata() or {}
    except FileNotFoundError:
        raise InputError("policy", str(path), "no such policy bundle") from None
    except Exception as error:  # safetensors raises its own error types for a broken file
        raise IncompatibleBundle(f"{path}: not a policy bundle ({error})") from None
    if raw.get("format") != BUNDLE_FORMAT:
        raise IncompatibleBundle(f"{path}: format {raw.get('format')!r}, expected {BUNDLE_FORMAT!r}")
    decoded: dict[str, Any] = dict(raw)
    for key in ("observation_spec", "network", "config", "evaluation"):
        decoded[key] = json.loads(raw.get(key, "{}"))
    decoded["max_agvs"] = int(raw["max_agvs"])
    decoded["training_steps"] = int(raw.get("training_steps", 0))
    return decoded


def check_compatible(metadata: Mapping[str, Any], path: str | Path) -> None:
    if metadata.get("env_id") != ENV_ID:
        raise IncompatibleBundle(f"{path}: trained on {metadata.get('env_id')!r}, not {ENV_ID!r}")
    expected = observation_spec(metadata["max_agvs"])
    found = metadata["observation_spec"]
    for key, value in expected.items():
        if found.get(key) != value:
            raise IncompatibleBundle(
                f"{path}: its observation '{key}' is {found.get(key)!r} but this agv-rl's is "
                f"{value!r}; retrain it with 'agv-rl train'"
            )


@dataclass
class PpoPolicy:
    """A loaded bundle: SB3's ``predict`` plus the action probabilities of a decision."""

    network: Any  # CandidateScoringPolicy
    metadata: Mapping[str, Any]
    path: str
    # agv_rl.policies.learned_guard.LearnedGuardHead when the bundle carries one, and the logit
    # above which it lets an action stand
    learned_guard: Any = None
    learned_guard_threshold: float = 0.0
    # the network ppo@raw runs when the bundle carries one (trained to keep windows with no
    # look-ahead, README "Where learning helps"); every guarded use reads ``network``
    raw_actor: PpoPolicy | None = None
    # how much more likely FCFS's choice (action 0) is made than the network says: a raw actor's
    # prior (:func:`save_raw_actor`), 1 elsewhere
    first_come_weight: float = 1.0
    # numpy_scorer()'s cache: (the network, its scorer's parameters), and (their versions, the
    # scorer built from them)
    _scored_parameters: Any = field(default=None, init=False, repr=False, compare=False)
    _scorer: Any = field(default=None, init=False, repr=False, compare=False)

    @property
    def max_agvs(self) -> int:
        return int(self.metadata["max_agvs"])

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        if self.first_come_weight != 1.0:  # SB3's predict knows no prior
            from agv_rl.policies.base import most_probable

            if not deterministic:
                raise ValueError("a policy with a first-come weight samples through probabilities()")
            return most_probable(self, observation, action_masks), state
        return self.network.predict(
            observation, state, episode_start, deterministic, action_masks=action_masks
        )

    def probabilities(
        self, observation: Mapping[str, np.ndarray], mask: np.ndarray, *, learned_guard: bool = False
    ) -> np.ndarray:
        """The policy's distribution over the legal actions of one observation; with
        ``learned_guard``, over those its learned guard lets stand
        (:mod:`agv_rl.policies.learned_guard`).

        The network's actor output is the logits themselves (see network.py), so this is one
        forward pass and a masked softmax, without SB3's distribution machinery.
        """
        if learned_guard:
            self.require_learned_guard()
        legal = mask.astype(bool)
        scorer = None if learned_guard else self.numpy_scorer()
        if scorer is not None:
            found = _candidate_count(observation)
            scores = scorer.scores(
                observation["agvs"], observation["candidates"][:found], observation["globals"]
            )
        else:
            with _torch().inference_mode():
                candidates, features, found = self._features(observation)
                scores = self.network.mlp_extractor.forward_actor(features).numpy().reshape(-1)
                if learned_guard:
                    legal = self._learned_stands(candidates, features, found, legal)
        logits = np.full(legal.shape, -np.inf, dtype=scores.dtype)
        logits[:found] = scores[:found]
        logits[-1] = scores[found]  # the wait score follows the candidates'
        if self.first_come_weight != 1.0 and legal[0]:
            logits[0] += np.log(self.first_come_weight)
        return masked_softmax(logits, legal)

    def numpy_scorer(self) -> Any:
        """The network's scorer in numpy (:mod:`agv_rl.policies.numpy_scorer`), rebuilt whenever
        the network or its weights changed since the last call (a training loop may step them,
        or swap the network); None for a pooling it does not cover (torch runs instead)."""
        network = self.network
        if self._scored_parameters is None or self._scored_parameters[0] is not network:
            self._scored_parameters = (network, tuple(network.pi_features_extractor.parameters()))
            self._scorer = None
        # every in-place change of a tensor (an optimizer step, load_state_dict) bumps _version
        versions = tuple(tensor._version for tensor in self._scored_parameters[1])
        if self._scorer is None or self._scorer[0] != versions:
            from agv_rl.policies.numpy_scorer import NumpyScorer

            self._scorer = (versions, NumpyScorer.of(network))
        return self._scorer[1]

    def context(self, observation: Mapping[str, np.ndarray]) -> np.ndarray:
        """What the candidate scorer (and the learned guard) reads besides each candidate's row:
        the pooled AGV embedding and the global features."""
        with _torch().inference_mode():
            _, features, _ = self._features(observation)
            return self._context_of(features)[0].numpy().copy()

    def require_learned_guard(self) -> None:
        """Raise InputError, naming the bundle, when it carries no learned guard."""
        if self.learned_guard is None:
            problem = "has no learned guard for @learnedguard (train one: python -m training.learned_guard)"
            raise InputError("policy", self.path, problem)

    def _features(self, observation: Mapping[str, np.ndarray]) -> tuple[Any, Any, int]:
        """The real candidates' rows as a tensor, the features extractor's output and how many
        candidates there are (call under inference mode)."""
        torch = _torch()
        # The candidates are the first rows, in action order (column 0 is "present"), and the
        # network scores each row on its own (network.py): the padding rows below them are masked
        # out whatever their score, so only the real candidates go through it (at 200 AGVs, a
        # handful of 200 rows). A guard may mask some candidates too; they are scored all the same.
        found = _candidate_count(observation)
        inputs = dict(observation, candidates=observation["candidates"][:found])
        # straight to the features extractor: SB3's preprocessing only casts these float32
        # tables to float32, and the extractor does not read the action mask
        tensors = {key: torch.from_numpy(inputs[key])[None] for key in _NETWORK_INPUTS}
        return tensors["candidates"], self.network.pi_features_extractor(tensors), found

    def _context_of(self, features: Any) -> Any:
        return features[..., -self.network.mlp_extractor.context :]

    def _learned_stands(self, candidates: Any, features: Any, found: int, legal: np.ndarray) -> np.ndarray:
        from agv_rl.policies.learned_guard import stands

        logits = self.learned_guard(candidates, self._context_of(features)).numpy().reshape(-1)
        return stands(logits, found, legal, self.learned_guard_threshold)


def _candidate_count(observation: Mapping[str, np.ndarray]) -> int:
    """How many real candidates an observation has: its first rows, column 0 "present"."""
    return int(np.count_nonzero(observation["candidates"][:, 0]))


def masked_softmax(logits: np.ndarray, legal: np.ndarray) -> np.ndarray:
    shifted = np.where(legal, logits - logits[legal].max(), -np.inf)
    weights = np.exp(shifted)
    return weights / weights.sum()


def load_bundle(path: str | Path | None = None) -> PpoPolicy:
    """Load a bundle (the shipped one when ``path`` is None) after checking compatibility."""
    torch = _torch()

    target = Path(path) if path is not None else bundled_policy_path()
    if not target.is_file():
        raise InputError("policy", str(target), "no such policy bundle")
    metadata = read_metadata(target)
    check_compatible(metadata, target)
    network = _network(metadata["network"], metadata["max_agvs"])
    tensors, _ = _bundle_tensors(target, prefix=None)
    _load_tensors(network, tensors, target)
    torch.set_num_threads(1)  # tiny networks: more threads only add contention
    limit_blas_threads(1)  # and the numpy scorer's products take no look-ahead's core (blas.py)
    head, threshold = _learned_guard(metadata, target, network)
    raw_actor = _raw_actor(metadata, target)
    return PpoPolicy(network, metadata, str(target), head, threshold, raw_actor)


def _network(settings: Mapping[str, Any], max_agvs: int) -> Any:
    """An untrained CandidateScoringPolicy of a bundle's network settings."""
    from gymnasium import spaces

    from agv_rl.policies.network import CandidateScoringPolicy, InferenceOnly

    return CandidateScoringPolicy(
        Encoder(max_agvs).observation_space(),
        spaces.Discrete(Encoder(max_agvs).actions),
        lambda _: 0.0,
        hidden=int(settings.get("hidden", 64)),
        value_hidden=int(settings.get("value_hidden", 64)),
        critic_globals=bool(settings.get("critic_globals", False)),
        pooling=str(settings.get("pooling", "mean")),
        optimizer_class=InferenceOnly,
    )


def _load_tensors(network: Any, tensors: Mapping[str, Any], target: Path) -> None:
    missing, unexpected = network.load_state_dict(dict(tensors), strict=False)
    # pi_/vf_features_extractor are the shared features_extractor under other names, which a
    # file stores once
    missing = [name for name in missing if f"features_extractor.{name.partition('.')[2]}" not in tensors]
    if missing or unexpected:
        raise IncompatibleBundle(f"{target}: tensors missing {sorted(missing)}, unknown {sorted(unexpected)}")
    network.set_training_mode(False)


LEARNED_GUARD_PREFIX = "learned_guard."  # the learned guard head's tensor names in a bundle
RAW_ACTOR_PREFIX = "raw_actor."  # the raw actor's (a whole network of its own) tensor names


def _learned_guard(metadata: Mapping[str, Any], target: Path, network: Any) -> tuple[Any, float]:
    """The bundle's learned guard head and threshold, (None, 0.0) when it carries none."""
    settings = json.loads(metadata.get("learned_guard", "null") or "null")
    if not settings:
        return None, 0.0
    from agv_rl.policies.learned_guard import LearnedGuardHead

    head = LearnedGuardHead.for_network(network, hidden=int(settings.get("hidden", 64)))
    tensors, _ = _bundle_tensors(target, prefix=LEARNED_GUARD_PREFIX)
    head.load_state_dict(tensors)
    head.eval()
    return head, float(settings.get("threshold", 0.0))


PREFIXES = (LEARNED_GUARD_PREFIX, RAW_ACTOR_PREFIX)  # the parts a bundle may carry beside its network


def _bundle_tensors(path: str | Path, *, prefix: str | None) -> tuple[dict[str, Any], dict[str, str]]:
    """A bundle's tensors whose names start with ``prefix`` (the prefix removed), or with
    ``prefix=None`` its network's own (those of no part in PREFIXES); and its metadata."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as handle:
        names = list(handle.keys())
        if prefix is None:
            chosen = {name: name for name in names if not name.startswith(PREFIXES)}
        else:
            chosen = {name: name.removeprefix(prefix) for name in names if name.startswith(prefix)}
        tensors = {key: handle.get_tensor(name) for name, key in chosen.items()}
        return tensors, dict(handle.metadata() or {})


def _save_with_part(
    bundle: str | Path,
    prefix: str,
    part: Mapping[str, Any],
    key: str,
    settings: Mapping[str, Any],
    path: str | Path,
) -> Path:
    """A copy of ``bundle`` whose part under ``prefix`` (any it carried is dropped) is the
    tensors ``part``, with ``settings`` as its metadata entry ``key``."""
    from safetensors.torch import save_file

    tensors, metadata = _bundle_tensors(bundle, prefix="")  # every tensor, by its name in the file
    tensors = {name: value for name, value in tensors.items() if not name.startswith(prefix)}
    tensors.update({prefix + name: value.detach().contiguous() for name, value in part.items()})
    metadata[key] = json.dumps(dict(settings))
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(target), metadata=metadata)
    return target


def save_learned_guard(bundle: str | Path, head: Any, settings: Mapping[str, Any], path: str | Path) -> Path:
    """A copy of ``bundle`` carrying ``head`` as its learned guard, with ``settings`` (hidden
    size, threshold, how it was trained) in its metadata."""
    return _save_with_part(bundle, LEARNED_GUARD_PREFIX, head.state_dict(), "learned_guard", settings, path)


def _raw_actor(metadata: Mapping[str, Any], target: Path) -> PpoPolicy | None:
    """The bundle's raw actor as a policy of its own, None when it carries none."""
    settings = json.loads(metadata.get("raw_actor", "null") or "null")
    if not settings:
        return None
    network = _network(settings["network"], int(metadata["max_agvs"]))
    tensors, _ = _bundle_tensors(target, prefix=RAW_ACTOR_PREFIX)
    _load_tensors(network, tensors, target)
    raw_metadata = {**metadata, "network": settings["network"], "raw_actor_of": str(target)}
    weight = settings.get("first_come_weight", 1.0)
    if not _is_weight(weight):
        raise IncompatibleBundle(f"{target}: raw actor first_come_weight {weight!r}, expected a number > 0")
    return PpoPolicy(network, raw_metadata, f"{target} (raw actor)", first_come_weight=float(weight))


def _is_weight(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and 0 < value < math.inf


def save_raw_actor(
    bundle: str | Path,
    raw: str | Path,
    settings: Mapping[str, Any],
    path: str | Path,
    *,
    first_come_weight: float = 1.0,
) -> Path:
    """A copy of ``bundle`` carrying the network of bundle ``raw`` as its raw actor (what
    ``ppo@raw`` runs: :func:`agv_rl.proposers.resolve`), with ``settings`` (how it was trained,
    what it scored) and its network settings in the metadata. ``raw`` must read the same
    observations; its own learned guard and raw actor, if any, are left behind.

    ``first_come_weight`` > 1 makes FCFS's choice that much more likely than the network says
    (a prior, as Smith's rule is the guarded policy's): raw, nothing repairs a bold choice."""
    if not _is_weight(first_come_weight):
        raise InputError("first_come_weight", first_come_weight, "must be a finite number > 0")
    for name, given in (("bundle", bundle), ("raw", raw)):
        if not Path(given).is_file():
            raise InputError(name, str(given), "no such policy bundle")
    raw_metadata = read_metadata(raw)
    check_compatible(raw_metadata, raw)
    main_metadata = read_metadata(bundle)
    if raw_metadata["max_agvs"] != main_metadata["max_agvs"]:
        problem = f"has max_agvs {raw_metadata['max_agvs']}, the bundle {main_metadata['max_agvs']}"
        raise InputError("raw", str(raw), problem)
    actor, _ = _bundle_tensors(raw, prefix=None)
    actor_settings = {
        **settings,
        "network": raw_metadata["network"],
        "first_come_weight": float(first_come_weight),
    }
    return _save_with_part(bundle, RAW_ACTOR_PREFIX, actor, "raw_actor", actor_settings, path)
