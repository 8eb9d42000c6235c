"""``spacepose demo``: generate data, fine-tune MA and N-MA from the zoo on the CPU, evaluate and compare."""

from __future__ import annotations

import argparse
from pathlib import Path

from spacepose.cli import common
from spacepose.config import ConfigError
from spacepose.pipeline.demo import (
    CROP_80_START,
    LR_RATIO,
    MESH_CROP_SIZE,
    MESH_HEATMAP_SIGMA,
    MESH_LR_RATIO,
    MESH_SEQUENCES,
    MESH_START,
    DemoPlan,
    default_start,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoPlan()
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (default runs/demo)")
    parser.add_argument("--seed", type=int, default=d.seed, help="data and training draws (the zoo's data use 1000)")
    parser.add_argument("--steps", type=int, default=d.steps, help=f"optimiser steps of each arm (default {d.steps})")
    parser.add_argument("--sequences", type=int, default=None,
                        help=f"sequences to generate; {d.val_sequences} val and {d.test_sequences} test ones are held out "
                             f"(default {d.sequences}; with --model, {MESH_SEQUENCES})")
    parser.add_argument("--frames", type=int, default=d.frames, help="frames per sequence")
    parser.add_argument("--size", default=f"{d.width}x{d.height}", help="image size WxH")
    parser.add_argument("--start", default=None,
                        help=f"the arms' initialisation (default {d.start}; at 80-px crops, as with --model, "
                             f"{CROP_80_START}, trained on them; with --model at another size, {MESH_START})")
    parser.add_argument("--lr-ratio", type=float, default=None,
                        help=f"the arms' learning rate over the cpu preset's train.lr (default {LR_RATIO}; "
                             f"with --model, {MESH_LR_RATIO})")
    parser.add_argument("--heatmap-sigma", type=float, default=None,
                        help="the arms' heatmap Gaussian sigma in heatmap px (default: the cpu preset's; "
                             f"with --model, {MESH_HEATMAP_SIGMA})")
    parser.add_argument("--crop-size", type=int, default=None, metavar="PX",
                        help="the arms' square crop side in px, a multiple of 8 (default: the cpu preset's 64; "
                             f"with --model, {MESH_CROP_SIZE})")
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=d.test_rotations,
                        help=f"quarter turns every evaluation of the arms averages (default {d.test_rotations}; "
                             "the cpu preset's 4 costs more minutes for a little more precision)")
    parser.add_argument("--from-scratch", type=int, nargs="?", const=3800, default=0, metavar="STEPS",
                        help="train the single-frame start from random weights first (3,800 steps unless given)")
    parser.add_argument("--whole-start", dest="encoder_only", action="store_false",
                        help="start the arms from the whole start model (decoders too), not only its encoder")
    parser.add_argument("--minutes", type=float, default=None,
                        help="fit this many minutes on this machine by cutting steps (printed); default: the full plan")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default: the preset's, capped by the cores)")
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="run the plan on your own spacecraft's mesh (as spacepose generate --model); "
                             "the shifted looks are then the camera look only")
    parser.add_argument("--units", choices=("m", "cm", "mm"), default=d.units,
                        help="the mesh's length unit (default m)")
    parser.add_argument("--up", choices=("y", "z"), default=d.up,
                        help="the mesh's up axis (default: y for .gltf/.glb, z otherwise)")
    parser.add_argument("--keypoints", default=d.keypoints, metavar="auto:N|points.json",
                        help=f"the mesh's keypoints (default {d.keypoints})")
    common.add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {args.size!r}: expected WxH, e.g. 640x480") from None
    target = {}
    if args.model is not None:
        target = {"model": args.model, "units": args.units, "up": args.up, "keypoints": args.keypoints,
                  "shifted_looks": ("camera",)}
    elif (args.units, args.up, args.keypoints) != ("m", None, DemoPlan().keypoints):
        raise ConfigError("--units, --up and --keypoints describe a mesh file: give --model FILE")
    sequences = args.sequences if args.sequences is not None else (MESH_SEQUENCES if args.model else DemoPlan().sequences)
    crop_size = args.crop_size if args.crop_size is not None else (MESH_CROP_SIZE if args.model else None)
    plan = DemoPlan(sequences=sequences,
                    frames=args.frames, width=width, height=height, seed=args.seed,
                    steps=args.steps, start=args.start or default_start(args.model is not None, crop_size),
                    lr_ratio=args.lr_ratio if args.lr_ratio is not None else (MESH_LR_RATIO if args.model else LR_RATIO),
                    heatmap_sigma=args.heatmap_sigma if args.heatmap_sigma is not None else (
                        MESH_HEATMAP_SIGMA if args.model else None),
                    crop_size=crop_size, test_rotations=args.test_rotations, scratch_steps=args.from_scratch,
                    threads=args.threads,
                    encoder_only=args.encoder_only, **target)
    from spacepose.pipeline.demo import run_demo

    run_demo(args.out, plan, progress=not args.no_progress, minutes=args.minutes)
    return 0

