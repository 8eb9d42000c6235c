"""Sequence inference: the frames of a split in time order, each cropped where what came before it
says the spacecraft is, posed by PnP. ``predict``, ``track`` and ``evaluate --crop tracked`` all go
through ``pose_sequences``, with the same crop source by default (``default_crop_source``), so the
same frames give the same per-frame poses whichever command asks.

Frames go in lockstep over the sequences (one frame of each sequence per batch), since a frame's
crop depends on the previous frames. For each frame the crop source (``inference.crops.CropSource``)
gives a box, or None when nothing places the frame; then the frame is searched for on the whole
image (``inference.search``), at most once per run of such frames: the next frames of the run are
cropped around the last frame's keypoints, and searched again only every ``track.search_every``
frames of the run. An unsure model (imagery it was not trained on) thus costs a few network passes a
frame instead of the ~50 of a search. A crop from the earlier frames whose keypoints stay unsure is
tried at ``track.rescales`` (``search.rescale_unsure``). ``SequenceRun.passes`` counts the passes.
"""

from __future__ import annotations

import copy
import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from spacepose.config import Config, EvalConfig
from spacepose.data.crop import crop_to_image
from spacepose.data.records import Camera, Dataset
from spacepose.data.samples import TripletDataset
from spacepose.heatmaps import HeatmapCodec, build_codecs
from spacepose.inference import search
from spacepose.inference.crops import (
    BoxesFileCrops,
    CropSource,
    at_least,
    batch_to_image,
    crop_box,
    detection_box,
    keypoint_box,
    min_box_side,
    plausible_box,
)
from spacepose.inference.options import inference_config, needs_oracle_flow
from spacepose.inference.predictions import Predictions, box_diagonals, frame_fields
from spacepose.inference.views import infer_keypoints, infer_view_keypoints
from spacepose.metrics import rotation_error
from spacepose.pose import PoseEstimate, solve_pose, stack_estimates
from spacepose.progress import progress_bar


@dataclass
class SequenceRun:
    """What ``pose_sequences`` gives: the per-frame ``predictions``; ``annotations``, what the crop
    source made of each frame (its ``update``'s answer: a ``TrackedPose`` when tracking), in the
    predictions' order; ``searched`` (F,) whether the frame was searched for on the whole image;
    ``passes``, the network passes (crops) run in all."""

    predictions: Predictions
    annotations: list[Any]
    searched: np.ndarray
    passes: int


@dataclass
class _FrameResult:
    keypoints: np.ndarray
    confidence: np.ndarray
    sample: dict[str, torch.Tensor]
    box: np.ndarray
    pose: PoseEstimate | None = None
    annotation: Any = None
    searched: bool = False
    views: tuple[np.ndarray, np.ndarray] | None = None  # each view's keypoints (V, N, 2) image px, confidence (V, N)
    view_spread_deg: float = float("nan")


@dataclass
class _Runner:
    """One pass over a split: the samples, the network and the crop source, with the search state
    of each sequence (``searched_at``: the step its current run of unplaced frames last searched;
    ``last_box``: the box of its last frame's keypoints)."""

    model: torch.nn.Module
    cfg: Config
    codec: HeatmapCodec
    device: torch.device
    dataset: Dataset
    samples: TripletDataset
    crops: CropSource
    searched_at: dict[int, int] = field(default_factory=dict)
    last_box: dict[int, np.ndarray] = field(default_factory=dict)
    passes: int = 0

    @property
    def smallest(self) -> float:
        return min_box_side(self.cfg.data.input_size)

    def infer(self, indices: list[int], boxes: list[np.ndarray], views: bool = False) -> list[tuple]:
        """Samples ``indices`` cropped at ``boxes`` -> per sample (keypoints (N, 2) image px,
        confidence (N,), the sample, and with ``views`` each view's (keypoints (V, N, 2) image px,
        confidence (V, N)), else None)."""
        if not indices:
            return []
        with ThreadPoolExecutor(max(1, self.cfg.data.workers)) as pool:  # OpenCV decodes and warps without the GIL
            items = list(pool.map(lambda ib: self.samples.sample(ib[0], box=ib[1]), zip(indices, boxes)))
        images = torch.stack([item["images"] for item in items])
        if self.device.type == "cuda":
            images = images.pin_memory()
        affines = np.stack([item["affine"].numpy() for item in items])
        self.passes += len(indices)
        if not views:
            keypoints, confidence = infer_keypoints(self.model, images, self.cfg, self.codec, self.device)
            return list(zip(batch_to_image(keypoints, affines), confidence, items, [None] * len(items)))
        keypoints, confidence, view_keypoints, view_confidence = infer_view_keypoints(
            self.model, images, self.cfg, self.codec, self.device)
        per_view = np.stack([batch_to_image(k, affines) for k in view_keypoints], axis=1)  # (B, V, N, 2)
        return list(zip(batch_to_image(keypoints, affines), confidence, items,
                        zip(per_view, view_confidence.transpose(1, 0, 2))))

    def keypoints_only(self, indices: list[int], boxes: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(k, c) for k, c, _, _ in self.infer(indices, boxes)]

    def frame(self, index: int):
        triplet = self.samples.triplets[index]
        return triplet.sequence_index, self.dataset.split(self.samples.split)[triplet.sequence_index].frames[triplet.target]

    def choose_crops(self, indices: list[int], step: int) -> tuple[dict[int, np.ndarray], set[int], list[int]]:
        """Each frame's crop box, the frames whose crop came from the earlier frames (rescalable)
        and those to search for on the whole image (at most once per run of unplaced frames)."""
        boxes, rescalable, to_search = {}, set(), []
        for i in indices:
            sequence_index, frame = self.frame(i)
            choice = self.crops.box(sequence_index, frame)
            if choice is not None:
                boxes[i] = choice.box
                self.searched_at.pop(sequence_index, None)  # the source has the spacecraft again
                if choice.rescalable:
                    rescalable.add(i)
            elif (sequence_index in self.searched_at and sequence_index in self.last_box
                  and step - self.searched_at[sequence_index] < self.cfg.track.search_every):
                boxes[i] = self.last_box[sequence_index]
                rescalable.add(i)
            else:
                to_search.append(i)
                self.searched_at[sequence_index] = step
        return boxes, rescalable, to_search

    def search(self, indices: list[int], boxes: dict[int, np.ndarray]) -> None:
        """The whole-image search of ``indices`` (``search.search_whole_image``), into ``boxes``."""
        camera = self.dataset.camera
        whole = {i: detection_box(camera, self.cfg.data.crop_margin) for i in indices}
        boxes.update(search.search_whole_image(self.keypoints_only, whole, (camera.width, camera.height),
                                               self.cfg.data.crop_margin, self.smallest, self.cfg.track))

    def real_pass(self, indices: list[int], boxes: dict[int, np.ndarray], rescalable: set[int]) -> dict[int, _FrameResult]:
        """The frames' pass on their crops; an unsure crop from the earlier frames is redone at the
        more confident of ``track.rescales`` when that beats it."""
        views = self.cfg.eval.view_spread
        results = {i: _FrameResult(k, c, item, boxes[i], views=v) for i, (k, c, item, v)
                   in zip(indices, self.infer(indices, [boxes[i] for i in indices], views))}
        candidates = [i for i in indices if i in rescalable]
        scores = {i: search.mean_confidence(results[i].confidence) for i in candidates}
        rescaled = search.rescale_unsure(self.keypoints_only, {i: boxes[i] for i in candidates}, scores,
                                         self.smallest, self.cfg.track)
        redo = list(rescaled)
        for i, (k, c, item, v) in zip(redo, self.infer(redo, [rescaled[i] for i in redo], views)):
            if search.mean_confidence(c) > scores[i]:
                results[i] = _FrameResult(k, c, item, rescaled[i], views=v)
        return results

    def pose(self, indices: list[int], results: dict[int, _FrameResult]) -> None:
        """PnP of each frame; the crop source hears of it (in time order) and the sequence's last
        keypoint box is kept for a run of unplaced frames."""
        for i in indices:
            r = results[i]
            crop_diagonal = box_diagonals(crop_box(r.sample["affine"].numpy(), self.cfg.data.input_size))[0]
            sequence_index, frame = self.frame(i)
            points = self.dataset.points_of(self.samples.sequences[sequence_index])
            r.pose = solve_pose(r.keypoints, r.confidence, points, self.dataset.camera, self.cfg.eval,
                                crop_diagonal=crop_diagonal)
            if r.views is not None:
                r.view_spread_deg = view_spread_deg(r.pose, r.views, points, self.dataset.camera, self.cfg.eval,
                                                    crop_diagonal)
            r.annotation = self.crops.update(sequence_index, frame, r.pose, r.keypoints, r.confidence)
            box = keypoint_box(r.keypoints, r.confidence, 0.0, self.cfg.track.track_box_enlarge)
            box = at_least(box if box is not None else r.box, self.smallest)
            # Wild keypoints (a network that has lost the spacecraft) would crop outside the image:
            # the next frame of the run then looks at the whole image instead.
            camera = self.dataset.camera
            self.last_box[sequence_index] = box if plausible_box(box, camera) else detection_box(
                camera, self.cfg.data.crop_margin)


def view_spread_deg(pose: PoseEstimate, views: tuple[np.ndarray, np.ndarray], points: np.ndarray, camera: Camera,
                    cfg: EvalConfig, crop_diagonal: float) -> float:
    """The largest angle (deg) between ``pose`` (the averaged maps') and a view's own PnP pose of
    its keypoints ``views`` ((V, N, 2) image px, (V, N) confidence); 180 where any PnP fails."""
    if not pose.success:
        return 180.0
    spread = 0.0
    for keypoints, confidence in zip(*views):
        own = solve_pose(keypoints, confidence, points, camera, cfg, crop_diagonal=crop_diagonal)
        if not own.success:
            return 180.0
        spread = max(spread, float(np.degrees(rotation_error(own.q[None], pose.q[None])[0])))
    return spread


def _frames_in_lockstep(samples: TripletDataset, num_sequences: int) -> list[list[int]]:
    """Sample indices per step: step s holds frame s of every sequence that has one."""
    per_sequence: list[list[int]] = [[] for _ in range(num_sequences)]
    for i, triplet in enumerate(samples.triplets):
        per_sequence[triplet.sequence_index].append(i)
    steps = max((len(o) for o in per_sequence), default=0)
    return [[o[step] for o in per_sequence if step < len(o)] for step in range(steps)]


def default_crop_source(dataset: Dataset, cfg: Config, boxes: dict[tuple[str, str], np.ndarray] | None = None) -> CropSource:
    """The crop source every command uses unless told otherwise: the boxes file where it has the
    frame, else the pose track's prediction (``inference.track.TrackCrops``)."""
    from spacepose.inference.track import TrackCrops

    source = TrackCrops(dataset, cfg)
    return BoxesFileCrops(boxes, source) if boxes else source


def pose_sequences(model: torch.nn.Module, cfg: Config, dataset: Dataset, split: str, device: torch.device | str,
                   crops: CropSource | None = None, progress: bool = True) -> SequenceRun:
    """Every frame of a split posed in time order (module docstring); ``crops``: the crop source
    (default ``default_crop_source(dataset, cfg)``)."""
    cfg = inference_config(cfg)
    if needs_oracle_flow(model, cfg):
        raise ValueError("a model with oracle flow needs ground-truth flow extras; tracking cannot provide them")
    model.eval()
    samples = TripletDataset(dataset, split, cfg, train=False)
    crops = crops if crops is not None else default_crop_source(dataset, cfg)
    runner = _Runner(model, cfg, build_codecs(cfg)[0], torch.device(device), dataset, samples, crops)
    results: list[_FrameResult | None] = [None] * len(samples)
    bar = progress_bar(total=len(samples), desc=f"pose {split}", unit="frame", enabled=progress)
    for step, indices in enumerate(_frames_in_lockstep(samples, len(dataset.split(split)))):
        boxes, rescalable, to_search = runner.choose_crops(indices, step)
        if to_search:
            runner.search(to_search, boxes)
        frame_results = runner.real_pass(indices, boxes, rescalable)
        runner.pose(indices, frame_results)
        for i in indices:
            frame_results[i].searched = i in to_search
            results[i] = frame_results[i]
        bar.update(len(indices))
    bar.close()
    return SequenceRun(_stack(results, samples.triplets, dataset, split), [r.annotation for r in results],
                       np.array([r.searched for r in results], dtype=bool), runner.passes)


def _stack(results: list[_FrameResult], triplets: list[Any], dataset: Dataset, split: str) -> Predictions:
    """Per-frame results (in triplet order) -> Predictions."""
    n = dataset.num_keypoints
    samples = [r.sample for r in results]
    sequence_index = np.array([t.sequence_index for t in triplets], dtype=np.int64)
    frame_index = np.array([t.target for t in triplets], dtype=np.int64)
    gt = [crop_to_image(s["keypoints"].numpy().astype(np.float64), s["affine"].numpy()) for s in samples]
    return Predictions(
        **frame_fields(dataset, split, sequence_index, frame_index),
        sequence_index=sequence_index,
        frame_index=frame_index,
        keypoints=np.array([r.keypoints for r in results]).reshape(-1, n, 2),
        confidence=np.array([r.confidence for r in results]).reshape(-1, n),
        gt_keypoints=np.array(gt).reshape(-1, n, 2),
        visibility=np.array([s["visibility"].numpy() for s in samples], dtype=bool).reshape(-1, n),
        q_gt=np.array([s["q"].numpy() for s in samples]).reshape(-1, 4),
        t_gt=np.array([s["t"].numpy() for s in samples]).reshape(-1, 3),
        poses=stack_estimates([r.pose for r in results], n),
        boxes=np.array([r.box for r in results]).reshape(-1, 4),
        view_spread_deg=(np.array([r.view_spread_deg for r in results], dtype=np.float64)
                         if results and results[0].views is not None else None),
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
    clone.splits[split] = [dataclasses.replace(s, frames=s.frames[:per_sequence]) for s in sequences]
    return clone
