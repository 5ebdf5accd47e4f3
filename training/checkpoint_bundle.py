"""``python -m training.checkpoint_bundle CONFIG CHECKPOINT OUT``: a training checkpoint as a bundle.

A run writes the bundle of its best validation only, and where cloning made validation worse that
is its start; the cloned network itself is then only in the run's checkpoints
(``OUTPUT_DIR/checkpoints/ppo_N_steps.zip``). This writes one of them as a bundle, with the
run's config and network settings, so that it reads as ``ppo:OUT`` anywhere (benchmarks, CLI,
service). Its metadata records the checkpoint's steps and no validation scores.

    python -m training.checkpoint_bundle training/configs/look-ahead-values-attention.toml \\
        runs/zone-order-look-ahead-values-attention/checkpoints/ppo_2048_steps.zip runs/clone.safetensors
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agv_rl.errors import InputError
from training.config import load_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", help="the training config the checkpoint was written by")
    parser.add_argument("checkpoint", help="a checkpoint zip of that run")
    parser.add_argument("out", help="the bundle to write (.safetensors)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except InputError as error:
        parser.error(str(error))
    if not Path(args.checkpoint).is_file():
        parser.error(f"checkpoint {args.checkpoint!r}: no such file")
    from sb3_contrib import MaskablePPO

    from training.train import EvaluationScores, write_bundle

    try:
        model = MaskablePPO.load(args.checkpoint, device="cpu")
    except Exception as error:  # a zip that is not an SB3 checkpoint: one line, exit 2
        parser.error(f"checkpoint {args.checkpoint!r}: not a MaskablePPO checkpoint ({error})")
    path = write_bundle(model, config, Path(args.out), EvaluationScores(steps=model.num_timesteps))
    print(f"bundle of {args.checkpoint} ({model.num_timesteps} steps) written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
