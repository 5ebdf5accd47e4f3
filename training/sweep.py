"""Sweeps of training configs on Ray Tune: each trial one ``train`` run, the best one's bundle kept.

A sweep file is a training config (as in ``training/configs/*.toml``) with a ``[sweep]`` table::

    [sweep]
    bundle = "runs/sweep/policy.safetensors"  # where the best trial's bundle is written
    storage = "runs/sweeps"                   # Tune's experiment folder (results, checkpoints)
    num_samples = 1                           # draws of [sweep.sample] per grid point
    cpus_per_trial = 2                        # default: n_envs
    seed = 0                                  # seeds the draws of [sweep.sample]

    [sweep.grid]                              # every combination runs
    seed = [0, 1]
    "ppo.learning_rate" = [1e-4, 3e-4]

    [sweep.sample]                            # drawn anew for every sample
    "ppo.ent_coef" = { uniform = [0.0, 0.01] }  # or loguniform, randint [low, high), choice [...]

Keys are dotted paths into the training config. Every trial reports each held-out evaluation
(its ``mean_ratio``, lower is better) to Tune with a checkpoint holding the model and its best
bundle so far; ``resume`` restores the experiment, and unfinished trials go on from their last
checkpoint. The trial whose best ``mean_ratio`` is lowest gives the bundle.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agv_rl.errors import AgvRlError, InputError
from training.config import TrainingConfig, config_from_dict

METRIC = "best_mean_ratio"
DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")


@dataclass(frozen=True)
class Sweep:
    base: dict[str, Any]  # the training config as plain data
    bundle: Path
    storage: Path
    name: str
    num_samples: int = 1
    cpus_per_trial: int = 1
    seed: int = 0
    grid: dict[str, list[Any]] = field(default_factory=dict)
    sample: dict[str, dict[str, list[Any]]] = field(default_factory=dict)

    @property
    def experiment(self) -> Path:
        return self.storage / self.name

    def trials(self) -> int:
        return math.prod(len(values) for values in self.grid.values()) * self.num_samples


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file; every grid point (with the samples at their first values) must make a
    valid training config, so that a typo fails here and not in trial 7."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("--config", str(path), "no such file") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError("--config", str(path), f"malformed TOML: {error}") from None
    table = data.pop("sweep", None)
    if not isinstance(table, dict):
        raise InputError("sweep", table, "a sweep file needs a [sweep] table (see training/sweep.py)")
    base = config_from_dict(data)
    known = {"bundle", "storage", "name", "num_samples", "cpus_per_trial", "seed", "grid", "sample"}
    for key in table:
        if key not in known:
            raise InputError(f"sweep.{key}", table[key], f"unknown key; known: {', '.join(sorted(known))}")
    if not isinstance(table.get("bundle"), str) or not table["bundle"]:
        raise InputError("sweep.bundle", table.get("bundle"), "must name the bundle file to write")
    sweep = Sweep(
        base=base.to_dict(),
        bundle=Path(table["bundle"]).absolute(),
        storage=Path(table.get("storage", "runs/sweeps")).absolute(),
        name=str(table.get("name", f"{base.name}-sweep")),
        num_samples=_positive(table, "num_samples", 1),
        cpus_per_trial=_positive(table, "cpus_per_trial", base.n_envs),
        seed=_positive(table, "seed", 0, low=0),
        grid=_grid(table.get("grid", {})),
        sample=_samples(table.get("sample", {})),
    )
    for point in grid_points(sweep):
        first = {key: _first(spec) for key, spec in sweep.sample.items()}
        trial_config(sweep.base, {**point, **first})
    return sweep


def _positive(table: dict[str, Any], key: str, default: int, low: int = 1) -> int:
    value = table.get(key, default)
    if type(value) is not int or value < low:
        raise InputError(f"sweep.{key}", value, f"must be an integer >= {low}")
    return value


def _grid(grid: Any) -> dict[str, list[Any]]:
    if not isinstance(grid, dict):
        raise InputError("sweep.grid", grid, "must be a table of key = [values]")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise InputError(f"sweep.grid.{key}", values, "must be a non-empty list of values")
    return dict(grid)


def _samples(sample: Any) -> dict[str, dict[str, list[Any]]]:
    if not isinstance(sample, dict):
        raise InputError("sweep.sample", sample, "must be a table of key = { DISTRIBUTION = [...] }")
    for key, spec in sample.items():
        where = f"sweep.sample.{key}"
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise InputError(where, spec, f"must be one of {{ {' | '.join(DISTRIBUTIONS)} = [...] }}")
        kind, values = next(iter(spec.items()))
        if not isinstance(values, list) or (kind != "choice" and len(values) != 2) or not values:
            raise InputError(where, spec, f"{kind} takes {'[values]' if kind == 'choice' else '[low, high]'}")
    return dict(sample)


def _first(spec: dict[str, list[Any]]) -> Any:
    return next(iter(spec.values()))[0]


def grid_points(sweep: Sweep) -> list[dict[str, Any]]:
    keys = list(sweep.grid)
    return [dict(zip(keys, values, strict=True)) for values in itertools.product(*sweep.grid.values())]


def trial_config(base: dict[str, Any], overrides: dict[str, Any]) -> TrainingConfig:
    """The base config with dotted keys replaced (refused by the field's name if invalid)."""
    data = copy.deepcopy(base)
    for dotted, value in overrides.items():
        *tables, last = dotted.split(".")
        target = data
        for name in tables:
            if not isinstance(target.get(name), dict):
                raise InputError(f"sweep: {dotted}", value, f"'{name}' is not a table of the config")
            target = target[name]
        if last not in target:
            raise InputError(f"sweep: {dotted}", value, "no such key in the training config")
        target[last] = value
    return config_from_dict(data)


def param_space(sweep: Sweep) -> dict[str, Any]:
    from ray import tune

    space: dict[str, Any] = {key: tune.grid_search(values) for key, values in sweep.grid.items()}
    for key, spec in sweep.sample.items():
        kind, values = next(iter(spec.items()))
        space[key] = tune.choice(values) if kind == "choice" else getattr(tune, kind)(*values)
    return space


def run_trial(params: dict[str, Any], *, base: dict[str, Any], experiment: str) -> None:
    """One Tune trial: one training run, reporting every held-out evaluation with a checkpoint
    (the model, for resuming; the trial's best bundle so far, for the sweep's result)."""
    from ray import tune

    from training.train import train

    trial_id = tune.get_context().get_trial_id()
    output = Path(experiment) / "trials" / trial_id
    try:
        config = trial_config(base, {**params, "output_dir": str(output)})
    except InputError as error:  # a sampled value out of range; ours do not pickle, so plainly
        raise ValueError(str(error)) from None
    output.mkdir(parents=True, exist_ok=True)
    best_bundle = output / "best.safetensors"
    best = math.inf
    resume = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:  # the trial is being resumed by Tune
        with checkpoint.as_directory() as folder:
            saved = Path(folder)
            best = json.loads((saved / "state.json").read_text())["best_mean_ratio"]
            resume = output / "resume.zip"
            shutil.copyfile(saved / "model.zip", resume)
            if (saved / "best.safetensors").exists():
                shutil.copyfile(saved / "best.safetensors", best_bundle)

    def report(scores: Any, model: Any) -> None:
        nonlocal best
        if scores.mean_ratio < best:  # then train() has just written it (see EvaluateAndKeepBest)
            best = scores.mean_ratio
            shutil.copyfile(bundle, best_bundle)
        with tempfile.TemporaryDirectory() as folder:
            model.save(str(Path(folder) / "model.zip"))
            if best_bundle.exists():
                shutil.copyfile(best_bundle, Path(folder) / "best.safetensors")
            (Path(folder) / "state.json").write_text(json.dumps({"best_mean_ratio": best}))
            metrics = {"mean_ratio": scores.mean_ratio, METRIC: best, "steps": scores.steps}
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(folder))

    bundle = output / "policy.safetensors"
    train(config, resume=resume, progress_bar=False, bundle=bundle, on_evaluation=report)


def run_sweep(sweep: Sweep, *, resume: bool = False, verbose: int = 1) -> tuple[Path, dict[str, Any]]:
    """Run (or resume) the sweep on the Ray this process is connected to; returns the bundle
    written and the best trial's overrides, score and the number of unfinished trials (> 0
    when the sweep was interrupted: the bundle is then the best so far)."""
    from ray import tune

    trainable = tune.with_resources(
        tune.with_parameters(run_trial, base=sweep.base, experiment=str(sweep.experiment)),
        {"cpu": sweep.cpus_per_trial},
    )
    if resume:
        if not tune.Tuner.can_restore(str(sweep.experiment)):
            raise InputError("--resume", str(sweep.experiment), "no sweep to resume there")
        tuner = tune.Tuner.restore(
            str(sweep.experiment), trainable, resume_unfinished=True, resume_errored=True
        )
    else:
        if sweep.experiment.exists():
            raise InputError(
                "sweep.name", str(sweep.experiment), "exists: pass --resume to go on, or remove it"
            )
        from ray.tune.search import BasicVariantGenerator

        tuner = tune.Tuner(
            trainable,
            param_space=param_space(sweep),
            tune_config=tune.TuneConfig(
                num_samples=sweep.num_samples,
                search_alg=BasicVariantGenerator(random_state=sweep.seed),
            ),
            run_config=tune.RunConfig(
                name=sweep.name,
                storage_path=str(sweep.storage),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                verbose=verbose,
            ),
        )
    results = tuner.fit()
    return write_best(results, sweep)


def write_best(results: Any, sweep: Sweep) -> tuple[Path, dict[str, Any]]:
    errors = [result.error for result in results if result.error is not None]
    scored = [r for r in results if r.metrics and METRIC in r.metrics and r.checkpoint is not None]
    if not scored:
        # a trial's error is a remote traceback; its last line says what went wrong
        reason = f": {str(errors[0]).strip().splitlines()[-1]}" if errors else ""
        raise AgvRlError(f"no trial of the sweep reported a score{reason}")
    best = min(scored, key=lambda result: result.metrics[METRIC])
    sweep.bundle.parent.mkdir(parents=True, exist_ok=True)
    with best.checkpoint.as_directory() as folder:
        shutil.copyfile(Path(folder) / "best.safetensors", sweep.bundle)
    overrides = {key: best.config[key] for key in best.config}
    # a trial that stopped early (Ctrl-C, a lost node) never reported its whole budget
    unfinished = sum(
        (r.metrics or {}).get("steps", 0) < trial_config(sweep.base, dict(r.config)).total_timesteps
        for r in results
        if r.error is None
    )
    summary = {
        "best": {"overrides": overrides, METRIC: best.metrics[METRIC], "unfinished": unfinished},
        "trials": [
            {"overrides": dict(r.config), METRIC: (r.metrics or {}).get(METRIC), "error": str(r.error or "")}
            for r in results
        ],
    }
    (sweep.experiment / "sweep.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return sweep.bundle, summary["best"]
