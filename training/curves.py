"""Export a training run's TensorBoard scalars to one PNG (for the README).

    python -m training.curves runs/zone-order-ppo-fcfs-gain --out docs/training-curves.png

Three panels over environment steps: the validation score (``eval/mean_ratio_to_published``:
mean ratio to the yardstick, FCFS for generated instances; lower is better), the critic's
explained variance (``train/explained_variance``) and the mean episode return
(``rollout/ep_rew_mean``). Every event file of the run is read, in order, so a resumed or
multi-phase run draws as one curve.
"""

from __future__ import annotations

import argparse
from pathlib import Path

PANELS = (
    ("eval/mean_ratio_to_published", "validation: mean ratio to FCFS (lower is better)"),
    ("train/explained_variance", "critic explained variance"),
    ("rollout/ep_rew_mean", "mean episode return"),
)


def read_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    found: dict[str, list[tuple[int, float]]] = {}
    for events in sorted(run.glob("tensorboard/*/events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        for tag in accumulator.Tags()["scalars"]:
            found.setdefault(tag, []).extend((e.step, e.value) for e in accumulator.Scalars(tag))
    return {tag: sorted(points) for tag, points in found.items()}


def plot(run: Path, out: Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scalars = read_scalars(run)
    figure, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.2))
    for axis, (tag, label) in zip(axes, PANELS, strict=True):
        points = scalars.get(tag, [])
        if points:
            steps, values = zip(*points, strict=True)
            axis.plot(steps, values, marker="o" if len(points) < 30 else None, markersize=3)
        axis.set_title(label, fontsize=9)
        axis.set_xlabel("environment steps", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    figure.suptitle(title or run.name, fontsize=10)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=120)
    plt.close(figure)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("run", type=Path, help="the run's output_dir")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--title", default=None)
    args = parser.parse_args()
    print(plot(args.run, args.out, args.title))


if __name__ == "__main__":
    main()
