"""Stress looks: a dataset's test images through camera faults, and checkpoints evaluated on them.

Six image-space faults, each applied to every test image of a neutral dataset (labels, camera and
keypoints unchanged), with one draw of its parameters per sequence (seeded by the sequence's index
in the split) and its noise drawn per frame:

- ``overexposed``: a gain of 2-3 (1-1.6 stops over), clipped at full range: saturated highlights;
- ``underexposed``: a gain of 0.2-0.35 (1.5-2.3 stops under), then read noise of 1.5 % of full range;
- ``lowres``: down-sampled 2-3x (area) and up again (bilinear): a farther or coarser sensor;
- ``motion_blur``: a line kernel of 5-9 px at one angle per sequence;
- ``hot_pixels``: Gaussian noise of 12/255 and 0.4 % of the pixels saturated;
- ``stripes``: row banding of +-25 % and a black-level offset of 5-20/255 (a rolling readout).

None of them is a training look or augmentation of the zoo's recipes except where a record says so
(``data.augment.exposure_*`` trains against the first two). Cells: PCK@10 / PCK@5 (%, predicted-
keypoint box) / mean E_q (deg), the checkpoint's own inference settings (the cpu preset: four test-time
turns), annotated boxes.

    python benchmarks/stress_looks.py --data DATA --out runs/stress --checkpoints NAME=CHECKPOINT ...

``NAME=CHECKPOINT`` takes a checkpoint file or a zoo name (``zoo:cpu-single-frame-mixed``).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

Fault = Callable[[np.ndarray, dict, np.random.Generator], np.ndarray]


def _clipped(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0, 255).round().astype(np.uint8)


def overexposed(image, p, rng):
    return _clipped(image.astype(np.float32) * p["gain"])


def underexposed(image, p, rng):
    dim = image.astype(np.float32) * p["gain"]
    return _clipped(dim + rng.normal(0.0, 0.015 * 255, image.shape))


def lowres(image, p, rng):
    height, width = image.shape[:2]
    small = cv2.resize(image, (round(width / p["factor"]), round(height / p["factor"])), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)


def motion_blur(image, p, rng):
    length = p["length"]
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2, :] = 1.0
    turn = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), p["angle"], 1.0)
    kernel = cv2.warpAffine(kernel, turn, (length, length))
    return cv2.filter2D(image, -1, kernel / kernel.sum())


def hot_pixels(image, p, rng):
    noisy = image.astype(np.float32) + rng.normal(0.0, 12.0, image.shape)
    noisy[rng.random(image.shape[:2]) < 0.004] = 255.0
    return _clipped(noisy)


def stripes(image, p, rng):
    rows = np.arange(image.shape[0], dtype=np.float32)[:, None, None]
    return _clipped(image.astype(np.float32) * (1.0 + 0.25 * np.sin(rows * p["frequency"])) + p["offset"])


# Each fault with the draw of its per-sequence parameters.
FAULTS: dict[str, tuple[Fault, Callable[[np.random.Generator], dict]]] = {
    "overexposed": (overexposed, lambda r: {"gain": r.uniform(2.0, 3.0)}),
    "underexposed": (underexposed, lambda r: {"gain": r.uniform(0.2, 0.35)}),
    "lowres": (lowres, lambda r: {"factor": r.uniform(2.0, 3.0)}),
    "motion_blur": (motion_blur, lambda r: {"length": int(r.integers(5, 10)), "angle": r.uniform(0.0, 180.0)}),
    "hot_pixels": (hot_pixels, lambda r: {}),
    "stripes": (stripes, lambda r: {"frequency": r.uniform(0.3, 1.2), "offset": r.uniform(5.0, 20.0)}),
}


def write_look(data: Path, out: Path, name: str) -> Path:
    """``data``'s test images through fault ``name`` into ``out/name`` (its labels copied); kept if done."""
    folder = out / name
    if (folder / "done.json").exists():
        return folder
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for path in data.iterdir():
        if path.is_file():
            shutil.copy(path, folder / path.name)
    shutil.copytree(data / "splits", folder / "splits")
    fault, parameters = FAULTS[name]
    sequences = (data / "splits" / "test.txt").read_text().split()
    for index, sequence in enumerate(sequences):
        rng = np.random.default_rng([index, list(FAULTS).index(name)])
        p = parameters(rng)
        (folder / "images" / sequence).mkdir(parents=True)
        for image_path in sorted((data / "images" / sequence).iterdir()):
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            cv2.imwrite(str(folder / "images" / sequence / image_path.name), fault(image, p, rng))
    (folder / "done.json").write_text(json.dumps({"source": str(data), "sequences": len(sequences)}))
    return folder


def evaluate(checkpoints: list[str], looks: dict[str, Path], out: Path) -> list[str]:
    """One table row per checkpoint: its cells on every look."""
    import torch

    from spacepose.data import load_dataset
    from spacepose.inference.options import model_for_inference
    from spacepose.pipeline.evaluate import evaluate_model

    torch.set_num_threads(1)
    rows = []
    for spec in checkpoints:
        name, _, checkpoint = spec.partition("=")
        model, cfg, device = model_for_inference(checkpoint, "cpu")
        cells = []
        for look, folder in looks.items():
            dataset = load_dataset(folder, images_of=["test"])
            m = evaluate_model(model, cfg, dataset, "test", out / "eval" / name / look, device, overlays=0,
                               workers=0, progress=False)["metrics"]
            cells.append(f"{m['pck10_pred']:.2f} / {m['pck5_pred']:.2f} / {m['e_q_deg']:.2f}")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a neutral dataset with a test split")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--looks", nargs="+", default=list(FAULTS), choices=list(FAULTS))
    parser.add_argument("--checkpoints", nargs="+", required=True, metavar="NAME=CHECKPOINT")
    parser.add_argument("--in-domain", action="store_true", help="a first column: the test images as they are")
    args = parser.parse_args()
    for spec in args.checkpoints:
        if "=" not in spec:
            parser.error(f"--checkpoints {spec!r}: expected NAME=CHECKPOINT")
    looks = {"in-domain": args.data} if args.in_domain else {}
    looks.update({name: write_look(args.data, args.out, name) for name in args.looks})
    print("| checkpoint | " + " | ".join(looks) + " |\n|---|" + "---|" * len(looks), flush=True)
    evaluate(args.checkpoints, looks, args.out)


if __name__ == "__main__":
    main()
