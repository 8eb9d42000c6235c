"""What resolving the half-turn flips could give, and whether the network's heatmaps or the
sequence's other frames can resolve them.

    python benchmarks/half_turns.py --checkpoint runs/demo/ma/best.pt --data runs/demo/data
    python benchmarks/half_turns.py --checkpoint runs/demo/ma/best.pt --data runs/demo/data --split train --sequences 160

The demo's mean E_q is dominated by frames whose pose is off by about half a turn
(benchmarks/results/evaluation.md, "the E_q tail is whole sequences turned half a turn"). For every
frame of the split this script runs the checkpoint (its ``eval.test_rotations``, crops from the
labelled boxes as ``spacepose evaluate`` does), decodes the keypoints and solves the pose with the
evaluation's PnP, then forms the three *half-turn hypotheses* R(q) R_a(180 deg) for the body axes
a = x, y, z (t kept: the body origin is where the keypoints' fit puts it) and prints E_q (deg; a
PnP failure counts 180):

- as evaluated;
- best of the four hypotheses, chosen with the ground truth: the most any half-turn resolver
  could give;
- the hypothesis with the most heatmap support, the sum over keypoints of each final heatmap
  (normalised to its peak) at the hypothesis' projection of that keypoint: whether the maps hold
  the right answer as a second mode;
- per-sequence temporal smoothing: each frame's rotation replaced by the chordal L1 mean
  (Weiszfeld) of the rotations within +-k frames of it (k = 1, 3, 5): whether the flips are
  isolated frames that the sequence outvotes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from spacepose.data import load_dataset
from spacepose.data.crop import crop_to_image, image_to_crop
from spacepose.data.samples import TripletDataset
from spacepose.geometry import (
    matrix_to_quat,
    project_points,
    quat_from_axis_angle,
    quat_multiply,
    quat_to_matrix,
)
from spacepose.heatmaps import build_codecs, input_to_heatmap
from spacepose.inference import box_diagonals, inference_config, turn_averaged_heatmaps
from spacepose.metrics import rotation_error
from spacepose.models.loading import load_model
from spacepose.pose import solve_pose

HALF_TURNS = [np.array([0.0, 0.0, 0.0, 1.0])] + [quat_from_axis_angle(axis, np.pi) for axis in np.eye(3)]


def bilinear(heatmap: np.ndarray, point_hm: np.ndarray) -> float:
    """Bilinear value of a (h, w) map at a heatmap-px point; 0 outside the map."""
    h, w = heatmap.shape
    x, y = point_hm
    if not (0.0 <= x <= w - 1 and 0.0 <= y <= h - 1):
        return 0.0
    x0, y0 = min(int(x), w - 2), min(int(y), h - 2)
    ax, ay = x - x0, y - y0
    top = (1 - ax) * heatmap[y0, x0] + ax * heatmap[y0, x0 + 1]
    bottom = (1 - ax) * heatmap[y0 + 1, x0] + ax * heatmap[y0 + 1, x0 + 1]
    return float((1 - ay) * top + ay * bottom)


def project_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to a 3x3 matrix."""
    u, _, vt = np.linalg.svd(matrix)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def chordal_l1_mean(rotations: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Robust mean of (M, 3, 3) rotations: Weiszfeld iterations on the chordal distance."""
    estimate = project_rotation(rotations.mean(axis=0))
    for _ in range(iterations):
        distance = np.linalg.norm((rotations - estimate).reshape(len(rotations), -1), axis=1) + 1e-9
        estimate = project_rotation((rotations / distance[:, None, None]).sum(axis=0))
    return estimate


def errors_deg(q_pred: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """(F,) E_q in degrees; a NaN prediction (PnP failure) counts 180."""
    posed = np.all(np.isfinite(q_pred), axis=1)
    out = np.full(len(q_true), 180.0)
    out[posed] = np.degrees(rotation_error(q_pred[posed], q_true[posed]))
    return out


def split_loader(checkpoint: Path, data: Path, split: str, sequences: int | None):
    """(model, its inference config, the dataset, a loader of the split's first ``sequences``
    sequences' samples (all for None), cropped from the labelled boxes as ``spacepose evaluate`` crops)."""
    model, cfg = load_model(checkpoint)
    cfg = inference_config(cfg)
    dataset = load_dataset(data)
    samples = TripletDataset(dataset, split, cfg, train=False)
    kept = [i for i, triplet in enumerate(samples.triplets) if sequences is None or triplet.sequence_index < sequences]
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(samples, kept), batch_size=cfg.eval.batch_size, num_workers=0)
    return model, cfg, dataset, loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--sequences", type=int, default=None, help="only the split's first N sequences (e.g. of train)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    model, cfg, dataset, loader = split_loader(args.checkpoint, args.data, args.split, args.sequences)
    codec, _ = build_codecs(cfg)
    height, width = cfg.data.input_size
    stride = cfg.data.heatmap.stride
    points_3d = dataset.keypoints_3d
    K = np.asarray(dataset.camera.K, dtype=np.float64)
    dist = np.asarray(dataset.camera.dist, dtype=np.float64) if len(dataset.camera.dist) else None

    hypotheses, support, q_true, sequence, frame = [], [], [], [], []
    with torch.inference_mode():
        for batch in loader:
            maps = turn_averaged_heatmaps(model, batch["images"], None, cfg.eval.test_rotations).numpy()
            keypoints, confidence = codec.decode(maps)
            peaks = maps.reshape(*maps.shape[:2], -1).max(axis=2) + 1e-6
            for i, affine in enumerate(batch["affine"].numpy()):
                corners = crop_to_image(np.array([[-0.5, -0.5], [width - 0.5, height - 0.5]]), affine)
                diagonal = box_diagonals(np.concatenate([corners.min(axis=0), corners.max(axis=0)]))[0]
                pose = solve_pose(crop_to_image(keypoints[i], affine), confidence[i], points_3d, dataset.camera,
                                  cfg.eval, crop_diagonal=diagonal)
                rows, scores = [], []
                for turn in HALF_TURNS:
                    if not pose.success:
                        rows.append(np.full(4, np.nan))
                        scores.append(-1.0)
                        continue
                    q = quat_multiply(pose.q, turn)
                    projected = input_to_heatmap(image_to_crop(project_points(q, pose.t, points_3d, K, dist), affine), stride)
                    rows.append(q)
                    scores.append(sum(bilinear(maps[i, k], projected[k]) / peaks[i, k] for k in range(len(points_3d))))
                hypotheses.append(rows)
                support.append(scores)
            q_true.append(batch["q"].numpy())
            sequence.append(batch["sequence_index"].numpy())
            frame.append(batch["frame_index"].numpy())
    hypotheses, support = np.array(hypotheses), np.array(support)
    q_true, sequence, frame = np.concatenate(q_true), np.concatenate(sequence), np.concatenate(frame)
    per_hypothesis = np.stack([errors_deg(hypotheses[:, h], q_true) for h in range(len(HALF_TURNS))], axis=1)

    def line(label: str, errors: np.ndarray) -> None:
        print(f"{label:<58} E_q mean {errors.mean():6.2f}  median {np.median(errors):5.2f}  "
              f"frames > 90 deg {np.mean(errors > 90):.3f}")

    print(f"{len(q_true)} frames of {args.data} / {args.split}; {cfg.eval.test_rotations} test-time turns")
    line("as evaluated", per_hypothesis[:, 0])
    line("best of it and its three half-turns (chosen by the truth)", per_hypothesis.min(axis=1))
    chosen = support.argmax(axis=1)
    line("the hypothesis with the most heatmap support", per_hypothesis[np.arange(len(chosen)), chosen])
    print("  heatmap support picks (as evaluated, x, y, z):", np.bincount(chosen, minlength=4).tolist())
    posed = np.all(np.isfinite(hypotheses[:, 0]), axis=1)
    matrices = np.full((len(posed), 3, 3), np.nan)
    matrices[posed] = quat_to_matrix(hypotheses[posed, 0])
    for half_window in (1, 3, 5):
        smoothed = hypotheses[:, 0].copy()
        for s in np.unique(sequence):
            order = np.flatnonzero(sequence == s)
            order = order[np.argsort(frame[order])]
            for position, f in enumerate(order):
                window = order[max(0, position - half_window): position + half_window + 1]
                window = window[posed[window]]
                if len(window):
                    smoothed[f] = matrix_to_quat(chordal_l1_mean(matrices[window]))
        line(f"per-sequence robust mean over +-{half_window} frames", errors_deg(smoothed, q_true))


if __name__ == "__main__":
    main()
