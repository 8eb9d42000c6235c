"""Training samples: ``TripletDataset`` turns the sequences of a split into network inputs.

One sample is a triplet (t - g, t, t + g) of one sequence (``triplets``), cropped with one shared
affine around frame t's spacecraft box (``crop``), optionally augmented (``augment``), with its
heatmap targets (``spacepose.heatmaps``): H_t standard; H_{t-g}, H_{t+g} motion-aware ellipses
of t's keypoints along their displacement to the neighbour, or the neighbours' own plain maps
(``cfg.data.heatmap.neighbour_target``). The returned dict is the contract of
docs/architecture.md; ``torch.utils.data.default_collate`` batches it.

Labels of a frame: ``Frame.keypoints_2d`` when stored, else ``dataset.keypoints_3d`` projected
with the frame's pose and the camera (OpenCV distortion); points behind the camera get NaN.
Visibility: ``Frame.visibility`` when stored, else True for finite keypoints inside the image.
The crop box: the caller's ``boxes``, else ``Frame.bbox``, else the box of frame t's keypoints.

Decoding: each distinct image of a triplet is decoded once. For JPEG files whose crop shrinks
the image by 2x or more, OpenCV's reduced decode (cv2.IMREAD_REDUCED_COLOR_2/4/8) is used and the
affine adjusted to it: libjpeg scales in the DCT, so it is 2-3x faster and anti-aliased. Other
files are warped bilinearly from full resolution (as mmpose does), and only the window under the
crop is decoded where the file allows it: the generator's PNGs (``spacepose.data.png``: bands of
16 rows with indexed deflate restart points) are inflated from the band of the window's first row
to its last row and un-filtered across the window only; PNGs of other writers with NONE/SUB/UP
rows are inflated from the first row; other PNGs are decoded in full (OpenCV's reduced PNG decode
decodes in full, then shrinks, so it buys no speed; benchmarks/results/loader.md).

Threads: each worker should use one core. A worker forked from a process that has used
OpenCV's thread pool runs OpenCV serially by itself, and calling cv2.setNumThreads in such a
worker deadlocks, so the dataset never calls it; to keep workers single-threaded also when the
main process has not touched OpenCV yet, call ``cv2.setNumThreads(1)`` in the main process before
iterating (``benchmarks/bench_loader.py`` does).

Randomness: ``sample(index, rng)`` takes a numpy Generator. ``__getitem__`` seeds one from torch's
per-worker seed (which the DataLoader derives from its generator every epoch) and the index, so a
DataLoader with a seeded ``generator`` (and the same number of workers) yields identical batches
run after run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import cv2
import numpy as np
import torch
import torch.utils.data

from spacepose.config import Config, ConfigError
from spacepose.data.augment import CropJitter, apply_photometric, sample_photometric
from spacepose.data.crop import (
    crop_affine,
    crop_footprint,
    decode_reduction,
    image_to_crop,
    offset_affine,
    reduced_affine,
    warp_flow,
    warp_to_crop,
)
from spacepose.data.jitter import sample_crop_jitter_for
from spacepose.data.png import read_image_window
from spacepose.data.records import Camera, DataError, Dataset, Frame, extras_path
from spacepose.data.triplets import Triplet, sample_triplets
from spacepose.geometry import bounding_box, inside_image, project_camera_points, transform_points
from spacepose.heatmaps import build_codecs, triplet_targets

JPEG_SUFFIXES = (".jpg", ".jpeg", ".jpe")


def frame_keypoints(frame: Frame, dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (N, 2) float64 full-image px and visibility (N,) bool of one frame.

    Stored 2D keypoints win; else the 3D keypoints are projected with the frame's pose (NaN for
    points behind the camera); an unlabelled frame gives NaN keypoints, all invisible.
    """
    n = dataset.num_keypoints
    if frame.keypoints_2d is not None:
        keypoints = np.asarray(frame.keypoints_2d, dtype=np.float64)
        if keypoints.shape != (n, 2):
            raise DataError(f"{frame.image_path}: keypoints_2d has shape {keypoints.shape}; expected ({n}, 2)")
    elif frame.has_pose:
        camera_points = transform_points(frame.q, frame.t, dataset.keypoints_3d)
        keypoints = project_camera_points(camera_points, dataset.camera.K, dataset.camera.dist)
        keypoints[camera_points[:, 2] <= 0] = np.nan
    else:
        return np.full((n, 2), np.nan), np.zeros(n, dtype=bool)
    finite = np.isfinite(keypoints).all(axis=1)
    if frame.visibility is not None:
        visibility = np.asarray(frame.visibility, dtype=bool)
        if visibility.shape != (n,):
            raise DataError(f"{frame.image_path}: visibility has shape {visibility.shape}; expected ({n},)")
        return keypoints, visibility & finite
    inside = inside_image(keypoints, dataset.camera.width, dataset.camera.height)
    return keypoints, finite & inside


def frame_box(frame: Frame, keypoints: np.ndarray) -> np.ndarray | None:
    """The crop box (4,) of a frame: its annotated bbox, else the box of its finite keypoints
    (all of them, inside the image or not), else None."""
    if frame.bbox is not None:
        return np.asarray(frame.bbox, dtype=np.float64).reshape(4)
    finite = np.isfinite(keypoints).all(axis=1)
    if not finite.any():
        return None
    return bounding_box(keypoints, finite)


def read_image(path: Path, flag: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """uint8 (H, W, 3) BGR image, or DataError naming the file. (RGB order is made on the crops.)"""
    image = cv2.imread(str(path), flag)
    if image is None:
        reason = "does not exist" if not Path(path).exists() else "is not a readable image"
        raise DataError(f"{path}: image {reason}")
    return image


def frame_pose(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """(q (4,) xyzw, t (3,) m) float64 of a frame, NaN when it has no pose."""
    if not frame.has_pose:
        return np.full(4, np.nan), np.full(3, np.nan)
    return np.asarray(frame.q, dtype=np.float64).reshape(4), np.asarray(frame.t, dtype=np.float64).reshape(3)


class TripletDataset(torch.utils.data.Dataset):
    """Triplet samples of one split, as the dict of docs/architecture.md (module docstring).

    dataset: the records; split: its name; cfg: sizes, gap, edge policy, codecs and augmentation;
    train: augment (when ``cfg.data.augment.enabled``); with_flow: also return the oracle flow
    read from the generator's extras; single_frame: neighbours repeat frame t (the N-MA baseline;
    default ``not cfg.model.motion_aware``); boxes: optional crop boxes (4,) keyed by
    (sequence_index, frame_index), for unlabelled frames; reduced_decode: decode JPEGs at 1/2, 1/4
    or 1/8 size when the crop shrinks the image at least that much.
    """

    def __init__(
        self,
        dataset: Dataset,
        split: str,
        cfg: Config,
        train: bool,
        with_flow: bool = False,
        single_frame: bool | None = None,
        boxes: Mapping[tuple[int, int], np.ndarray] | None = None,
        reduced_decode: bool = True,
    ):
        if dataset.num_keypoints != cfg.num_keypoints:
            raise ConfigError(
                f"num_keypoints = {cfg.num_keypoints} but the dataset at {dataset.root} has "
                f"{dataset.num_keypoints} 3D keypoints; set num_keypoints={dataset.num_keypoints}"
            )
        if with_flow and dataset.extras_root is None:
            raise DataError(
                f"{dataset.root}: with_flow needs ground-truth flow extras, but the dataset has no extras folder"
            )
        self.dataset = dataset
        self.split = split
        self.sequences = dataset.split(split)
        self._cameras = {s.name: s.camera for s in self.sequences if s.camera is not None}
        self.cfg = cfg
        self.train = train
        self.augment = train and cfg.data.augment.enabled
        self.with_flow = with_flow
        self.single_frame = (not cfg.model.motion_aware) if single_frame is None else bool(single_frame)
        self.boxes = boxes
        self.reduced_decode = reduced_decode
        self._try_png_windows = True  # until a PNG turns out not window-decodable (read_frame_window)
        self.epoch_seed: int | None = None
        self.input_size = (int(cfg.data.input_size[0]), int(cfg.data.input_size[1]))
        self.standard_codec, self.motion_codec = build_codecs(cfg)
        self.triplets: list[Triplet] = sample_triplets(
            self.sequences, cfg.data.neighbour_offsets, cfg.data.edge_policy, cfg.data.target_stride, self.single_frame
        )

    def __len__(self) -> int:
        return len(self.triplets)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        # OpenCV threads in workers: a forked worker whose parent has used OpenCV's thread pool
        # runs OpenCV serially already, and calling cv2.setNumThreads there deadlocks (OpenCV
        # 5.1, measured), so workers leave the pool alone; see the module docstring.
        rng = None
        if self.augment:
            if self.epoch_seed is not None:
                rng = np.random.default_rng([self.epoch_seed, int(index)])
            else:
                rng = augmentation_rng(index, torch.utils.data.get_worker_info())
        return self.sample(index, rng)

    def set_epoch_seed(self, seed: int | None) -> None:
        """Seed augmentation by (seed, index) alone: independent of workers and batch order, so a
        training run resumed mid-epoch draws the same augmentations (the training loop sets it
        per epoch). None returns to the per-worker seeding of ``augmentation_rng``."""
        self.epoch_seed = None if seed is None else int(seed)

    def base_affine(self, index: int) -> np.ndarray:
        """The un-augmented crop affine (2, 3) of sample ``index``: full image px -> crop px."""
        triplet = self.triplets[index]
        frame = self.sequences[triplet.sequence_index].frames[triplet.target]
        box = self.crop_box(triplet, frame, frame_keypoints(frame, self.dataset)[0])
        return crop_affine(box, self.input_size, self.cfg.data.crop_margin)

    def sample(self, index: int, rng: np.random.Generator | None = None,
               box: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """The sample of triplet ``index``; when training, augmented with draws from ``rng``
        (no augmentation when ``rng`` is None); ``box``: the (4,) image px box its crop centres on
        (default ``crop_box``'s)."""
        triplet = self.triplets[index]
        sequence = self.sequences[triplet.sequence_index]
        slots, target_slot = triplet.frames, triplet.target_slot
        frames = [sequence.frames[i] for i in slots]
        labels = [frame_keypoints(frame, self.dataset) for frame in frames]
        target_frame = frames[target_slot]

        augment = self.augment and rng is not None
        jitter = sample_crop_jitter_for(rng, self.cfg.data.augment) if augment else CropJitter()
        if box is None:
            box = self.crop_box(triplet, target_frame, labels[target_slot][0])
        box = np.asarray(box, dtype=np.float64).reshape(4)
        try:
            affine = crop_affine(
                box, self.input_size, self.cfg.data.crop_margin, jitter.scale, jitter.shift, jitter.rotation_deg
            )
        except ValueError as exc:
            raise DataError(f"{target_frame.image_path}: {exc}") from None

        distinct = sorted(set(slots))
        crops = [self._read_crop(sequence.frames[i], affine) for i in distinct]
        if augment:
            aug = self.cfg.data.augment
            crops = apply_photometric(crops, sample_photometric(rng, aug), rng, aug)
        by_frame = dict(zip(distinct, crops))
        # (F, H, W, 3) BGR -> (F, 3, H, W) RGB in one copy.
        images = np.stack([by_frame[i] for i in slots])[..., ::-1].transpose(0, 3, 1, 2)

        crop_keypoints = [image_to_crop(keypoints, affine) for keypoints, _ in labels]
        heatmaps, weights = self._targets(crop_keypoints, [visibility for _, visibility in labels], target_slot)
        q, t = frame_pose(target_frame)
        sample = {
            "images": torch.from_numpy(np.ascontiguousarray(images)),
            "heatmaps": torch.from_numpy(heatmaps),
            "weights": torch.from_numpy(weights),
            "affine": torch.from_numpy(affine),
            "keypoints": torch.from_numpy(crop_keypoints[target_slot].astype(np.float32)),
            "visibility": torch.from_numpy(labels[target_slot][1].copy()),
            "q": torch.from_numpy(q),
            "t": torch.from_numpy(t),
            "sequence_index": torch.tensor(triplet.sequence_index, dtype=torch.int64),
            "frame_index": torch.tensor(triplet.target, dtype=torch.int64),
            "sample_index": torch.tensor(index, dtype=torch.int64),
        }
        if self.with_flow:
            flow, valid = oracle_flow(self.dataset, sequence.frames, triplet, affine, self.input_size)
            sample["flow"] = torch.from_numpy(flow)
            sample["flow_valid"] = torch.from_numpy(valid)
        return sample

    def crop_box(self, triplet: Triplet, frame: Frame, keypoints: np.ndarray) -> np.ndarray:
        """The box (4,) image px a triplet's crop centres on: the caller's ``boxes``, else the frame's
        bbox, else the box of its keypoints; DataError naming the image when there is none."""
        key = (triplet.sequence_index, triplet.target)
        if self.boxes is not None and key in self.boxes:
            return np.asarray(self.boxes[key], dtype=np.float64).reshape(4)
        box = frame_box(frame, keypoints)
        if box is None:
            raise DataError(
                f"{frame.image_path}: no bbox, keypoints or pose to crop around; pass boxes= for unlabelled frames"
            )
        return box

    def _read_crop(self, frame: Frame, affine: np.ndarray) -> np.ndarray:
        """Decode what one frame's crop needs (reduced, or a window) and warp it: uint8 (H, W, 3) BGR."""
        if self.reduced_decode and frame.image_path.suffix.lower() in JPEG_SUFFIXES:
            factor, flag = decode_reduction(affine)
            image = self.read_frame(frame, flag, factor)
            return warp_to_crop(image, reduced_affine(affine, factor) if factor > 1 else affine, self.input_size)
        window, offset = self.read_frame_window(frame, [affine], self.input_size)
        if window.size == 0:  # a crop wholly outside the image (a box from wild keypoints) sees nothing
            return np.zeros((*self.input_size, 3), dtype=np.uint8)
        return warp_to_crop(window, offset_affine(affine, offset), self.input_size)

    def camera_of(self, frame: Frame) -> Camera:
        """The camera of a frame: its sequence's own (``Sequence.camera``) or the dataset's."""
        return self._cameras.get(frame.sequence) or self.dataset.camera

    def read_frame(self, frame: Frame, flag: int = cv2.IMREAD_COLOR, factor: int = 1) -> np.ndarray:
        """Decode one frame (at 1 / ``factor`` with the matching reduced ``flag``): uint8 (H, W, 3)
        BGR; DataError naming the file unless its size is the camera's."""
        image = read_image(frame.image_path, flag)
        check_image_size(self.camera_of(frame), frame, image.shape[1], image.shape[0], factor)
        return image

    def read_frame_window(
        self, frame: Frame, affines: list[np.ndarray], size: tuple[int, int]
    ) -> tuple[np.ndarray, tuple[int, int]]:
        """The part of one frame that crops of ``size`` (H, W) through ``affines`` read.

        Returns (uint8 (h, w, 3) BGR, (x0, y0) the full-image px of its top-left pixel); warp it
        with ``offset_affine(affine, (x0, y0))``. PNGs with NONE/SUB/UP rows (the generator's) are
        inflated only over the window's rows, from its band's restart point when indexed
        (``spacepose.data.png``); other files are decoded in full. DataError naming the file
        unless its size is the camera's.
        """
        rows, columns = crop_footprint(affines, size)
        is_png = frame.image_path.suffix.lower() == ".png"
        window, offset, (width, height), windowed = read_image_window(
            frame.image_path, rows, columns, try_window=is_png and self._try_png_windows
        )
        if is_png and not windowed:
            self._try_png_windows = False  # PNGs of another writer: decode them in full from now on
        check_image_size(self.camera_of(frame), frame, width, height, 1)
        return window, offset

    def _targets(self, keypoints: list[np.ndarray], visibility: list[np.ndarray],
                 target_slot: int) -> tuple[np.ndarray, np.ndarray]:
        """Heatmaps (F, N, h, w) and weights (F, N), one per frame slot of the window."""
        codecs = (self.standard_codec, self.motion_codec)
        heatmap = self.cfg.data.heatmap
        maps, weights = triplet_targets(codecs, heatmap.neighbour_target, keypoints, visibility,
                                        occluded=heatmap.occluded_targets, target_slot=target_slot)
        return np.stack(maps), np.stack(weights)


def oracle_flow(dataset: Dataset, frames: list[Frame], triplet: Triplet, affine: np.ndarray,
                input_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth flow from t to each neighbour in crop px: (K, 2, H, W) float32 and (K, H, W) bool.

    The extras are named by the actual frame distance, which is below the offset at clamped
    edges; a neighbour that is t itself has zero flow, valid everywhere.
    """
    out_h, out_w = input_size
    neighbours = triplet.neighbours
    flows = np.zeros((len(neighbours), 2, out_h, out_w), dtype=np.float32)
    valids = np.ones((len(neighbours), out_h, out_w), dtype=bool)
    target = frames[triplet.target]
    for slot, neighbour in enumerate(neighbours):
        distance = abs(neighbour - triplet.target)
        if distance == 0:
            continue
        direction = "prev" if neighbour < triplet.target else "next"
        path = extras_path(dataset.extras_root, target, "flow", distance, direction)
        flow, valid = read_flow(path, dataset.camera)
        flows[slot], valids[slot] = warp_flow(flow, valid, affine, input_size)
    return flows, valids


def read_flow(path: Path, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """One flow extra: (H, W, 2) float32 px and (H, W) bool at the camera's size; DataError naming it."""
    try:
        with np.load(path) as data:
            flow = np.asarray(data["flow"], dtype=np.float32)
            valid = np.asarray(data["valid"], dtype=bool)
    except FileNotFoundError:
        raise DataError(
            f"{path}: ground-truth flow missing (generate flow extras for this gap, or use data.edge_policy=skip)"
        ) from None
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"{path}: not a flow file with arrays 'flow' (H, W, 2) and 'valid' (H, W): {exc}") from None
    expected = (camera.height, camera.width)
    if flow.shape != expected + (2,) or valid.shape != expected:
        raise DataError(f"{path}: flow {flow.shape} / valid {valid.shape}; expected {expected + (2,)} / {expected}")
    return flow, valid


def augmentation_rng(index: int, info: object | None) -> np.random.Generator:
    """A Generator seeded by (torch's per-worker seed, index): new each epoch (the DataLoader draws
    new worker seeds from its generator), the same for the same generator seed and number of
    workers; ``info``: ``torch.utils.data.get_worker_info()`` (None in the main process)."""
    if info is not None:
        seed = int(info.seed)
    else:
        # Main process: a fresh draw from torch's global generator, so torch.manual_seed
        # fixes the whole run and each epoch still gets new augmentations.
        seed = int(torch.randint(0, 2**62, (1,)).item())
    return np.random.default_rng([seed, int(index)])


def check_image_size(camera: Camera, frame: Frame, width: int, height: int, factor: int) -> None:
    """DataError naming the image unless (width, height) x ``factor`` (a reduced decode) is the camera's size."""
    if abs(height * factor - camera.height) >= factor or abs(width * factor - camera.width) >= factor:
        raise DataError(f"{frame.image_path}: image is {width * factor}x{height * factor} px but the camera "
                        f"is {camera.width}x{camera.height}")
