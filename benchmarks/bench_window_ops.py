"""The window ops' cost: ``spacepose.data.augment.apply_window_photometric`` on one batch of windows.

One row per op alone at the zoo recipes' setting (``spacepose.weights.zoo``: the strong
augmentation, the colour ops, the exposure errors), then the recipe's ops together, then the
recipe with random convolutions (``data.augment.randconv_prob``) at 0.5 and at 1. Each row is the
median over ``--repeats`` calls on the same (B, F, 3, H, W) batch of random windows, after one
warm-up call, and its ratio to the recipe's row: measured as ratios in one run, so the machine's
speed cancels. Set the torch threads you train with (``--threads``, default 1).

    python benchmarks/bench_window_ops.py [--batch 32] [--frames 3] [--size 64] [--repeats 20] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import time

import torch

from spacepose.config import AugmentConfig, load_config
from spacepose.data.augment import WINDOW_OP_KEYS, apply_window_photometric
from spacepose.weights.zoo import COLOUR_AUGMENTATION, EXPOSURE_AUGMENTATION, STRONG_AUGMENTATION


def recipe_augmentation() -> AugmentConfig:
    """The window ops of the zoo's exposure recipe (the demo's start), from its override strings."""
    return load_config("cpu", list(STRONG_AUGMENTATION + COLOUR_AUGMENTATION + EXPOSURE_AUGMENTATION)).data.augment


def rows(recipe: AugmentConfig) -> list[tuple[str, AugmentConfig]]:
    """(label, augmentation) for each op alone, the recipe, and the recipe with random convolutions."""
    off = dataclasses.replace(recipe, **{key: 0.0 for key in WINDOW_OP_KEYS})
    alone = [(key, dataclasses.replace(off, **{key: getattr(recipe, key)}))
             for key in WINDOW_OP_KEYS if getattr(recipe, key) > 0]
    return alone + [("the recipe's ops together", recipe),
                    ("the recipe + randconv_prob 0.5", dataclasses.replace(recipe, randconv_prob=0.5)),
                    ("the recipe + randconv_prob 1", dataclasses.replace(recipe, randconv_prob=1.0))]


def median_ms(images: torch.Tensor, cfg: AugmentConfig, repeats: int) -> float:
    same = torch.zeros(images.shape[:2], dtype=torch.bool)
    generator = torch.Generator().manual_seed(0)
    apply_window_photometric(images, same, cfg, generator)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        apply_window_photometric(images, same, cfg, generator)
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--size", type=int, default=64, help="crop side in px")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    images = torch.rand((args.batch, args.frames, 3, args.size, args.size), generator=torch.Generator().manual_seed(1))
    measured = [(label, median_ms(images, cfg, args.repeats)) for label, cfg in rows(recipe_augmentation())]
    recipe_ms = dict(measured)["the recipe's ops together"]
    print(f"{args.batch} windows x {args.frames} frames x {args.size}x{args.size}, {args.threads} torch thread(s), "
          f"{platform.processor() or platform.machine()}, median of {args.repeats}")
    print("\n| window ops | ms a batch | against the recipe |\n|---|---|---|")
    for label, ms in measured:
        print(f"| {label} | {ms:.1f} | {ms / recipe_ms:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
