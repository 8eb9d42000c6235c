"""``spacepose generate``: write a synthetic sequence dataset of the embedded Proba-2-like model (the
default) or of the user's own mesh (``--model``).

Example::

    spacepose generate --out data/synthetic --sequences 30 --frames 120 --size 640x480 --seed 0 \\
        --extras depth,mask,flow --preview
    spacepose generate --out data/mine --model mine.glb --units mm --keypoints auto:11
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from spacepose.synthetic.appearance import APPEARANCES, AppearanceRanges
from spacepose.synthetic.renderer import RenderingUnavailable
from spacepose.synthetic.writer import (
    BACKGROUND_CHOICES,
    EXTRAS,
    LIGHTING_CHOICES,
    GeneratorOptions,
    generate_dataset,
)

_DEFAULTS = GeneratorOptions()


def parse_size(text: str) -> tuple[int, int]:
    """'1280x720' -> (1280, 720)."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720")
    return int(parts[0]), int(parts[1])


def parse_splits(text: str) -> tuple[float, float, float]:
    """'70/15/15' -> (70.0, 15.0, 15.0) shares of train / val / test."""
    parts = text.split("/")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or min(values) < 0 or sum(values) <= 0:
        raise argparse.ArgumentTypeError(f"splits {text!r}: expected three non-negative shares TRAIN/VAL/TEST, e.g. 70/15/15")
    return values


def parse_rate_range(text: str) -> tuple[float, float]:
    """"2,8" -> (2.0, 8.0): the range of tumbling rates in degrees per second."""
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX in degrees per second (e.g. 1,6), got {text!r}") from None
    if not 0 <= low <= high:
        raise argparse.ArgumentTypeError(f"expected 0 <= MIN <= MAX, got {text!r}")
    return low, high


def parse_extras(text: str) -> tuple[str, ...]:
    """'depth,mask,flow' -> ('depth', 'mask', 'flow'); '' -> ()."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in EXTRAS]
    if unknown:
        raise argparse.ArgumentTypeError(f"extras {', '.join(unknown)}: expected a comma list of {', '.join(EXTRAS)}")
    return names


def parse_appearance_range(text: str) -> tuple[str, tuple[float, float] | float]:
    """'exposure=0.5,2' -> ('exposure', (0.5, 2.0)); 'lab_probability=0.3' -> ('lab_probability', 0.3)."""
    names = [f.name for f in dataclasses.fields(AppearanceRanges)]
    key, _, raw = text.partition("=")
    key = key.strip()
    if key not in names:
        raise argparse.ArgumentTypeError(f"appearance range {key!r}: expected one of {', '.join(names)}")
    try:
        values = tuple(float(v) for v in raw.split(","))
    except ValueError:
        values = ()
    is_pair = isinstance(getattr(AppearanceRanges(), key), tuple)
    if len(values) != (2 if is_pair else 1):
        expected = "LOW,HIGH" if is_pair else "a single number"
        raise argparse.ArgumentTypeError(f"appearance range {key}={raw!r}: expected {key}={expected}")
    return key, values if is_pair else values[0]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = _DEFAULTS
    parser.add_argument("--out", type=Path, required=True, help="output folder (must be empty or new)")
    parser.add_argument("--sequences", type=int, default=d.sequences, help=f"number of sequences (default {d.sequences})")
    parser.add_argument("--frames", type=int, default=d.frames, help=f"frames per sequence (default {d.frames})")
    parser.add_argument("--size", type=parse_size, default=(d.width, d.height), metavar="WxH",
                        help=f"image size (default {d.width}x{d.height})")
    parser.add_argument("--seed", type=int, default=d.seed, help="master seed; same seed, same files")
    parser.add_argument("--shares", type=parse_splits, default=d.splits, metavar="TRAIN/VAL/TEST",
                        help="shares of sequences per split (default 70/15/15)")
    parser.add_argument("--background", choices=BACKGROUND_CHOICES, default=d.background)
    parser.add_argument("--lighting", choices=LIGHTING_CHOICES, default=d.lighting)
    parser.add_argument("--extras", type=parse_extras, default=d.extras, metavar="LIST",
                        help="comma list of per-frame extras: depth, mask, flow")
    parser.add_argument("--gap", type=int, default=d.gap, help=f"flow extras from t to t-+gap (default {d.gap})")
    parser.add_argument("--noise", action="store_true", help="add sensor noise")
    parser.add_argument("--motion-blur", action="store_true", help="average sub-frame renders over the exposure")
    parser.add_argument("--antialias", action="store_true", help="4-sample supersampled images (ground truth never is)")
    parser.add_argument("--fov", type=float, default=d.horizontal_fov_deg, help="horizontal field of view, degrees")
    parser.add_argument("--preview", action="store_true", help="also write preview.png, a contact sheet")
    parser.add_argument("--workers", type=int, default=d.workers, help="worker processes (default 0: one per core)")
    parser.add_argument("--overwrite", action="store_true", help="replace the generated files in a non-empty --out")
    parser.add_argument("--rotation-rate", type=parse_rate_range, default=d.rotation_rate_deg_s, metavar="MIN,MAX",
                        help="tumbling rate range, degrees per second (default %s,%s)" % d.rotation_rate_deg_s)
    parser.add_argument("--png-compression", type=int, default=d.png_compression, metavar="0..9",
                        help="deflate level of the PNGs (default 1); 0 stores them: fastest to write and read, largest")
    parser.add_argument("--appearance", choices=APPEARANCES, default=d.appearance,
                        help="default: the generator's own look; randomized: materials, lighting, background "
                             "and camera drawn per sequence (domain randomisation), same poses as default; mixed: randomized on "
                             "odd-numbered sequences, default on even ones")
    parser.add_argument("--appearance-range", type=parse_appearance_range, action="append", default=[],
                        metavar="KEY=LOW,HIGH", help="change one range of the randomized look (repeatable), "
                        "e.g. exposure=0.5,2 or lab_probability=0.3; see spacepose.synthetic.appearance")
    parser.add_argument("--model", default=None, metavar="FILE",
                        help="your spacecraft's mesh (.obj, .stl, .ply, .gltf, .glb) instead of the built-in "
                             "Proba-2-like model; its scene is scaled to its size (see --units, --up, --keypoints)")
    parser.add_argument("--units", choices=("m", "cm", "mm"), default=d.units,
                        help="the mesh file's length unit (default m); the body frame is in metres")
    parser.add_argument("--up", choices=("y", "z"), default=d.up,
                        help="the mesh file's up axis: y turns +Y up to the body's +Z (+90 deg about x), z keeps the "
                             "file's axes (default: y for .gltf/.glb, whose convention it is, z otherwise)")
    parser.add_argument("--keypoints", default=None, metavar="auto:N|points.json",
                        help="the mesh's keypoints: auto:N salient corners seen from outside (default auto:11) or a points.json "
                             "in the body frame, metres")
    parser.add_argument("--recentre", action="store_true",
                        help="move the mesh's bounding-box centre to the body origin (recorded); "
                             "default: the file's origin")
    parser.add_argument("--fleet", type=int, default=0, metavar="N",
                        help="N procedural spacecraft instead of one (sequence i shows number i %% N), each with "
                             "its own 8 extreme keypoints (points/<sequence>.json): data for a generic encoder; "
                             "not with --model")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def options_from_args(args: argparse.Namespace) -> GeneratorOptions:
    width, height = args.size
    return GeneratorOptions(
        sequences=args.sequences,
        frames=args.frames,
        width=width,
        height=height,
        seed=args.seed,
        splits=tuple(args.shares),
        background=args.background,
        lighting=args.lighting,
        extras=tuple(args.extras),
        gap=args.gap,
        noise=args.noise,
        motion_blur=args.motion_blur,
        antialias=args.antialias,
        horizontal_fov_deg=args.fov,
        rotation_rate_deg_s=tuple(args.rotation_rate),
        preview=args.preview,
        workers=args.workers,
        overwrite=args.overwrite,
        png_compression=args.png_compression,
        appearance=args.appearance,
        appearance_ranges=dataclasses.replace(AppearanceRanges(), **dict(args.appearance_range)),
        model=args.model,
        fleet=args.fleet,
        units=args.units,
        up=args.up,
        keypoints=args.keypoints or _DEFAULTS.keypoints,
        recentre=args.recentre,
    )


def mesh_only_flags(args: argparse.Namespace) -> list[str]:
    """The mesh flags given without --model (they describe a mesh file, so they need one)."""
    given = {"--units": args.units != "m", "--up": args.up is not None, "--keypoints": args.keypoints is not None,
             "--recentre": args.recentre}
    return [flag for flag, set_ in given.items() if set_] if args.model is None else []


def print_mesh_summary(out: Path) -> None:
    """What the generator made of a mesh: transform, parts, keypoints' visibility, warnings."""
    mesh = json.loads((out / "dataset.json").read_text(encoding="utf-8"))["generator"]["mesh"]
    print(f"mesh {mesh['file']}: {mesh['transform']} (up {mesh['up']}, {mesh['up_from']}; units {mesh['units']}); "
          f"{mesh['triangles']} triangles, {len(mesh['parts'])} part(s), scene scale {mesh['scene_scale']:g} "
          "of the built-in model's")
    for note in mesh["notes"]:
        print(f"note: {note}")
    print("keypoint visible in (share of frames):")
    for name, share in mesh["keypoint_visible_share"].items():
        print(f"  {name:<28} {share:6.1%}")
    for warning in mesh["warnings"]:
        print(f"warning: {warning}")
    # The presets are set for the built-in model's 8 keypoints; training checks the count.
    print(f"train on it with num_keypoints={len(mesh['keypoint_visible_share'])} (spacepose train ... "
          f"num_keypoints={len(mesh['keypoint_visible_share'])})")


def run(args: argparse.Namespace) -> int:
    options = options_from_args(args)
    if args.appearance_range and options.appearance == "default":
        print("spacepose generate: error: --appearance-range needs --appearance randomized or mixed", file=sys.stderr)
        return 2
    if mesh_only_flags(args):
        flags = ", ".join(mesh_only_flags(args))
        print(f"spacepose generate: error: {flags} describe(s) a mesh file: give --model FILE", file=sys.stderr)
        return 2
    try:
        out = generate_dataset(args.out, options, progress=not args.no_progress)
    except RenderingUnavailable as exc:
        print(f"spacepose generate: error: {exc}", file=sys.stderr)
        return 2
    if options.model is not None:
        print_mesh_summary(out)
    print(f"wrote {options.sequences} sequences x {options.frames} frames to {out}")
    return 0
