"""Whether rendering the known mesh tells a tracked pose from its half-turns in the image itself.

    python benchmarks/render_compare.py --data runs/shift/seed0/looks/camera \
        --predictions runs/adapt-long/seed0/ARM/camera/ma-train-160/eval-before/predictions.csv [--refine shift|full]

The look-alike attitudes (``track.lookalikes``: half a turn about a body axis) are where the
models' large errors are: a whole sequence read half a turn off. The tracker and the test-time
views choose between a pose and its half-turns from the network's own keypoints; this script asks
whether the image can choose instead, given the mesh (the built-in Proba-2-like model, which
points.json must describe).

The score of a pose is lighting-free: the mesh drawn at the pose cuts the box into regions (one per
part and flat face: a flat face under one distant light has one brightness, whatever the light, the
materials or the camera's tone curve), and the score is the share of the image's variance inside
the box (labelled box grown by 10 % a side) that the regions' means explain, per RGB channel,
averaged (1 - within-region / total sum of squares; 0..1, higher explains more).

For every frame of ``--predictions`` (an evaluation's per-frame poses: ``spacepose evaluate``'s
predictions.csv) that is wrong (E_q > 30 deg), and a seeded ``--right-share`` of those that are
right, the pose and its half-turns (``tracking.lookalikes.lookalike_pose``) are scored, optionally
each first moved to its best score by coordinate search (``--refine shift``: image x, y and range;
``full``: also three rotation axes; steps 2 -> 1 -> 0.5 px and 1 % -> 0.5 % range, 6 -> 3 -> 1.5 deg).
Printed: how often the label outscores the wrong pose itself (whether the image holds the answer at
all); the share of wrong frames where the best-scored hypothesis is within 30 deg of the label
(fixed), of right frames where it still is (kept), and the same when a hypothesis replaces the pose
only if it scores higher by a margin; and, at the labelled poses of ``--labelled`` frames, how often
the label outscores its own half-turns (the score's ceiling: every hypothesis exactly placed).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from spacepose.config import TrackConfig
from spacepose.data import load_dataset
from spacepose.data.records import Camera, Frame
from spacepose.geometry import matrix_to_quat, quat_to_matrix, rotvec_to_quat
from spacepose.metrics import rotation_error
from spacepose.synthetic.restyle import points_match_model, polygon_model, read_rgb, visible_triangles
from spacepose.tracking.lookalikes import lookalike_pose, lookalikes_from_config

Refine = Literal["none", "shift", "full"]
WRONG_DEG = 30.0
MARGINS = (0.0, 0.02, 0.05)


def region_map(q: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """(H, W) int32: 0 background, k > 0 the k-th (part, flat face) region of the mesh at pose (q, t)."""
    uv, normal, part = visible_triangles(polygon_model(), q, t, camera)
    face = np.round((normal + 1.0) * 4.0).astype(np.int64) @ np.array([100, 10, 1])
    _, region = np.unique(part * 1000 + face, return_inverse=True)
    out = np.zeros((camera.height, camera.width), np.int32)
    for corners, label in zip(np.rint(uv * 16).astype(np.int32), region + 1):
        cv2.fillConvexPoly(out, corners, int(label), cv2.LINE_8, 4)  # no anti-aliasing: labels, not colours
    return out


def explained_share(image: np.ndarray, regions: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """The share of ``image``'s (H, W, 3) variance inside ``box`` (x0, y0, x1, y1) that ``regions``'
    means explain, averaged over the channels."""
    x0, y0, x1, y1 = box
    labels = regions[y0:y1, x0:x1].ravel()
    shares = []
    for channel in range(image.shape[2]):
        values = image[y0:y1, x0:x1, channel].ravel()
        count = np.bincount(labels)
        total = np.bincount(labels, values)
        within = (np.bincount(labels, values * values) - total**2 / np.maximum(count, 1)).sum()
        spread = ((values - values.mean()) ** 2).sum()
        shares.append(1.0 - within / max(spread, 1e-9))
    return float(np.mean(shares))


def moves(refine: Refine) -> list[tuple[int, float]]:
    """(degree of freedom, sign) pairs the search tries: 0-2 rotation axes, 3-4 image x / y, 5 range."""
    dofs = {"none": [], "shift": [3, 4, 5], "full": [0, 1, 2, 3, 4, 5]}[refine]
    return [(dof, sign) for dof in dofs for sign in (1.0, -1.0)]


def moved(R: np.ndarray, t: np.ndarray, dof: int, sign: float, step: tuple[float, float], focal_px: float):
    """(R, t) after one step of ``dof``: a camera-axis rotation of step[0] deg, an image shift of
    step[1] px at the target's range, or the range times 1 +- step[1] %."""
    if dof < 3:
        rotvec = np.zeros(3)
        rotvec[dof] = np.radians(step[0]) * sign
        return quat_to_matrix(rotvec_to_quat(rotvec)) @ R, t
    t = t.copy()
    if dof < 5:
        t[dof - 3] += sign * step[1] * t[2] / focal_px
        return R, t
    return R, t * (1.0 + sign * step[1] * 0.01)


def best_score(q, t, image, box, camera: Camera, refine: Refine) -> tuple[np.ndarray, float]:
    """(q, score) of pose (q, t) moved by coordinate ascent to its best score (``refine``'s moves)."""
    R, t = quat_to_matrix(q), np.asarray(t, dtype=np.float64)
    best = explained_share(image, region_map(q, t, camera), box)
    for step in ((6.0, 2.0), (3.0, 1.0), (1.5, 0.5)):
        improved = bool(moves(refine))
        while improved:
            improved = False
            for dof, sign in moves(refine):
                R2, t2 = moved(R, t, dof, sign, step, float(camera.K[0, 0]))
                score = explained_share(image, region_map(matrix_to_quat(R2), t2, camera), box)
                if score > best + 1e-4:
                    best, R, t, improved = score, R2, t2, True
    return matrix_to_quat(R), best


def grown_box(frame: Frame, camera: Camera) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = frame.bbox
    dx, dy = 0.1 * (x1 - x0), 0.1 * (y1 - y0)
    return (int(max(0, x0 - dx)), int(max(0, y0 - dy)), int(min(camera.width, x1 + dx)), int(min(camera.height, y1 + dy)))


def frame_image(frame: Frame, camera: Camera) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """``frame``'s image as float RGB and its grown box: read once, scored for every hypothesis."""
    return read_rgb(frame.image_path).astype(np.float64), grown_box(frame, camera)


def hypotheses_scored(q, t, frame: Frame, seen, dataset, lookalikes, refine: Refine) -> tuple[list[float], list[float]]:
    """E_q (deg) of the pose and of each half-turn after the search, and their scores in ``seen``
    (``frame_image``)."""
    poses = [(q, t)] + [lookalike_pose(q, t, look, dataset.keypoints_3d) for look in lookalikes]
    scored = [best_score(pq, pt, *seen, dataset.camera, refine) for pq, pt in poses]
    errors = [float(np.degrees(rotation_error(sq[None], frame.q[None])[0])) for sq, _ in scored]
    return errors, [s for _, s in scored]


def read_predictions(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """filename -> (q xyzw, t m) of an evaluation's predictions.csv, NaN rows (no pose) left out."""
    out = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            q = np.array([float(row[k]) for k in ("Qx", "Qy", "Qz", "Qw")])
            t = np.array([float(row[k]) for k in ("Tx", "Ty", "Tz")])
            if np.all(np.isfinite(q)) and np.all(np.isfinite(t)):
                out[row["filename"]] = (q, t)
    return out


def report(results: list[tuple[float, list[float], list[float]]]) -> None:
    """Print the fixed and kept shares, for each replacement margin."""
    wrong = [r for r in results if r[0] > WRONG_DEG]
    right = [r for r in results if r[0] <= WRONG_DEG]
    print(f"wrong frames {len(wrong)} (a hypothesis within {WRONG_DEG:.0f} deg after the search: "
          f"{np.mean([min(r[1]) <= WRONG_DEG for r in wrong]):.1%}); right frames scored {len(right)}")
    for margin in MARGINS:
        def chosen(r):
            k = int(np.argmax(r[2]))
            return r[1][k] if r[2][k] - r[2][0] > margin else r[1][0]
        fixed = np.mean([chosen(r) <= WRONG_DEG for r in wrong]) if wrong else float("nan")
        kept = np.mean([chosen(r) <= WRONG_DEG for r in right]) if right else float("nan")
        print(f"  replace when higher by > {margin:.2f}: wrong fixed {fixed:.1%}, right kept {kept:.1%}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--predictions", type=Path, required=True, help="an evaluation's predictions.csv of that split")
    parser.add_argument("--refine", choices=["none", "shift", "full"], default="none")
    parser.add_argument("--right-share", type=float, default=0.1, help="share of the right frames scored (seeded)")
    parser.add_argument("--labelled", type=int, default=200, help="frames whose labelled pose is scored against its half-turns")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    dataset = load_dataset(args.data)
    if not points_match_model(dataset):
        raise SystemExit(f"{args.data}: points.json is not the built-in model's; this script renders that model")
    frames = [f for sequence in dataset.split(args.split) for f in sequence.frames]
    predictions = read_predictions(args.predictions)
    lookalikes = lookalikes_from_config([list(r) for r in TrackConfig().lookalikes], dataset.keypoints_3d)
    rng = np.random.default_rng(args.seed)
    results, label_wins = [], []
    for frame in frames:
        if frame.filename not in predictions:
            continue
        q, t = predictions[frame.filename]
        error = float(np.degrees(rotation_error(q[None], frame.q[None])[0]))
        if error <= WRONG_DEG and rng.uniform() >= args.right_share:
            continue
        seen = frame_image(frame, dataset.camera)
        results.append((error, *hypotheses_scored(q, t, frame, seen, dataset, lookalikes, args.refine)))
        if error > WRONG_DEG:  # unmoved: the label against the wrong pose itself
            label_wins.append(best_score(frame.q, frame.t, *seen, dataset.camera, "none")[1]
                              > best_score(q, t, *seen, dataset.camera, "none")[1])
    report(results)
    print(f"wrong frames: the label outscores the wrong pose on {np.mean(label_wins):.1%}")
    chosen = rng.choice(len(frames), size=min(args.labelled, len(frames)), replace=False)
    wins = [np.argmax(hypotheses_scored(frames[i].q, frames[i].t, frames[i], frame_image(frames[i], dataset.camera),
                                        dataset, lookalikes, "none")[1]) == 0 for i in chosen]
    print(f"labelled poses: the label outscores its half-turns on {np.mean(wins):.1%} of {len(wins)} frames")


if __name__ == "__main__":
    main()
