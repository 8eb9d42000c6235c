"""Inference: keypoints and poses for image sequences, labelled or not; ``spacepose predict``.

The shared core of ``spacepose evaluate`` and ``spacepose predict``:

- ``infer``: one batch of triplet crops -> decoded keypoints (crop px) and confidences, under
  ``torch.inference_mode`` and, on CUDA, autocast (bf16 unless ``train.amp`` says fp16 / none);
  the heatmaps are averaged over ``eval.test_rotations`` quarter turns of the crops.
- ``predict_loader``: a DataLoader over ``TripletDataset`` (crops from the annotated boxes, as the
  paper assumes) -> ``Predictions`` with image-px keypoints and PnP poses.
- ``predict_tracked``: no boxes in the labels. Frames are taken in order, all sequences in
  lockstep (one frame of each sequence per batch). A frame's crop box comes from, in this order:
  the boxes file (``--boxes``); the previous frame's estimated pose (the box of the 3D keypoints
  projected with it); or a detection when there is neither (the first frame, or after a failed
  pose): the network runs on the whole image scaled into the square input (zero padded), the box
  of its confident keypoints is enlarged by ``DETECTION_ENLARGE`` and the network runs once more on
  that crop; the keypoints of that second pass give the frame's result.

Triplets use the config's gap with clamped edges and every frame as a target, so a prediction
exists for every frame (the submission needs them all).

``spacepose predict --checkpoint CKPT --images DIR --camera camera.json --points points.json --out
preds.csv [--boxes boxes.csv]`` reads ``DIR/<sequence>/<file>`` (or a flat folder: one sequence
named after it), orders frames by the number in the file name, and writes the SPARK submission
schema (``filename, sequence, Tx, Ty, Tz, Qx, Qy, Qz, Qw``; "nan" where PnP failed) plus, beside
it, ``<out stem>_keypoints.csv`` with the keypoints, confidences and PnP outcome of every frame.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from spacepose.config import Config, ConfigError, check_test_rotations
from spacepose.data.crop import crop_to_image
from spacepose.data.records import Camera, Dataset, DataError, Sequence
from spacepose.geometry import bounding_box, project_points
from spacepose.pose import PoseBatch, solve_pose, solve_poses, stack_estimates
from spacepose.report import write_csv, write_predictions_csv
from spacepose.resources import capped_threads

DETECTION_ENLARGE = 1.25  # the detected keypoints' box is enlarged by this before the second pass
PREDICT_SPLIT = "predict"
FPS = 10.0


@dataclass
class Predictions:
    """Per-frame results of one split (F frames, N keypoints), in sequence then frame order.

    sequence, filename: (F,) str; frame_number: (F,) Frame.index; sequence_index, frame_index:
    (F,) positions in ``dataset.split(split)`` and in its frames; keypoints: (F, N, 2) predicted,
    image px; confidence: (F, N) heatmap peaks; gt_keypoints: (F, N, 2) image px (NaN where
    unlabelled); visibility: (F, N) labelled keypoints; q_gt (F, 4), t_gt (F, 3): ground truth
    (NaN where unlabelled); poses: PnP results (None when poses were not solved); boxes: (F, 4)
    crop boxes used, image px.
    """

    sequence: np.ndarray
    filename: np.ndarray
    frame_number: np.ndarray
    sequence_index: np.ndarray
    frame_index: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray
    gt_keypoints: np.ndarray
    visibility: np.ndarray
    q_gt: np.ndarray
    t_gt: np.ndarray
    poses: PoseBatch | None = None
    boxes: np.ndarray | None = None
    image_paths: list[Path] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def labelled(self) -> np.ndarray:
        """(F,) frames with a ground-truth pose."""
        return np.all(np.isfinite(self.q_gt), axis=1) & np.all(np.isfinite(self.t_gt), axis=1)


def concatenate_predictions(parts: list[Predictions]) -> Predictions:
    """One ``Predictions`` from shards of a split (e.g. one per distributed rank), in sequence then
    frame order whatever order the shards came in: the frames a single process would have listed."""
    parts = [p for p in parts if len(p)] or parts[:1]
    arrays = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
              for f in dataclasses.fields(Predictions) if f.name not in ("poses", "boxes", "image_paths")}
    order = np.lexsort((arrays["frame_index"], arrays["sequence_index"]))
    arrays = {k: v[order] for k, v in arrays.items()}
    boxes = None
    if all(p.boxes is not None for p in parts):
        boxes = np.concatenate([p.boxes for p in parts])[order]
    poses = None
    if all(p.poses is not None for p in parts):
        reasons = [r for p in parts for r in p.poses.reasons]
        poses = PoseBatch(
            **{name: np.concatenate([getattr(p.poses, name) for p in parts])[order]
               for name in ("q", "t", "success", "inliers", "reprojection_px")},
            reasons=[reasons[i] for i in order],
        )
    paths = [path for p in parts for path in p.image_paths]
    image_paths = [paths[i] for i in order] if len(paths) == len(order) else paths
    return Predictions(**arrays, poses=poses, boxes=boxes, image_paths=image_paths)


# ----------------------------------------------------------------------------------------------
# Inference on batches


def resolve_device(name: str | None) -> torch.device:
    """"cuda" / "cpu" / None (CUDA when available) -> torch.device; ConfigError for a missing GPU."""
    if name is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"--device {name!r}: not a device name; use cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: CUDA is not available on this machine; use --device cpu")
    return device


def autocast(device: torch.device, cfg: Config) -> contextlib.AbstractContextManager:
    """bf16 (or fp16 per ``train.amp``) autocast on CUDA; nothing on the CPU."""
    if device.type != "cuda" or cfg.train.amp == "none":
        return contextlib.nullcontext()
    dtype = torch.float16 if cfg.train.amp == "fp16" else torch.bfloat16
    return torch.autocast("cuda", dtype=dtype)


def rotate_flow(flow: torch.Tensor, quarter_turns: int) -> torch.Tensor:
    """Flow (..., 2, H, W), (u, v) in px, of crops turned by ``torch.rot90(images, k, (-2, -1))``.

    ``rot90`` by one turn sends pixel (x, y) of a W-wide image to (y, W - 1 - x), so the grid is
    turned the same way and each displacement (u, v) becomes (v, -u).
    """
    k = quarter_turns % 4
    turned = torch.rot90(flow, k, dims=(-2, -1))
    u, v = turned.unbind(dim=-3)
    for _ in range(k):
        u, v = v, -u
    return torch.stack([u, v], dim=-3)


def quarter_turns(rotations: int) -> range:
    """The quarter turns (0..3) of ``rotations`` evenly spaced views: 1 -> 0; 2 -> 0, 2; 4 -> 0..3."""
    return range(0, 4, 4 // rotations)


def turn_averaged_heatmaps(
    model: torch.nn.Module, images: torch.Tensor, flow: torch.Tensor | None, rotations: int
) -> torch.Tensor:
    """The model's final heatmaps (B, N, h, w), float32, averaged over ``rotations`` (1, 2 or 4)
    evenly spaced quarter turns of the crops about their centre (``eval.test_rotations``).

    Each turned view's maps are turned back before averaging. Heatmap pixel centres sit at
    (i + 0.5) x stride - 0.5 crop px, so a turn of the crop is exactly a turn of its heatmap grid.
    Given flow is turned with the crops (``rotate_flow``).
    """
    turns = quarter_turns(rotations)
    total = None
    for k in turns:
        turned_flow = None if flow is None else rotate_flow(flow, k)
        maps = model(torch.rot90(images, k, dims=(-2, -1)), flow=turned_flow)["final"].float()
        maps = torch.rot90(maps, -k, dims=(-2, -1))
        total = maps if total is None else total + maps
    return total / len(turns)


def infer(
    model: torch.nn.Module, images: torch.Tensor, cfg: Config, codec: Any, device: torch.device,
    flow: torch.Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """uint8 (B, 3, 3, H, W) triplet crops -> keypoints (B, N, 2) crop px and confidence (B, N).

    Heatmaps are averaged over ``cfg.eval.test_rotations`` quarter turns of the crops.
    """
    images = images.to(device, non_blocking=True)
    if flow is not None:
        flow = flow.to(device, non_blocking=True)
    with torch.inference_mode(), autocast(device, cfg):
        heatmaps = turn_averaged_heatmaps(model, images, flow, cfg.eval.test_rotations)
    # The codec decodes on the maps' device, in float32.
    return codec.decode(heatmaps)


def with_test_rotations(cfg: Config, rotations: int | None, key: str = "--test-rotations") -> Config:
    """``cfg`` with ``eval.test_rotations`` overridden by ``rotations`` (None: unchanged); ConfigError,
    naming ``key``, when the model's config cannot take that many turns."""
    if rotations is None:
        return cfg
    check_test_rotations(cfg, rotations, key)
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, test_rotations=rotations))


def _batch_to_image(points_crop: np.ndarray, affines: np.ndarray) -> np.ndarray:
    """(B, N, 2) crop px with (B, 2, 3) affines -> (B, N, 2) image px."""
    return np.stack([crop_to_image(p, a) for p, a in zip(points_crop, affines)])


def _needs_oracle_flow(model: torch.nn.Module, cfg: Config) -> bool:
    return bool(getattr(model, "uses_flow", False)) and cfg.model.flow.model == "oracle"


def inference_config(cfg: Config) -> Config:
    """A copy of ``cfg`` with every frame a target and neighbours clamped at the edges."""
    cfg = copy.deepcopy(cfg)
    cfg.data.edge_policy = "clamp"
    cfg.data.target_stride = 1
    return cfg


def _frame_fields(dataset: Dataset, split: str, sequence_index: np.ndarray, frame_index: np.ndarray) -> dict[str, Any]:
    sequences = dataset.split(split)
    frames = [sequences[s].frames[f] for s, f in zip(sequence_index, frame_index)]
    return {
        "sequence": np.array([f.sequence for f in frames], dtype=object),
        "filename": np.array([f.filename for f in frames], dtype=object),
        "frame_number": np.array([f.index for f in frames], dtype=np.int64),
        "image_paths": [f.image_path for f in frames],
    }


def predict_loader(
    model: torch.nn.Module,
    loader: torch.utils.data.DataLoader,
    cfg: Config,
    dataset: Dataset,
    split: str,
    device: torch.device | str,
    solve_poses: bool = True,
    progress: bool = True,
) -> Predictions:
    """Run the model over a DataLoader of ``TripletDataset`` samples and solve PnP per frame.

    The loader may cover any subset of the split (``sequence_index`` / ``frame_index`` identify the
    frames). PnP uses ``dataset.camera`` and ``dataset.keypoints_3d`` with ``cfg.eval``.
    """
    from spacepose.heatmaps import build_codecs
    from spacepose.progress import progress_bar

    device = torch.device(device)
    codec, _ = build_codecs(cfg)
    model.eval()
    oracle = _needs_oracle_flow(model, cfg)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("kp", "conf", "gt", "vis", "q", "t", "seq", "frame", "box")}
    batches: Iterator = iter(progress_bar(loader, desc=f"evaluate {split}", unit="batch", enabled=progress))
    for batch in batches:
        flow = batch["flow"] if oracle else None
        if oracle and flow is None:
            raise ValueError("model.flow.model = oracle needs a loader with with_flow=True")
        keypoints, confidence = infer(model, batch["images"], cfg, codec, device, flow)
        affines = batch["affine"].numpy()
        parts["kp"].append(_batch_to_image(keypoints, affines))
        parts["conf"].append(confidence)
        parts["gt"].append(_batch_to_image(batch["keypoints"].numpy().astype(np.float64), affines))
        parts["vis"].append(batch["visibility"].numpy())
        parts["q"].append(batch["q"].numpy())
        parts["t"].append(batch["t"].numpy())
        parts["seq"].append(batch["sequence_index"].numpy())
        parts["frame"].append(batch["frame_index"].numpy())
        parts["box"].append(np.stack([_crop_box(a, cfg) for a in affines]))
    n = dataset.num_keypoints
    stacked = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in parts.items()}
    keypoints = stacked["kp"].reshape(-1, n, 2)
    confidence = stacked["conf"].reshape(-1, n)
    boxes = stacked["box"].reshape(-1, 4)
    poses = None
    if solve_poses:
        poses = _solve_all(keypoints, confidence, box_diagonals(boxes), dataset, cfg)
    sequence_index = stacked["seq"].astype(np.int64)
    frame_index = stacked["frame"].astype(np.int64)
    return Predictions(
        **_frame_fields(dataset, split, sequence_index, frame_index),
        sequence_index=sequence_index,
        frame_index=frame_index,
        keypoints=keypoints,
        confidence=confidence,
        gt_keypoints=stacked["gt"].reshape(-1, n, 2),
        visibility=stacked["vis"].reshape(-1, n).astype(bool),
        q_gt=stacked["q"].reshape(-1, 4),
        t_gt=stacked["t"].reshape(-1, 3),
        poses=poses,
        boxes=boxes,
    )


def box_diagonals(boxes: np.ndarray) -> np.ndarray:
    """(F, 4) boxes (xmin, ymin, xmax, ymax) -> (F,) diagonals, same unit."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.hypot(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])


def _solve_all(
    keypoints: np.ndarray, confidence: np.ndarray, crop_diagonals: np.ndarray, dataset: Dataset, cfg: Config
) -> PoseBatch:
    if len(keypoints) == 0:
        return stack_estimates([], dataset.num_keypoints)
    return solve_poses(
        keypoints, confidence, dataset.keypoints_3d, dataset.camera, cfg.eval, crop_diagonals=crop_diagonals
    )


def _crop_box(affine: np.ndarray, cfg: Config) -> np.ndarray:
    """The image-px region (xmin, ymin, xmax, ymax) a crop covers."""
    h, w = cfg.data.input_size
    corners = crop_to_image(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]), affine)
    return np.concatenate([corners.min(axis=0), corners.max(axis=0)])


# ----------------------------------------------------------------------------------------------
# Tracking


def detection_box(camera: Camera, margin: float) -> np.ndarray:
    """A box whose crop (side = margin * its larger side) is the whole image, letterboxed."""
    cx, cy = (camera.width - 1) / 2.0, (camera.height - 1) / 2.0
    half_w, half_h = camera.width / (2.0 * margin), camera.height / (2.0 * margin)
    return np.array([cx - half_w, cy - half_h, cx + half_w, cy + half_h])


def keypoint_box(keypoints: np.ndarray, confidence: np.ndarray, min_confidence: float, enlarge: float = 1.0) -> np.ndarray | None:
    """Box of the confident keypoints (at least the 4 most confident), enlarged about its centre."""
    finite = np.all(np.isfinite(keypoints), axis=1)
    keep = finite & (confidence >= min_confidence)
    if keep.sum() < 4:
        order = np.argsort(-np.where(finite, confidence, -np.inf), kind="stable")[:4]
        keep = np.zeros_like(finite)
        keep[order] = True
        keep &= finite
    if keep.sum() < 2:
        return None
    box = bounding_box(keypoints, keep)
    centre = (box[:2] + box[2:]) / 2.0
    half = np.maximum((box[2:] - box[:2]) / 2.0 * enlarge, 2.0)  # never an empty box
    return np.concatenate([centre - half, centre + half])


def pose_box(q: np.ndarray, t: np.ndarray, keypoints_3d: np.ndarray, camera: Camera) -> np.ndarray:
    """Box of the 3D keypoints projected with an estimated pose (image px)."""
    return bounding_box(project_points(q, t, keypoints_3d, camera.K, camera.dist))


def _plausible(box: np.ndarray, camera: Camera) -> bool:
    """A finite box that overlaps the image and is not absurdly large (a wild pose's projection)."""
    if not np.all(np.isfinite(box)):
        return False
    overlaps = box[2] > 0 and box[3] > 0 and box[0] < camera.width - 1 and box[1] < camera.height - 1
    return bool(overlaps and max(box[2] - box[0], box[3] - box[1]) < 2 * max(camera.width, camera.height))


class CropTracker:
    """Where to crop each sequence's next frame (module docstring): the boxes file, else the box of
    the previous frame's estimated pose, else a detection on the whole image."""

    def __init__(self, dataset: Dataset, margin: float, boxes: dict[str, np.ndarray] | None = None):
        self.camera = dataset.camera
        self.keypoints_3d = dataset.keypoints_3d
        self.boxes = boxes or {}
        self.full_image_box = detection_box(dataset.camera, margin)
        self.last_pose: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def box(self, sequence_index: int, filename: str) -> tuple[np.ndarray, bool]:
        """(crop box, whether it is the whole-image detection box) for a sequence's next frame."""
        if filename in self.boxes:
            return np.asarray(self.boxes[filename], dtype=np.float64), False
        if sequence_index in self.last_pose:
            box = pose_box(*self.last_pose[sequence_index], self.keypoints_3d, self.camera)
            if _plausible(box, self.camera):
                return box, False
        return self.full_image_box.copy(), True

    def update(self, sequence_index: int, q: np.ndarray, t: np.ndarray, success: bool) -> None:
        """Remember a frame's pose; a failure makes the next frame re-detect."""
        if success:
            self.last_pose[sequence_index] = (q, t)
        else:
            self.last_pose.pop(sequence_index, None)


def _infer_samples(
    samples: Any, indices: list[int], model: torch.nn.Module, cfg: Config, codec: Any, device: torch.device
) -> list[tuple[np.ndarray, np.ndarray, dict[str, torch.Tensor]]]:
    """Samples ``indices`` of a TripletDataset -> per sample (keypoints (N, 2) image px, confidence, sample)."""
    with ThreadPoolExecutor(max(1, cfg.data.workers)) as pool:  # OpenCV decodes and warps without the GIL
        items = list(pool.map(samples.sample, indices))
    images = torch.stack([item["images"] for item in items])
    if device.type == "cuda":
        images = images.pin_memory()
    keypoints, confidence = infer(model, images, cfg, codec, device)
    affines = np.stack([item["affine"].numpy() for item in items])
    return list(zip(_batch_to_image(keypoints, affines), confidence, items))


def predict_tracked(
    model: torch.nn.Module,
    cfg: Config,
    dataset: Dataset,
    split: str,
    device: torch.device | str,
    boxes: dict[str, np.ndarray] | None = None,
    progress: bool = True,
) -> Predictions:
    """Predictions for every frame of a split without annotated boxes (module docstring).

    boxes: optional {filename: (4,) box image px}; frames it lacks are tracked. Sequences advance in
    lockstep, one frame each per batch, since a frame's crop depends on the previous frame's pose.
    """
    from spacepose.data.samples import TripletDataset
    from spacepose.heatmaps import build_codecs
    from spacepose.progress import progress_bar

    device = torch.device(device)
    cfg = inference_config(cfg)
    if _needs_oracle_flow(model, cfg):
        raise ValueError("a model with oracle flow needs ground-truth flow extras; tracking cannot provide them")
    model.eval()
    codec, _ = build_codecs(cfg)
    crop_boxes: dict[tuple[int, int], np.ndarray] = {}  # read by the TripletDataset at each sample
    samples = TripletDataset(dataset, split, cfg, train=False, boxes=crop_boxes)
    tracker = CropTracker(dataset, cfg.data.crop_margin, boxes)
    sequences = dataset.split(split)
    per_sequence: list[list[int]] = [[] for _ in sequences]
    for i, triplet in enumerate(samples.triplets):
        per_sequence[triplet.sequence_index].append(i)
    results: list[dict[str, Any] | None] = [None] * len(samples)

    bar = progress_bar(total=len(samples), desc=f"predict {split}", unit="frame", enabled=progress)
    for step in range(max((len(o) for o in per_sequence), default=0)):
        indices = [o[step] for o in per_sequence if step < len(o)]
        detect = []
        for i in indices:
            triplet = samples.triplets[i]
            key = (triplet.sequence_index, triplet.target)
            crop_boxes[key], whole_image = tracker.box(triplet.sequence_index, sequences[key[0]].frames[key[1]].filename)
            if whole_image:
                detect.append(i)
        if detect:  # the whole image's keypoints give the crop of the real pass
            for i, (keypoints, confidence, _) in zip(detect, _infer_samples(samples, detect, model, cfg, codec, device)):
                box = keypoint_box(keypoints, confidence, cfg.eval.min_confidence, DETECTION_ENLARGE)
                if box is not None:
                    triplet = samples.triplets[i]
                    crop_boxes[(triplet.sequence_index, triplet.target)] = box
        for i, (keypoints, confidence, item) in zip(indices, _infer_samples(samples, indices, model, cfg, codec, device)):
            triplet = samples.triplets[i]
            crop_diagonal = box_diagonals(_crop_box(item["affine"].numpy(), cfg))[0]
            estimate = solve_pose(
                keypoints, confidence, dataset.keypoints_3d, dataset.camera, cfg.eval, crop_diagonal=crop_diagonal
            )
            tracker.update(triplet.sequence_index, estimate.q, estimate.t, estimate.success)
            results[i] = {"keypoints": keypoints, "confidence": confidence, "pose": estimate, "sample": item,
                          "box": crop_boxes[(triplet.sequence_index, triplet.target)].copy()}
        bar.update(len(indices))
    bar.close()
    return _stack_tracked(results, samples.triplets, dataset, split)


def _stack_tracked(results: list[dict[str, Any]], triplets: list[Any], dataset: Dataset, split: str) -> Predictions:
    """Per-frame results of ``predict_tracked`` (in triplet order) -> Predictions."""
    n = dataset.num_keypoints
    samples = [r["sample"] for r in results]
    sequence_index = np.array([t.sequence_index for t in triplets], dtype=np.int64)
    frame_index = np.array([t.target for t in triplets], dtype=np.int64)
    gt = [crop_to_image(s["keypoints"].numpy().astype(np.float64), s["affine"].numpy()) for s in samples]
    return Predictions(
        **_frame_fields(dataset, split, sequence_index, frame_index),
        sequence_index=sequence_index,
        frame_index=frame_index,
        keypoints=np.array([r["keypoints"] for r in results]).reshape(-1, n, 2),
        confidence=np.array([r["confidence"] for r in results]).reshape(-1, n),
        gt_keypoints=np.array(gt).reshape(-1, n, 2),
        visibility=np.array([s["visibility"].numpy() for s in samples], dtype=bool).reshape(-1, n),
        q_gt=np.array([s["q"].numpy() for s in samples]).reshape(-1, 4),
        t_gt=np.array([s["t"].numpy() for s in samples]).reshape(-1, 3),
        poses=stack_estimates([r["pose"] for r in results], n),
        boxes=np.array([r["box"] for r in results]).reshape(-1, 4),
    )


# ----------------------------------------------------------------------------------------------
# Output files


def write_keypoints_csv(path: Path, predictions: Predictions) -> None:
    """Per frame: filename, sequence, frame, pose_success, reason, reprojection_px, crop box, then
    kp{i}_u, kp{i}_v (image px), kp{i}_conf, kp{i}_inlier for each keypoint."""
    n = predictions.keypoints.shape[1]
    header = ["filename", "sequence", "frame", "pose_success", "reason", "reprojection_px",
              "box_xmin", "box_ymin", "box_xmax", "box_ymax"]
    for i in range(n):
        header += [f"kp{i}_u", f"kp{i}_v", f"kp{i}_conf", f"kp{i}_inlier"]
    poses = predictions.poses
    boxes = predictions.boxes if predictions.boxes is not None else np.full((len(predictions), 4), np.nan)
    rows = []
    for f in range(len(predictions)):
        row: list[Any] = [predictions.filename[f], predictions.sequence[f], int(predictions.frame_number[f])]
        if poses is not None:
            row += [int(poses.success[f]), poses.reasons[f], float(poses.reprojection_px[f])]
        else:
            row += ["", "poses not solved", float("nan")]
        row += [float(v) for v in boxes[f]]
        for i in range(n):
            inlier = int(poses.inliers[f, i]) if poses is not None else ""
            row += [float(predictions.keypoints[f, i, 0]), float(predictions.keypoints[f, i, 1]),
                    float(predictions.confidence[f, i]), inlier]
        rows.append(row)
    write_csv(path, header, rows, digits=9)


def write_predictions(path: Path, predictions: Predictions) -> None:
    """The SPARK submission CSV of ``predictions`` (nan rows where PnP failed)."""
    poses = predictions.poses
    if poses is None:
        q = np.full((len(predictions), 4), np.nan)
        t = np.full((len(predictions), 3), np.nan)
    else:
        q, t = poses.q, poses.t
    write_predictions_csv(path, list(predictions.filename), list(predictions.sequence), q, t)


# ----------------------------------------------------------------------------------------------
# Unlabelled image folders


def read_boxes_csv(path: Path) -> dict[str, np.ndarray]:
    """``filename, bbox_xmin, bbox_ymin, bbox_xmax, bbox_ymax`` (image px) -> {filename: (4,) box}."""
    path = Path(path)
    columns = ("filename", "bbox_xmin", "bbox_ymin", "bbox_xmax", "bbox_ymax")
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            missing = [c for c in columns if c not in (reader.fieldnames or [])]
            if missing:
                raise DataError(f"{path}: missing columns {missing}; found {reader.fieldnames}")
            boxes = {}
            for row_number, row in enumerate(reader, start=1):
                try:
                    box = np.array([float(row[c]) for c in columns[1:]])
                except (TypeError, ValueError):
                    raise DataError(f"{path}: row {row_number}: box values must be numbers, got {[row[c] for c in columns[1:]]}") from None
                if not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
                    raise DataError(f"{path}: row {row_number}: expected finite xmin < xmax and ymin < ymax, got {box.tolist()}")
                boxes[row["filename"]] = box
    except OSError as exc:
        raise DataError(f"cannot read boxes file {path}: {exc.strerror}") from None
    return boxes


def image_folder_dataset(images: Path, camera: Camera, keypoints_3d: np.ndarray, names: list[str]) -> Dataset:
    """Unlabelled frames of ``images/<sequence>/<file>``, or of a flat folder (one sequence named
    after the folder), as a Dataset with the single split "predict"; frames ordered by file number."""
    from spacepose.data.table import group_sequences, list_images, scan_image_frames

    images = Path(images)
    if not images.is_dir():
        raise DataError(f"{images}: image folder not found")
    folders = [images] if list_images(images) else None
    frames = scan_image_frames(images, FPS, folders)
    sequences: dict[str, Sequence] = group_sequences(frames, images)
    return Dataset(
        root=images, source="images", camera=camera, keypoints_3d=np.asarray(keypoints_3d, dtype=np.float64),
        keypoint_names=list(names), splits={PREDICT_SPLIT: list(sequences.values())}, fps=FPS,
    )


def check_keypoint_count(dataset: Dataset, cfg: Config, checkpoint: Path | str) -> None:
    """DataError when the dataset's 3D keypoints do not match the checkpoint's keypoint count."""
    if dataset.num_keypoints != cfg.num_keypoints:
        raise DataError(
            f"checkpoint {checkpoint} predicts {cfg.num_keypoints} keypoints but the keypoint file of "
            f"{dataset.root} has {dataset.num_keypoints}; pass --points with the {cfg.num_keypoints} "
            "3D keypoints the model was trained on"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file or run folder")
    parser.add_argument("--images", type=Path, required=True, help="DIR/<sequence>/<file> or a flat folder of frames")
    parser.add_argument("--camera", type=Path, required=True, help="camera.json (cameraMatrix, distCoeffs, Nu, Nv)")
    parser.add_argument("--points", type=Path, required=True, help="points.json: the 3D keypoints of the model")
    parser.add_argument("--out", type=Path, required=True, help="predictions CSV (SPARK submission schema)")
    parser.add_argument("--boxes", type=Path, default=None,
                        help="CSV of filename,bbox_xmin,bbox_ymin,bbox_xmax,bbox_ymax (else boxes are tracked)")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=None,
                        help="average the heatmaps over this many quarter turns of each crop "
                             "(default: the config's eval.test_rotations)")


def run(args: argparse.Namespace) -> int:
    from spacepose.checkpoint import CheckpointError, load_model
    from spacepose.data.table import read_camera_json, read_image_size, list_images, read_points_json

    device = resolve_device(args.device)
    try:
        model, cfg = load_model(args.checkpoint, device)
    except CheckpointError as exc:  # one clear line from the CLI, no traceback
        raise DataError(str(exc)) from None
    cfg = with_test_rotations(cfg, args.test_rotations)
    keypoints_3d, names = read_points_json(args.points)
    images = Path(args.images)
    if not images.is_dir():
        raise DataError(f"{images}: image folder not found")
    folders = [images] + sorted(p for p in images.iterdir() if p.is_dir())
    first = next((p for d in folders for p in list_images(d)), None)
    camera = read_camera_json(args.camera, default_size=read_image_size(first) if first else None)
    dataset = image_folder_dataset(images, camera, keypoints_3d, names)
    check_keypoint_count(dataset, cfg, args.checkpoint)
    boxes = read_boxes_csv(args.boxes) if args.boxes is not None else None
    if cfg.train.threads > 0 and device.type == "cpu":
        torch.set_num_threads(capped_threads(cfg.train.threads))
    predictions = predict_tracked(model, cfg, dataset, PREDICT_SPLIT, device, boxes=boxes)
    write_predictions(args.out, predictions)
    keypoints_path = args.out.with_name(f"{args.out.stem}_keypoints.csv")
    write_keypoints_csv(keypoints_path, predictions)
    poses = predictions.poses
    failed = int((~poses.success).sum()) if poses is not None else len(predictions)
    print(
        f"spacepose predict: {len(predictions)} frames in {len(dataset.split(PREDICT_SPLIT))} sequences; "
        f"{failed} without a pose; wrote {args.out} and {keypoints_path}"
    )
    return 0
