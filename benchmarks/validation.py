"""Policy bundles on training's validation instances: the score training keeps bundles by, and
whether the raw network keeps the windows.

    python benchmarks/validation.py agv_rl/data/policies/zone-order-ppo.safetensors other.safetensors

For each bundle: the guarded greedy mean ratio to FCFS on the config's validation instances
(training/train.py's ``score_policy``, exactly as training scores them; lower is better, a
rollout that breaks a window counts 2), and on how many of them the raw greedy network keeps
every window. One process, the same instances for every bundle.
"""

from __future__ import annotations

import argparse
import dataclasses

from agv_rl.policies.ppo import load_bundle
from training.config import load_config
from training.train import raw_config, score_policy, validation_instances


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("bundles", nargs="+", help="policy bundles (.safetensors)")
    parser.add_argument("--config", default="training/configs/bundled.toml", help="whose validation set")
    args = parser.parse_args()
    config = load_config(args.config)
    validation = validation_instances(config)
    raw = raw_config(config)
    for path in args.bundles:
        model = dataclasses.make_dataclass("View", ["policy"])(load_bundle(path).network)
        guarded = score_policy(model, config, 0, validation).mean_ratio
        kept = sum(ratio is not None for ratio in score_policy(model, raw, 0, validation).ratios.values())
        print(
            f"{path}: guarded greedy mean ratio to FCFS {guarded:.4f}, raw greedy keeps every window "
            f"on {kept}/{len(validation)}"
        )


if __name__ == "__main__":
    main()
