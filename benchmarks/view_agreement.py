"""Whether the test-time views' own poses flag the frames whose averaged pose is wrong.

    python benchmarks/view_agreement.py --checkpoint RUN/ma/best.pt --data DATA [--split train] [--sequences 160]

The cpu preset averages the heatmaps of four quarter turns of each crop (``eval.test_rotations``).
A look-alike half-turn is rarely read by all four views (benchmarks/results/evaluation.md): so the
views' disagreement is a label-free warning. For every frame of the split's first ``--sequences``
sequences (crops from the labelled boxes, as ``spacepose evaluate`` crops) this script solves the
evaluation's PnP on the averaged maps and on each view's own maps, and takes the frame's *view
spread*: the largest angle (deg) between a view's pose and the averaged one (180 where a PnP
fails). It prints, per spread threshold, the share of frames flagged, the share of the wrong frames
(E_q of the averaged pose > 30 deg) and of the good ones (< 10 deg) flagged, and the mean E_q of the
frames left. Labels are read only to score the flag.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from half_turns import errors_deg, split_loader  # benchmarks/half_turns.py: E_q (a failure 180 deg), the split's samples
from spacepose.data.crop import crop_to_image
from spacepose.heatmaps import build_codecs
from spacepose.inference import box_diagonals
from spacepose.inference.views import quarter_turns
from spacepose.pose import solve_pose

THRESHOLDS_DEG = (5.0, 10.0, 20.0, 45.0)
WRONG_DEG, GOOD_DEG = 30.0, 10.0


def view_maps(model: torch.nn.Module, images: torch.Tensor, rotations: int) -> list[np.ndarray]:
    """Each quarter-turned view's final maps (B, N, h, w), turned back onto the crop's grid."""
    maps = []
    for k in quarter_turns(rotations):
        view = model(torch.rot90(images, k, dims=(-2, -1)), flow=None)["final"].float()
        maps.append(torch.rot90(view, -k, dims=(-2, -1)).numpy())
    return maps


def frame_rotations(model, cfg, dataset, loader) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(averaged pose q (F, 4), views' q (F, V, 4), true q (F, 4)); NaN where a PnP fails."""
    codec, _ = build_codecs(cfg)
    height, width = cfg.data.input_size
    averaged, views, truth = [], [], []
    with torch.inference_mode():
        for batch in loader:
            maps = view_maps(model, batch["images"], cfg.eval.test_rotations)
            decoded = [codec.decode(m) for m in [np.mean(maps, axis=0)] + maps]
            for i, affine in enumerate(batch["affine"].numpy()):
                corners = crop_to_image(np.array([[-0.5, -0.5], [width - 0.5, height - 0.5]]), affine)
                diagonal = box_diagonals(np.concatenate([corners.min(axis=0), corners.max(axis=0)]))[0]
                qs = []
                for keypoints, confidence in decoded:
                    pose = solve_pose(crop_to_image(keypoints[i], affine), confidence[i], dataset.keypoints_3d,
                                      dataset.camera, cfg.eval, crop_diagonal=diagonal)
                    qs.append(pose.q if pose.success else np.full(4, np.nan))
                averaged.append(qs[0])
                views.append(qs[1:])
            truth.append(batch["q"].numpy())
    return np.array(averaged), np.array(views), np.concatenate(truth)


def view_spread(averaged: np.ndarray, views: np.ndarray) -> np.ndarray:
    """(F,) the largest angle (deg) between a view's pose and the averaged one; 180 on a failure."""
    spread = np.zeros(len(averaged))
    posed = np.all(np.isfinite(averaged), axis=1)
    spread[~posed] = 180.0
    for v in range(views.shape[1]):
        angle = np.full(len(averaged), 180.0)
        angle[posed] = errors_deg(views[posed, v], averaged[posed])
        spread = np.maximum(spread, angle)
    return spread


def share(flags: np.ndarray) -> str:
    """The share of True in ``flags`` as a percentage, "-" for none at all."""
    return f"{flags.mean():.1%}" if flags.size else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--sequences", type=int, default=None, help="only the split's first N sequences")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    model, cfg, dataset, loader = split_loader(args.checkpoint, args.data, args.split, args.sequences)
    averaged, views, truth = frame_rotations(model, cfg, dataset, loader)
    error, spread = errors_deg(averaged, truth), view_spread(averaged, views)
    wrong, good = error > WRONG_DEG, error < GOOD_DEG
    print(f"{len(error)} frames of {args.data} / {args.split}, {views.shape[1]} views; E_q mean {error.mean():.2f} deg; "
          f"wrong (> {WRONG_DEG:g} deg) {wrong.mean():.1%}, good (< {GOOD_DEG:g} deg) {good.mean():.1%}")
    print("| view spread > (deg) | frames flagged | of the wrong flagged | of the good flagged | E_q mean of the rest (deg) |")
    print("|---|---|---|---|---|")
    for threshold in THRESHOLDS_DEG:
        flag = spread > threshold
        print(f"| {threshold:g} | {share(flag)} | {share(flag[wrong])} | {share(flag[good])} | "
              f"{error[~flag].mean() if (~flag).any() else float('nan'):.2f} |")


if __name__ == "__main__":
    main()
