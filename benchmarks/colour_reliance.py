"""How much a model leans on colour: one test split redrawn with its luma or its chroma degraded.

    python benchmarks/colour_reliance.py --data runs/shift/seed0/default/data --out runs/colour \
        --model cpu-single-frame=zoo:cpu-single-frame --model mixed-ma=runs/shift/seed0/arms/X/ma/best.pt
    python benchmarks/colour_reliance.py --out runs/colour --table

Each variant rewrites the images of the ``--split`` sequences (PNG, lossless) and keeps every label;
the other sequences are linked, not copied. At ``--quality`` (default 60, OpenCV's encoder):

- ``clean``: the images as they are;
- ``jpeg``: a JPEG round trip (OpenCV's default 4:2:0 chroma subsampling), as a camera stores footage;
- ``jpeg-444``: the same quality without chroma subsampling;
- ``jpeg-luma``: the round trip's luma (Y of BT.601 YCbCr) with the image's own chroma;
- ``jpeg-chroma``: the image's own luma with the round trip's chroma;
- ``subsample-420``: chroma averaged over 2 x 2 pixels and interpolated back, no quantisation;
- ``chroma-blur``: chroma blurred by a Gaussian of sigma 4 image px, luma kept;
- ``grayscale``: luma in all three channels, as a monochrome camera (SPEED+'s, many flight cameras).

Every model is evaluated on every variant (``pipeline.evaluate.evaluate_model``: its config's
test-time turns, annotated boxes); resumable (an evaluation with metrics.json is kept). The table:
PCK@10 / PCK@5 (%, predicted-keypoint box) / mean E_q (deg) per model and variant.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from spacepose.data.jpeg import jpeg_round_trip

VARIANTS = ("clean", "jpeg", "jpeg-444", "jpeg-luma", "jpeg-chroma", "subsample-420", "chroma-blur", "grayscale")
CHROMA_BLUR_SIGMA_PX = 4.0


def merge_luma_chroma(luma_from: np.ndarray, chroma_from: np.ndarray) -> np.ndarray:
    """uint8 BGR with the Y of ``luma_from`` and the Cr, Cb of ``chroma_from``."""
    ycc = cv2.cvtColor(chroma_from, cv2.COLOR_BGR2YCrCb)
    ycc[..., 0] = cv2.cvtColor(luma_from, cv2.COLOR_BGR2YCrCb)[..., 0]
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)


def map_chroma(bgr: np.ndarray, change: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """uint8 BGR with ``change`` applied to each chroma plane (float32) and the luma kept."""
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb).astype(np.float32)
    for channel in (1, 2):
        ycc[..., channel] = change(ycc[..., channel])
    return cv2.cvtColor(np.clip(np.rint(ycc), 0, 255).astype(np.uint8), cv2.COLOR_YCrCb2BGR)


def subsample_420(plane: np.ndarray) -> np.ndarray:
    height, width = plane.shape
    half = cv2.resize(plane, ((width + 1) // 2, (height + 1) // 2), interpolation=cv2.INTER_AREA)
    return cv2.resize(half, (width, height), interpolation=cv2.INTER_LINEAR)


def variant_image(name: str, bgr: np.ndarray, quality: int) -> np.ndarray:
    """One variant of a uint8 BGR image (module docstring)."""
    if name == "clean":
        return bgr
    if name == "jpeg":
        return jpeg_round_trip(bgr, quality)
    if name == "jpeg-444":
        return jpeg_round_trip(bgr, quality, subsample=False)
    if name == "jpeg-luma":
        return merge_luma_chroma(jpeg_round_trip(bgr, quality), bgr)
    if name == "jpeg-chroma":
        return merge_luma_chroma(bgr, jpeg_round_trip(bgr, quality))
    if name == "subsample-420":
        return map_chroma(bgr, subsample_420)
    if name == "chroma-blur":
        return map_chroma(bgr, lambda plane: cv2.GaussianBlur(plane, (0, 0), CHROMA_BLUR_SIGMA_PX))
    if name == "grayscale":
        return cv2.cvtColor(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    raise ValueError(f"unknown variant {name!r}; expected one of {', '.join(VARIANTS)}")


def write_variant(data: Path, split: str, name: str, quality: int, out: Path) -> Path:
    """``data`` with the images of ``split``'s sequences redrawn as variant ``name`` (made when
    missing); ``clean`` is ``data`` itself."""
    if name == "clean":
        return data
    if (out / "dataset.json").exists():
        return out
    listing = data / "splits" / f"{split}.txt"
    if not listing.is_file():
        raise SystemExit(f"{listing}: no such split list; expected a spacepose dataset folder with split {split!r}")
    sequences = set(listing.read_text().split())
    out.mkdir(parents=True, exist_ok=True)
    for entry in data.iterdir():
        if entry.name not in ("images", "dataset.json"):
            (out / entry.name).symlink_to(entry.resolve())
    for folder in sorted((data / "images").iterdir()):
        target = out / "images" / folder.name
        if folder.name not in sequences:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.symlink_to(folder.resolve())
            continue
        target.mkdir(parents=True, exist_ok=True)
        for image_path in sorted(folder.iterdir()):
            if image_path.suffix.lower() != ".png":  # the labels name the files: same names, same format
                raise SystemExit(f"{image_path}: expected the PNG images of a spacepose dataset")
            bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise SystemExit(f"{image_path}: cannot read the image")
            cv2.imwrite(str(target / image_path.name), variant_image(name, bgr, quality))
    (out / "dataset.json").write_bytes((data / "dataset.json").read_bytes())  # last: marks it complete
    return out


def evaluate(models: dict[str, str], sets: dict[str, Path], split: str, out: Path) -> None:
    import torch

    from spacepose.data import load_dataset
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model

    for model_name, checkpoint in models.items():
        model, cfg = None, None
        for variant, data in sets.items():
            target = out / "eval" / model_name / variant
            if (target / "metrics.json").exists():
                continue
            if model is None:
                model, cfg = load_model(checkpoint)
            print(f"[colour] {model_name} on {variant}", flush=True)
            evaluate_model(model, cfg, load_dataset(data), split, target, device=torch.device("cpu"), overlays=0,
                           info={"checkpoint": checkpoint, "variant": variant}, progress=False)


def markdown(out: Path) -> str:
    lines = ["| model | " + " | ".join(VARIANTS) + " |", "|---|" + "---|" * len(VARIANTS)]
    for model_dir in sorted(p for p in (out / "eval").iterdir() if p.is_dir()):
        cells = []
        for variant in VARIANTS:
            path = model_dir / variant / "metrics.json"
            if not path.exists():
                cells.append("-")
                continue
            m = json.loads(path.read_text())["metrics"]
            cells.append(f"{m['pck10_pred']:.2f} / {m['pck5_pred']:.2f} / {m['e_q_deg']:.2f}")
        lines.append(f"| {model_dir.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_model(text: str) -> tuple[str, str]:
    name, sep, checkpoint = text.partition("=")
    if not sep or not name or not checkpoint:
        raise argparse.ArgumentTypeError(f"--model {text!r}: expected NAME=CHECKPOINT (a file or zoo:NAME)")
    return name, checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, help="a spacepose dataset folder with the split to redraw")
    parser.add_argument("--split", default="test")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--model", type=parse_model, action="append", default=[], metavar="NAME=CHECKPOINT")
    parser.add_argument("--quality", type=int, default=60, help="JPEG quality, 5-100 (default 60)")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--table", action="store_true", help="only print the table of what is there")
    args = parser.parse_args(argv)
    if not args.table:
        if args.data is None or not args.model:
            parser.error("--data and at least one --model are needed (or --table)")
        if not 5 <= args.quality <= 100:
            parser.error(f"--quality {args.quality}: expected 5-100")
        import torch

        torch.set_num_threads(1)
        sets = {v: write_variant(args.data, args.split, v, args.quality, args.out / "data" / v) for v in args.variants}
        evaluate(dict(args.model), sets, args.split, args.out)
    print(markdown(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
