"""Give a bundle a raw actor: the network that ``ppo@raw`` runs (agv_rl/policies/ppo.py).

Why a second network. The shipped network is trained with the first-come guard in the loop, and
its best wishes are bold ones that the guard may refuse; raw, nothing refuses them, and it broke
a window on most held-out instances (16 of 50 kept). Networks taught by DAgger to keep windows
themselves (training/configs/dagger-large-*.toml) keep them raw on most, but every one of them
was the worse network under the guard (README "Where learning helps"). So a bundle may carry
both: its own network for every guarded use, and a raw actor for ``@raw``.

    python -m training.raw_actor --raw runs/zone-order-dagger-large-maxpool/dagger-2.safetensors \\
        --source "training/configs/dagger-large-maxpool.toml, round 2" \\
        --out agv_rl/data/policies/zone-order-ppo.safetensors

``--bundle`` (default: the shipped one) gives the network and learned guard kept; the raw
bundle's own learned guard, if any, is left behind. Choose the raw network on a selection set
(``python benchmarks/raw_dooms.py --first-seed 13000000 --seed 7 --instances 100``), never on
the held-out one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agv_rl.errors import AgvRlError
from agv_rl.policies.ppo import bundled_policy_path, load_bundle, save_raw_actor


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m training.raw_actor",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--raw", required=True, help="the bundle whose network becomes the raw actor")
    parser.add_argument(
        "--source", required=True, help="how it was trained and chosen (kept in the metadata)"
    )
    parser.add_argument("--bundle", default=str(bundled_policy_path()), help="default: the shipped bundle")
    parser.add_argument("--out", required=True, help="where to write the bundle (may be --bundle itself)")
    parser.add_argument(
        "--first-come-weight",
        type=float,
        default=1.0,
        help="how much more likely FCFS's choice is made than the network says (default: 1, none)",
    )
    args = parser.parse_args(argv)
    try:
        written = save_raw_actor(
            Path(args.bundle),
            Path(args.raw),
            {"source": args.source},
            Path(args.out),
            first_come_weight=args.first_come_weight,
        )
        load_bundle(written)  # it loads, raw actor and all, before anyone relies on it
    except AgvRlError as error:  # a missing or foreign bundle: one line, exit 2
        parser.error(str(error))
    print(
        f"wrote {written}: {args.bundle}'s network (and learned guard, if any), "
        f"{args.raw}'s network as its raw actor"
    )


if __name__ == "__main__":
    main()
