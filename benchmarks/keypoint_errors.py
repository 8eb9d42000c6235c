"""Where the pose error tail comes from: keypoint errors, swaps, and PnP on noisy true keypoints.

    python benchmarks/keypoint_errors.py runs/demo/eval-ma

Reads an evaluation folder of ``spacepose evaluate`` (keypoints.csv, metrics.json) and the labels
of its dataset split, then prints

- the keypoint errors as fractions of the ground-truth keypoint box diagonal (percentiles, the
  share under 5 / 10 / 20 %), per keypoint PCK@10;
- the gross errors (> 20 %) that land near *another* keypoint's true position (swaps between
  look-alike keypoints), counted per (keypoint, the one it landed on);
- E_q of the project's PnP (``spacepose.pose.solve_pose``, the evaluation's settings) on the true
  keypoints with isotropic Gaussian noise of 3 % and 5 % of the diagonal: the error PnP itself adds
  at keypoint precisions like the network's;
- the flips: the share of the E_q sum in frames off by more than 90 deg, the sequences whose mean
  E_q exceeds 120 deg (with the generator's record of each, for synthetic data) and the mean
  without them; and E_q of PnP on the network's keypoints restricted to the visible ones, or with
  the self-occluded ones replaced by the truth (what predicting hidden keypoints could give).

The analysis of benchmarks/results/training.md ("where the E_q tail comes from") is its output.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import Counter
from pathlib import Path

import numpy as np

from spacepose.config import EvalConfig
from spacepose.data import load_dataset
from spacepose.data.samples import frame_keypoints
from spacepose.inference import box_diagonals
from spacepose.metrics import rotation_error
from spacepose.pose import solve_pose


def keypoint_array(rows: list[dict], n: int, suffix: str = "") -> np.ndarray:
    return np.array([[[float(r[f"kp{k}_u{suffix}"]), float(r[f"kp{k}_v{suffix}"])] for k in range(n)] for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("evaluation", type=Path, help="an output folder of spacepose evaluate")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    info = json.loads((args.evaluation / "metrics.json").read_text())
    dataset = load_dataset(Path(info["dataset"]["root"]))
    split = info["dataset"]["split"]
    labels = {frame.image_path.name: frame for sequence in dataset.split(split) for frame in sequence.frames}
    with open(args.evaluation / "keypoints.csv", newline="") as handle:
        predicted = [row for row in csv.DictReader(handle) if row["filename"] in labels]
    n = dataset.num_keypoints
    frames = [labels[row["filename"]] for row in predicted]
    estimate = keypoint_array(predicted, n)
    labelled = [frame_keypoints(frame, dataset) for frame in frames]  # stored 2D, else projected
    truth = np.stack([keypoints for keypoints, _ in labelled])
    visible = np.stack([visibility for _, visibility in labelled])
    diagonal = np.linalg.norm(truth.max(axis=1) - truth.min(axis=1), axis=-1)
    error = np.linalg.norm(estimate - truth, axis=-1) / diagonal[:, None]

    print(f"{len(frames)} frames of {dataset.root} / {split}; keypoint-box diagonal median {np.median(diagonal):.1f} px")
    print("error / diagonal, percentiles 25 50 75 90 95:", np.round(np.percentile(error, [25, 50, 75, 90, 95]), 4).tolist())
    for threshold in (0.05, 0.1, 0.2):
        print(f"share under {threshold:.2f}: all {np.mean(error < threshold):.3f}, visible {np.mean(error[visible] < threshold):.3f}, "
              f"self-occluded {np.mean(error[~visible] < threshold):.3f}")
    print("PCK@10 per keypoint:", np.round(np.mean(error < 0.1, axis=0), 3).tolist(), "(names:", ", ".join(dataset.keypoint_names), ")")

    gross = np.argwhere(error > 0.2)
    to_truth = np.linalg.norm(estimate[:, :, None] - truth[:, None], axis=-1) / diagonal[:, None, None]
    swaps = Counter()
    for f, k in gross:
        other = int(np.argmin(np.where(np.arange(n) == k, np.inf, to_truth[f, k])))
        if to_truth[f, k, other] < 0.1:
            swaps[(int(k), other)] += 1
    print(f"gross errors (> 20 %): {len(gross)} of {error.size} keypoints; {sum(swaps.values())} within 10 % of another keypoint:")
    print("  (keypoint -> landed on): count", ", ".join(f"{a}->{b}: {c}" for (a, b), c in swaps.most_common(10)))

    cfg = EvalConfig(**{k: v for k, v in info["config"]["eval"].items() if k in EvalConfig.__dataclass_fields__})
    crop_diagonal = box_diagonals(np.array([[float(r[c]) for c in ("box_xmin", "box_ymin", "box_xmax", "box_ymax")]
                                            for r in predicted]))

    def pnp_errors(points: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        """E_q (deg) of every frame from (F, N, 2) keypoints and (F, N) confidences, NaN where PnP fails."""
        out = np.full(len(frames), np.nan)
        for f, frame in enumerate(frames):
            pose = solve_pose(points[f], confidence[f], dataset.keypoints_3d, dataset.camera, cfg, crop_diagonal=crop_diagonal[f])
            if pose.success:
                out[f] = np.degrees(rotation_error(pose.q[None], frame.q[None])[0])
        return out

    rng = np.random.default_rng(args.seed)
    for share in (0.0, 0.03, 0.05):
        sigma = share * diagonal / np.sqrt(2)
        noisy = truth + sigma[:, None, None] * rng.standard_normal(truth.shape)
        errors = pnp_errors(noisy, np.ones(truth.shape[:2]))
        print(f"PnP on true keypoints + {100 * share:.0f} % noise: E_q mean {np.nanmean(errors):.2f} median {np.nanmedian(errors):.2f} "
              f"deg, posed {np.mean(np.isfinite(errors)):.3f}")

    score = np.array([[float(r[f"kp{k}_conf"]) for k in range(n)] for r in predicted])
    as_evaluated = pnp_errors(estimate, score)
    posed = np.isfinite(as_evaluated)
    sequences = np.array([row["sequence"] for row in predicted])
    print(f"E_q of the evaluation's PnP: mean {np.nanmean(as_evaluated):.2f} median {np.nanmedian(as_evaluated):.2f} deg; "
          f"frames > 90 deg: {np.mean(as_evaluated[posed] > 90):.3f}, holding {np.nansum(as_evaluated[as_evaluated > 90]) / np.nansum(as_evaluated):.2f} of the E_q sum")
    flipped = [s for s in dict.fromkeys(sequences) if np.nanmean(as_evaluated[sequences == s]) > 120]
    record = {}
    if (dataset.root / "dataset.json").is_file():
        record = json.loads((dataset.root / "dataset.json").read_text()).get("sequences", {})
    for s in flipped:
        meta = record.get(s, {})
        about = ", ".join(f"{key} {meta[key]}" for key in ("distance_bin", "background", "lighting", "trajectory") if key in meta)
        print(f"  flipped sequence {s}: mean E_q {np.nanmean(as_evaluated[sequences == s]):.1f} deg ({about})")
    kept = ~np.isin(sequences, flipped)
    print(f"{len(flipped)} sequences above 120 deg ({np.sum(~kept)} frames); mean E_q without them {np.nanmean(as_evaluated[kept]):.2f} deg")
    enough = visible.sum(axis=1) >= 4
    only_visible = pnp_errors(estimate, np.where(visible | ~enough[:, None], score, 0.0))
    hidden_true = pnp_errors(np.where(visible[..., None], estimate, truth), np.where(visible, score, 1.0))
    for label, errors in (("as evaluated", as_evaluated), ("on the visible keypoints only", only_visible),
                          ("with the self-occluded ones replaced by the truth", hidden_true)):
        print(f"PnP {label}: E_q mean {np.nanmean(errors):.2f} deg over the posed frames, "
              f"{np.nanmean(np.where(np.isfinite(errors), errors, 180.0)):.2f} counting failures as 180 deg; "
              f"posed {np.mean(np.isfinite(errors)):.3f}")


if __name__ == "__main__":
    main()
