"""What the pose step's refinement buys: an evaluation's keypoints re-solved three ways.

    python benchmarks/pnp_weighting.py runs/demo/eval-ma runs/demo/eval-n-ma ...

Reads each evaluation folder of ``spacepose evaluate`` (its keypoints.csv: image-px keypoints,
heatmap peaks and crop boxes of every frame; its metrics.json: the dataset, the split and the eval
settings it ran with) and solves every frame's pose again with those settings (``spacepose.pose``)
three ways: no refinement after RANSAC (``eval.refine=false``), Levenberg-Marquardt counting every
inlier alike (``eval.refine_weights=uniform``, cv2.solvePnPRefineLM) and with each inlier's residual
scaled by its heatmap peak (``eval.refine_weights=confidence``). The network is not run: the three
columns differ by the pose step alone. Prints one markdown row per folder: mean / median E_q (deg)
and mean E_t (m) over the frames each posed, against the split's labels.

The record is benchmarks/results/evaluation.md, "Confidence-weighted refinement".
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from keypoint_errors import keypoint_array  # benchmarks/keypoint_errors.py: the keypoints.csv columns
from spacepose.config import config_from_dict
from spacepose.data import load_dataset
from spacepose.inference import box_diagonals
from spacepose.metrics import rotation_error
from spacepose.pose import solve_poses

VARIANTS = {"no refinement": {"refine": False},
            "LM, uniform": {"refine": True, "refine_weights": "uniform"},
            "LM, confidence-weighted": {"refine": True, "refine_weights": "confidence"}}


def evaluation_inputs(folder: Path) -> dict:
    """The evaluation's keypoints, peaks, boxes and settings with each frame's labels and 3D points."""
    info = json.loads((folder / "metrics.json").read_text())
    dataset = load_dataset(Path(info["dataset"]["root"]))
    split = info["dataset"]["split"]
    labels = {}
    for sequence in dataset.split(split):
        for frame in sequence.frames:
            labels[frame.image_path.name] = (frame, dataset.points_of(sequence))
    with open(folder / "keypoints.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["filename"] in labels]
    if not rows:
        raise SystemExit(f"{folder / 'keypoints.csv'}: no row names a labelled frame of {dataset.root} / {split}")
    n = dataset.num_keypoints
    return {
        "keypoints": keypoint_array(rows, n),
        "confidence": np.array([[float(r[f"kp{k}_conf"]) for k in range(n)] for r in rows]),
        "diagonals": box_diagonals(np.array([[float(r[c]) for c in ("box_xmin", "box_ymin", "box_xmax", "box_ymax")]
                                             for r in rows])),
        "points": np.stack([labels[r["filename"]][1] for r in rows]),
        "q": np.stack([labels[r["filename"]][0].q for r in rows]),
        "t": np.stack([labels[r["filename"]][0].t for r in rows]),
        "camera": dataset.camera,
        # The saved config as a checkpoint's is read back (a key it predates takes its preset's value).
        "eval": config_from_dict(info["config"], source=str(folder / "metrics.json")).eval,
    }


def errors(inputs: dict, overrides: dict) -> tuple[float, float, float, int]:
    """(mean E_q deg, median E_q deg, mean E_t m, frames posed) of one variant."""
    cfg = dataclasses.replace(inputs["eval"], **overrides)
    poses = solve_poses(inputs["keypoints"], inputs["confidence"], inputs["points"], inputs["camera"], cfg,
                        crop_diagonals=inputs["diagonals"])
    ok = poses.success
    e_q = np.degrees(rotation_error(poses.q[ok], inputs["q"][ok]))
    e_t = np.linalg.norm(poses.t[ok] - inputs["t"][ok], axis=1)
    return float(e_q.mean()), float(np.median(e_q)), float(e_t.mean()), int(ok.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("evaluations", type=Path, nargs="+", help="output folders of spacepose evaluate")
    args = parser.parse_args()
    print("| evaluation | frames | " + " | ".join(f"{name}: E_q mean / median, E_t" for name in VARIANTS) + " |")
    print("|---|---|" + "---|" * len(VARIANTS))
    for folder in args.evaluations:
        inputs = evaluation_inputs(folder)
        cells = [errors(inputs, overrides) for overrides in VARIANTS.values()]
        row = " | ".join(f"{m:.2f} / {md:.2f}, {t:.3f}" for m, md, t, _ in cells)
        print(f"| {folder} | {cells[0][3]} | {row} |", flush=True)


if __name__ == "__main__":
    main()
