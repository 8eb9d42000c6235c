"""Inference without annotated boxes: frames in time order, each crop chosen from what came before.

Frames are taken in order, all sequences in lockstep (one frame of each sequence per batch), since
a frame's crop depends on the previous frames. A crop source gives each frame's box
(``box(sequence_index, frame)``) and hears of its pose (``update(...)``): ``CropTracker`` (the
default) takes the boxes file (``--boxes``), else the box of the 3D keypoints projected with the
previous frame's pose; ``inference.track.TrackCrops`` the pose track's prediction. When a source
has nothing (the first frame, or after a lost frame), the frame is detected: the network runs on the whole image scaled into the square input (zero padded), the box of
its confident keypoints is enlarged by ``DETECTION_ENLARGE``, the network runs on that box at
``DETECTION_SCALES`` and the most confident scale's keypoints give the crop of the frame's real
pass (``_TrackedRun.detect``). A frame whose keypoints on a crop from the previous frames are unsure
is tried again at other scales (``_TrackedRun.rescale_unsure``).
"""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from spacepose.config import Config
from spacepose.data.crop import crop_to_image
from spacepose.data.records import Dataset
from spacepose.data.samples import TripletDataset
from spacepose.heatmaps import HeatmapCodec, build_codecs
from spacepose.inference.crops import (
    DETECTION_ENLARGE,
    CropTracker,
    at_least,
    batch_to_image,
    crop_box,
    keypoint_box,
    min_box_side,
)
from spacepose.inference.options import inference_config, needs_oracle_flow
from spacepose.inference.predictions import Predictions, box_diagonals, frame_fields
from spacepose.inference.views import infer_keypoints
from spacepose.pose import PoseEstimate, solve_pose, stack_estimates
from spacepose.progress import progress_bar

# Detection (module docstring): the whole-image keypoints' box at these scales; the most confident
# scale's keypoints, their box enlarged by DETECTION_REFINE_ENLARGE, give the real pass's crop.
DETECTION_SCALES = (1.0, 1.6, 2.5, 4.0)
DETECTION_REFINE_ENLARGE = 1.1
# Below this mean keypoint confidence the scale search has not found the spacecraft: search tiles.
DETECTION_CONFIDENCE = 0.75
# A crop from the previous frames whose keypoints stay below DETECTION_CONFIDENCE may be of the wrong
# scale (a detection that locked onto part of the spacecraft): it is tried again at these scales.
RESCALES = (0.7, 1.6)
TILE_FRACTIONS = (0.5, 0.33)  # tile sides as fractions of the image's shorter side, half-overlapping


@dataclass
class _TrackedRun:
    """What one tracked pass over a split works with: the samples, whose crop boxes it sets before
    each frame is read (``crop_boxes``, keyed by (sequence index, frame index)), the tracker and the
    network."""

    model: torch.nn.Module
    cfg: Config
    codec: HeatmapCodec
    device: torch.device
    dataset: Dataset
    samples: TripletDataset
    crop_boxes: dict[tuple[int, int], np.ndarray]
    crops: CropTracker  # or any crop source with its box / update methods (inference.track.TrackCrops)

    def infer(self, indices: list[int]) -> list[tuple[np.ndarray, np.ndarray, dict[str, torch.Tensor]]]:
        """Samples ``indices`` -> per sample (keypoints (N, 2) image px, confidence (N,), sample)."""
        if not indices:
            return []
        with ThreadPoolExecutor(max(1, self.cfg.data.workers)) as pool:  # OpenCV decodes and warps without the GIL
            items = list(pool.map(self.samples.sample, indices))
        images = torch.stack([item["images"] for item in items])
        if self.device.type == "cuda":
            images = images.pin_memory()
        keypoints, confidence = infer_keypoints(self.model, images, self.cfg, self.codec, self.device)
        affines = np.stack([item["affine"].numpy() for item in items])
        return list(zip(batch_to_image(keypoints, affines), confidence, items))

    def key(self, index: int) -> tuple[int, int]:
        triplet = self.samples.triplets[index]
        return triplet.sequence_index, triplet.target

    def choose_crops(self, indices: list[int]) -> tuple[list[int], list[int]]:
        """Set the crop box of each frame; returns the frames that need a whole-image detection and
        those whose crop the previous frames chose (not the boxes file): those ``rescale_unsure`` may try."""
        detect, rescalable = [], []
        sequences = self.dataset.split(self.samples.split)
        for i in indices:
            key = self.key(i)
            frame = sequences[key[0]].frames[key[1]]
            self.crop_boxes[key], whole_image = self.crops.box(key[0], frame)
            if whole_image:
                detect.append(i)
            elif not self.crops.given(frame):
                rescalable.append(i)
        return detect, rescalable

    def detect(self, indices: list[int]) -> None:
        """Each frame's crop from the whole image: the box of the whole-image pass's more confident
        keypoints (``_confident_box``), tried at ``DETECTION_SCALES``; the box of the keypoints of
        the most confident scale is the crop of the frame's real pass. From the whole image the
        spacecraft is a few px of the input, so only its most confident keypoints place it, and
        their box is smaller than the spacecraft; a crop of the right centre gives the spacecraft's
        extent at 0.85-1.5x the right size but clips it below, and the network's confidence peaks
        near the right size (measured on the demo's frames), hence scales from 1x up. A frame whose
        best scale stays under ``DETECTION_CONFIDENCE`` is searched again over overlapping tiles of
        the image (``_search_tiles``), which see the spacecraft at 2-4x the whole image's resolution."""
        for i, (keypoints, confidence, _) in zip(indices, self.infer(indices)):
            box = _confident_box(keypoints, confidence)
            if box is not None:
                self.crop_boxes[self.key(i)] = box
        first = {i: self.crop_boxes[self.key(i)].copy() for i in indices}
        best = self._best_of(indices, {i: [_scaled_box(first[i], s) for s in DETECTION_SCALES] for i in indices})
        unsure = [i for i in indices if best[i][0] < DETECTION_CONFIDENCE]
        if unsure:
            tiles = _tiles(self.dataset.camera.width, self.dataset.camera.height, self.cfg.data.crop_margin)
            found = self._best_of(unsure, {i: tiles for i in unsure})
            refined = self._best_of(unsure, {i: [_scaled_box(found[i][1], s) for s in (1.0, 1.3)]
                                             for i in unsure if found[i][1] is not None})
            for i in unsure:
                for candidate in (found[i], refined.get(i, (-1.0, None))):
                    if candidate[1] is not None and candidate[0] > best[i][0]:
                        best[i] = candidate
        smallest = min_box_side(self.cfg.data.input_size)
        for i in indices:
            self.crop_boxes[self.key(i)] = at_least(best[i][1] if best[i][1] is not None else first[i], smallest)

    def _best_of(self, indices: list[int], boxes: dict[int, list[np.ndarray]]) -> dict[int, tuple[float, np.ndarray | None]]:
        """For each frame, the crop among its candidate boxes whose keypoints are the most confident:
        (mean confidence, the box of those keypoints enlarged by DETECTION_REFINE_ENLARGE)."""
        best: dict[int, tuple[float, np.ndarray | None]] = {i: (-1.0, None) for i in indices}
        smallest = min_box_side(self.cfg.data.input_size)
        for k in range(max((len(boxes.get(i, [])) for i in indices), default=0)):
            batch = [i for i in indices if k < len(boxes.get(i, []))]
            for i in batch:
                self.crop_boxes[self.key(i)] = at_least(boxes[i][k], smallest)
            for i, (keypoints, confidence, _) in zip(batch, self.infer(batch)):
                score = float(np.nan_to_num(confidence).mean())
                if score > best[i][0]:
                    best[i] = (score, keypoint_box(keypoints, confidence, 0.0, DETECTION_REFINE_ENLARGE))
        return best

    def rescale_unsure(self, indices: list[int], inferred: dict[int, tuple]) -> None:
        """Frames whose keypoints on a crop from the previous frames are unsure (mean confidence
        below DETECTION_CONFIDENCE) tried again at ``RESCALES``: where a scale is more confident, the
        real pass is redone on the box of that scale's keypoints and kept if it is more confident
        than the first (``inferred`` and the crop boxes updated in place). A detection that locked
        onto part of the spacecraft otherwise stays on that part, its keypoints unsure but
        self-consistent, frame after frame (with against without, crops from the track on the
        cross-dataset long sequences: per-frame E_q 4.47 against 5.41 deg, E_t 0.194 against
        0.284 m; benchmarks/results/tracking.md)."""
        def score(i: int) -> float:
            return float(np.nan_to_num(inferred[i][1]).mean())

        unsure = [i for i in indices if score(i) < DETECTION_CONFIDENCE]
        if not unsure:
            return
        first = {i: (self.crop_boxes[self.key(i)].copy(), inferred[i]) for i in unsure}
        best = self._best_of(unsure, {i: [_scaled_box(first[i][0], s) for s in RESCALES] for i in unsure})
        better = [i for i in unsure if best[i][1] is not None and best[i][0] > score(i)]
        smallest = min_box_side(self.cfg.data.input_size)
        for i in unsure:
            self.crop_boxes[self.key(i)] = at_least(best[i][1], smallest) if i in better else first[i][0]
        for i, result in zip(better, self.infer(better)):
            inferred[i] = result
            if score(i) <= float(np.nan_to_num(first[i][1][1]).mean()):
                self.crop_boxes[self.key(i)], inferred[i] = first[i]

    def pose_frames(self, indices: list[int], rescalable: list[int]) -> list[dict[str, Any]]:
        """The real pass on each frame's crop (``rescale_unsure`` for the ``rescalable`` ones), its
        PnP pose, and the tracker told of it."""
        inferred = dict(zip(indices, self.infer(indices)))
        self.rescale_unsure(rescalable, inferred)
        results = []
        for i in indices:
            keypoints, confidence, item = inferred[i]
            key = self.key(i)
            crop_diagonal = box_diagonals(crop_box(item["affine"].numpy(), self.cfg.data.input_size))[0]
            estimate: PoseEstimate = solve_pose(
                keypoints, confidence, self.dataset.keypoints_3d, self.dataset.camera, self.cfg.eval,
                crop_diagonal=crop_diagonal,
            )
            frame = self.dataset.split(self.samples.split)[key[0]].frames[key[1]]
            self.crops.update(key[0], frame, estimate, keypoints, confidence)
            results.append({"keypoints": keypoints, "confidence": confidence, "pose": estimate, "sample": item,
                            "box": self.crop_boxes[key].copy()})
        return results


def _confident_box(keypoints: np.ndarray, confidence: np.ndarray) -> np.ndarray | None:
    """Box of the more confident half of the keypoints (at least 4), enlarged by DETECTION_ENLARGE."""
    finite = np.all(np.isfinite(keypoints), axis=1)
    order = np.argsort(-np.where(finite, np.nan_to_num(confidence), -np.inf), kind="stable")
    keep = order[: max(4, len(order) // 2)]
    keep = keep[finite[keep]]
    if len(keep) < 2:
        return None
    mask = np.zeros(len(keypoints), bool)
    mask[keep] = True
    return keypoint_box(keypoints, np.where(mask, 1.0, 0.0), 0.5, DETECTION_ENLARGE)


def _tiles(width: int, height: int, margin: float) -> list[np.ndarray]:
    """Boxes whose crops (margin x box side) are half-overlapping square tiles of the image, of
    sides ``TILE_FRACTIONS`` of its shorter side."""
    boxes = []
    for fraction in TILE_FRACTIONS:
        side = fraction * min(width, height)
        for y in np.arange(0.0, max(height - side, 0.0) + 1e-9, side / 2):
            for x in np.arange(0.0, max(width - side, 0.0) + 1e-9, side / 2):
                centre, half = np.array([x + side / 2, y + side / 2]), side / (2 * margin)
                boxes.append(np.concatenate([centre - half, centre + half]))
    return boxes


def _scaled_box(box: np.ndarray, scale: float) -> np.ndarray:
    """``box`` (xmin, ymin, xmax, ymax) scaled about its centre."""
    centre, half = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]) / 2 * scale
    return np.concatenate([centre - half, centre + half])


def _frames_in_lockstep(samples: TripletDataset, num_sequences: int) -> list[list[int]]:
    """Sample indices per step: step s holds frame s of every sequence that has one."""
    per_sequence: list[list[int]] = [[] for _ in range(num_sequences)]
    for i, triplet in enumerate(samples.triplets):
        per_sequence[triplet.sequence_index].append(i)
    steps = max((len(o) for o in per_sequence), default=0)
    return [[o[step] for o in per_sequence if step < len(o)] for step in range(steps)]


def predict_tracked(
    model: torch.nn.Module,
    cfg: Config,
    dataset: Dataset,
    split: str,
    device: torch.device | str,
    boxes: dict[str, np.ndarray] | None = None,
    progress: bool = True,
    crops: CropTracker | None = None,
) -> Predictions:
    """Predictions for every frame of a split without annotated boxes (module docstring).

    boxes: optional {filename: (4,) box image px}; frames it lacks are tracked. crops: the crop
    source (default a ``CropTracker`` from the previous pose; ``inference.track.TrackCrops`` crops
    from the pose filter's prediction and tracks the sequence as it goes).
    """
    cfg = inference_config(cfg)
    if needs_oracle_flow(model, cfg):
        raise ValueError("a model with oracle flow needs ground-truth flow extras; tracking cannot provide them")
    model.eval()
    crop_boxes: dict[tuple[int, int], np.ndarray] = {}  # read by the TripletDataset at each sample
    samples = TripletDataset(dataset, split, cfg, train=False, boxes=crop_boxes)
    crops = crops if crops is not None else CropTracker(dataset, cfg.data.crop_margin, boxes)
    run = _TrackedRun(model, cfg, build_codecs(cfg)[0], torch.device(device), dataset, samples, crop_boxes, crops)
    results: list[dict[str, Any] | None] = [None] * len(samples)
    bar = progress_bar(total=len(samples), desc=f"predict {split}", unit="frame", enabled=progress)
    for indices in _frames_in_lockstep(samples, len(dataset.split(split))):
        detect, rescalable = run.choose_crops(indices)
        if detect:
            run.detect(detect)
        for i, result in zip(indices, run.pose_frames(indices, rescalable)):
            results[i] = result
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
        **frame_fields(dataset, split, sequence_index, frame_index),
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


def first_frames(dataset: Dataset, split: str, limit: int | None) -> Dataset:
    """A copy of ``dataset`` whose split keeps the first frames of each sequence, about ``limit`` in
    all (tracking needs consecutive frames, so frames are not spread out here)."""
    sequences = dataset.split(split)
    if limit is None or limit >= sum(len(s) for s in sequences):
        return dataset
    per_sequence = max(1, -(-limit // len(sequences)))
    clone = copy.copy(dataset)
    clone.splits = dict(dataset.splits)
    clone.splits[split] = [type(s)(s.name, s.frames[:per_sequence]) for s in sequences]
    return clone
