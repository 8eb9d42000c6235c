"""One typed configuration shared by data, model, training and evaluation.

A config is a tree of dataclasses. Presets live in ``spacepose/configs/<name>.yaml`` (also reachable
as ``configs/`` at the repository root); a preset may name a ``base`` preset that it overrides.
Overrides from the command line are dotted ``key=value`` pairs parsed as YAML scalars, e.g.
``model.encoder.frozen=true`` or ``data.input_size=[256,192]``.

Unknown keys are errors that list the valid keys, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import copy
import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

PRESET_DIR = Path(__file__).parent / "configs"


class ConfigError(ValueError):
    """A config file, preset or override is malformed; the message names the key and the file."""


@dataclass
class AugmentConfig:
    """Training augmentation, identical geometry for the three frames of a triplet."""

    enabled: bool = True
    scale: float = 0.15  # crop side jitter, fraction (uniform in [1 - s, 1 + s])
    shift: float = 0.08  # centre jitter, fraction of the crop side
    rotation_deg: float = 20.0  # in-plane rotation jitter, uniform in [-r, r] degrees
    brightness: float = 0.2  # exposure gain jitter, uniform in [1 - b, 1 + b] (black stays black)
    contrast: float = 0.2  # multiplicative around the mean
    gamma: float = 0.2  # exponent jitter, uniform in [1 - g, 1 + g]
    noise_std: float = 0.02  # Gaussian sensor noise, fraction of full range (sigma drawn in [0, std])
    blur_prob: float = 0.2  # probability of a Gaussian blur
    blur_sigma: float = 1.0  # maximum blur sigma in input pixels
    # Synthetic-to-real photometry (spacepose.data.augment, "window ops"), all off by default; one
    # draw per window, shared by its frames, except frame_jitter. Ranges: _AUGMENT_RANGES below.
    color_cast: float = 0.0  # per-channel gain (white balance), each uniform in [1 - c, 1 + c]
    erase_prob: float = 0.0  # probability of one erased rectangle, filled with uniform noise
    erase_max_area: float = 0.25  # its area: uniform in [0.02, max] of the crop
    flare_prob: float = 0.0  # probability of a sun flare (glare blob, halo, streaks)
    flare_strength: float = 0.8  # flare peak: uniform in [0.3, 1] x strength, fraction of full range
    vignetting: float = 0.0  # radial darkening 1 - v' r^2, v' uniform in [0, v]
    style_prob: float = 0.0  # probability of a colour mixing + low-frequency shading texture
    frame_jitter: float = 0.0  # extra gain per frame, uniform in [1 - j, 1 + j] (breaks brightness constancy)
    # A camera's exposure error, in stops: with probability exposure_prob a window's light is scaled
    # by 2**u, u uniform in [-exposure_stops, exposure_stops], and clipped at full range (saturated
    # highlights above, a signal sunk in the sensor noise below). ``brightness`` spans +-0.5 stop.
    exposure_prob: float = 0.0
    exposure_stops: float = 2.0
    # Colour the sensor and encoder lose, after erasing: a monochrome camera, and chroma smeared as
    # 4:2:0 storage, Bayer demosaicing and JPEG smear it (a network that reads colour edges breaks there).
    grayscale_prob: float = 0.0  # probability that a window is seen in luma alone (BT.601), as by a monochrome camera
    chroma_blur_prob: float = 0.0  # probability of a Gaussian blur of the chroma (Cb, Cr) alone
    chroma_blur_sigma: float = 3.0  # its sigma: uniform in [0, s] crop px
    # Compression, last (after the sensor noise), as a camera's encoder comes last: with probability
    # jpeg_prob a window's frames go through a JPEG round trip at one quality, an integer uniform in
    # [jpeg_quality_min, 95]. Off by default; footage is rarely stored uncompressed.
    jpeg_prob: float = 0.0
    jpeg_quality_min: int = 30
    # Random convolution (Xu et al. 2021, RandConv), the last window op: with probability
    # randconv_prob a window is filtered by one random k x k colour convolution (k in 1, 3, 5, 7),
    # matched to its own mean and spread per channel and blended with it: local texture and colour
    # response change, shapes stay where they are. Off: measured worse on a hard-lit look and
    # in-domain (benchmarks/results/domain_shift.md, "Random convolutions").
    randconv_prob: float = 0.0
    jitter_law: Literal["uniform", "mmpose"] = "uniform"  # uniform, or mmpose 0.x's clipped normals (data.jitter)
    rotation_prob: float = 1.0  # share of crops rotated (mmpose: 0.6); at 1 no extra number is drawn


@dataclass
class HeatmapConfig:
    """Ground-truth heatmaps: standard Gaussians for H_t, motion-aware ellipses for H_{t+-g}.

    The motion-aware law is ours (MTPose did not publish one): along the keypoint displacement of
    magnitude m (heatmap px) sigma_par = min(sigma * (1 + elongation * m), sigma_max), across it
    sigma_perp = sigma; circular when m < motion_threshold.
    """

    stride: int = 4
    sigma: float = 2.0  # heatmap px
    elongation: float = 0.15  # lambda, per heatmap px of displacement
    sigma_max: float = 6.0  # heatmap px
    motion_threshold: float = 1.0  # heatmap px
    # "motion_aware": H_{t+-g} is t's keypoints drawn as ellipses along the displacement to t+-g.
    # "neighbour": H_{t+-g} is the neighbour frame's plain Gaussian map.
    neighbour_target: Literal["motion_aware", "neighbour"] = "motion_aware"
    # Self-occluded keypoints (labelled, not visible): "draw" (drawn like visible ones, as COCO
    # labels "labelled, not visible" points: the network learns where a hidden corner lies, so PnP
    # gets a consistent point instead of an untrained peak), "ignore" (weight 0, ViTPose's rule for
    # unlabelled points) or "empty" (an empty map at weight 1: the network learns to lower its peak
    # where a keypoint is hidden). Fine-tuned from one start, "draw" cut the demo N-MA model's mean
    # E_q by 3.3 and 2.7 deg (two seeds; training.md, "self-occluded keypoints in the targets").
    # SPARK and SPADES labels carry no self-occlusion: there every keypoint is drawn whatever this
    # says.
    occluded_targets: Literal["ignore", "draw", "empty"] = "draw"
    decode: Literal["argmax", "dark"] = "dark"  # "argmax" (the paper) or "dark" (sub-pixel refinement)


@dataclass
class DataConfig:
    """How sequences become training samples."""

    gap: int = 7  # g: neighbours are t - g and t + g (the paper's window), unless offsets are set
    # The temporal window: non-zero frame offsets of the neighbours, increasing, e.g. [-14, -7]
    # (causal: no future frame, for online use) or [-14, -7, 7, 14] (long). null: [-gap, gap].
    offsets: tuple[int, ...] | None = None
    edge_policy: Literal["skip", "clamp"] = "clamp"  # "skip" targets missing a neighbour, or "clamp" neighbours to the sequence
    target_stride: int = 1  # use every k-th frame as a target per epoch
    input_size: tuple[int, int] = (256, 256)  # (H, W) of the crop fed to the model
    crop_margin: float = 1.2  # crop side = margin * max(bbox width, bbox height)
    workers: int = 2
    # Training samples from memory (spacepose.data.cache): every training triplet decoded once
    # into context crops ``cache_context`` times the crop's side, then augmented a batch at a time
    # on the training device. Decoding dominates a sample's cost on small inputs; the cpu preset
    # trains ~5x faster with it. Refused above ``cache_max_gb`` of crops.
    cache: bool = False
    cache_context: float = 2.0
    cache_max_gb: float = 8.0
    # How points.json's ``keypoints`` become metres with its ``mockup_scale_ratio`` r: "multiply"
    # (keypoints * r, what the public SPADES code implies: it runs PnP on the file's keypoints and
    # multiplies the translation by r) or "divide" (keypoints / r). docs/datasets.md;
    # ``spacepose validate-data`` tells which one fits a dataset. No effect when r = 1.
    mockup_scale: Literal["multiply", "divide"] = "multiply"
    heatmap: HeatmapConfig = field(default_factory=HeatmapConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    @property
    def neighbour_offsets(self) -> tuple[int, ...]:
        """The neighbours' frame offsets, increasing: ``offsets``, or (-gap, gap) when unset."""
        return tuple(self.offsets) if self.offsets is not None else (-self.gap, self.gap)

    @property
    def window(self) -> tuple[int, ...]:
        """Every frame offset of a sample in time order, 0 (the target) included: the order of the
        frame axis of images, heatmaps and weights."""
        return window_of(self.neighbour_offsets)

    @property
    def target_slot(self) -> int:
        """The index of the target frame in ``window``."""
        return self.window.index(0)

    @property
    def look_ahead(self) -> int:
        """Frames after t a pose for frame t waits for (0 for a causal window)."""
        return max(0, max(self.neighbour_offsets))


@dataclass
class EncoderConfig:
    """A timm VisionTransformer; ``weights`` is a local file, ``hub:<timm name>`` or null (random)."""

    embed_dim: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    patch_size: int = 16
    drop_path: float = 0.1
    weights: str | None = None
    frozen: bool = False
    # A convolutional stem (3x3 stride-2 convolutions, Xiao et al. 2021) in place of the p x p patch
    # projection: far more data-efficient when training from scratch (the cpu preset); keep it off
    # to load ImageNet/ViTPose weights, whose patch projection it replaces.
    conv_stem: bool = False
    # Input normalisation, RGB in [0, 1] -> (x - mean) / std. null: the weights' own, resolved when
    # training starts and saved in the run's config (models.encoder.resolve_normalization):
    # timm's pretrained configuration for hub:NAME (0.5 / 0.5 for the AugReg weights), a zoo
    # entry's recorded values for zoo:NAME, ImageNet's otherwise. Set both for a local file trained
    # with another normalisation (e.g. [0.5, 0.5, 0.5] for an AugReg .safetensors).
    pixel_mean: tuple[float, float, float] | None = None
    pixel_std: tuple[float, float, float] | None = None


@dataclass
class FlowConfig:
    """Frozen optical flow from I_t to each neighbour: raft_large, raft_small, dis or oracle."""

    model: Literal["raft_large", "raft_small", "dis", "oracle"] = "raft_large"
    weights: str | None = None  # local state dict, "hub" (torchvision's), or null (random)
    num_flow_updates: int = 12
    scale: float = 0.05  # flow (crop px) is multiplied by this before the motion embedding


@dataclass
class FusionConfig:
    """Cross-attention fusion of image tokens (query) and motion tokens (key/value). The paper gives
    the structure (MTPose's MHCA then an FFN), not its sizes: these are spacepose's."""

    blocks: int = 1
    num_heads: int = 8
    mlp_ratio: float = 4.0
    shared: bool = False  # one set of fusion weights for t-g and t+g


@dataclass
class HeadConfig:
    """ViTPose classic decoder and the DCPose-style deformable fusion."""

    deconv_channels: int = 256
    num_deconv: int = 2
    dilations: tuple[int, ...] = (3, 6, 9, 12, 15)
    fusion_channels: int = 64


@dataclass
class ModelConfig:
    motion_aware: bool = True  # false: the single-frame N-MA baseline
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    head: HeadConfig = field(default_factory=HeadConfig)


@dataclass
class LossConfig:
    """Weighted MSE over H̄_t (final), H̄_{t-g} (prev) and H̄_{t+g} (next). The weights are
    spacepose's: MTPose, whose loss the paper follows, published none."""

    final: float = 1.0
    prev: float = 0.5
    next: float = 0.5


# The validation metrics ``train.best_metric`` may name, each with the direction in which it gets
# better (``pckK``: PCK@K on the ground-truth box; ``pckK_pred``: on the predicted box; ``e_*``: errors).
BestMetric = Literal["pck10", "pck5", "pck1", "pck10_pred", "pck5_pred", "pck1_pred", "e_t", "e_q_deg",
                     "e_q_deg_median", "e_pose"]
BEST_METRIC_DIRECTION: dict[str, Literal["higher", "lower"]] = {
    name: ("lower" if name.startswith("e_") else "higher") for name in typing.get_args(BestMetric)
}


@dataclass
class TrainConfig:
    epochs: int = 150
    # Optimiser steps of the run (0: train.epochs decide): the run, its cosine schedule and its
    # result are then defined by work, whatever the machine's speed (the demo's plans use it).
    steps: int = 0
    batch_size: int = 128  # global batch, kept whatever the number of processes
    micro_batch: int = 0  # per-process batch per step; 0 = batch_size / world_size
    lr: float = 1.5e-4
    weight_decay: float = 0.0
    warmup_steps: int = 500
    min_lr_ratio: float = 0.01  # cosine decays to lr * min_lr_ratio
    grad_clip: float = 1.0
    amp: Literal["bf16", "fp16", "none"] = "bf16"  # mixed precision of training, on GPUs only
    val_every: int = 1  # epochs
    best_metric: BestMetric = "pck10"  # the validation metric best.pt is chosen by (BEST_METRIC_DIRECTION)
    max_minutes: float = 0.0  # stop after this wall time (0 = no limit); a final checkpoint is kept
    flow_cache: bool = False
    # Initialise the model from another run's checkpoint (fine-tuning, mmpose's ``load_from``):
    # parameters of the same name and shape are copied, and a single-frame (N-MA) checkpoint's
    # decoder seeds both pair decoders of a motion-aware model (checkpoint.init_from_checkpoint).
    init_from: str | None = None
    # A single-frame warm start for a motion-aware model trained from scratch (the paper starts
    # from ImageNet weights instead): ``warm_start`` of the budget (of train.max_minutes when set,
    # else of train.epochs) trains the cheap single-frame model into RUN/warm-start/; the
    # motion-aware model then starts from its best checkpoint (as with init_from) and trains
    # for the rest at ``warm_start_lr_ratio`` x train.lr. 0 = off.
    warm_start: float = 0.0
    warm_start_lr_ratio: float = 0.5
    seed: int = 0
    threads: int = 0  # torch intra-op threads per training process; 0 leaves torch's default
    log_every: int = 10  # steps


@dataclass
class EvalConfig:
    batch_size: int = 32
    # RANSAC inlier threshold (image px): max(ransac_reprojection_px, ransac_reprojection_crop x the
    # diagonal of the crop the keypoints came from). Keypoint errors scale with the crop's pixel size
    # (a heatmap px is crop side / heatmap side), so a fixed px threshold rejects most keypoints of
    # a close-up in a large image: 5 px alone failed 64 % of 1280x720 validation frames (training.md).
    ransac_reprojection_px: float = 5.0
    ransac_reprojection_crop: float = 0.05
    ransac_iterations: int = 200
    ransac_confidence: float = 0.999  # RANSAC's stop: probability that one sample was outlier-free
    # The minimal solver inside cv2.solvePnPRansac: "sqpnp" (a globally optimal solver, robust
    # with few points) or "iterative" (OpenCV's default: DLT/EPnP start + Levenberg-Marquardt).
    pnp_solver: Literal["sqpnp", "iterative"] = "sqpnp"
    min_confidence: float = 0.1  # keypoints with a lower heatmap peak are dropped before PnP
    refine: bool = True  # Levenberg-Marquardt on the RANSAC inliers (spacepose.pose, step 4)
    # How the refinement counts each inlier: "uniform" (cv2.solvePnPRefineLM) or "confidence" (each
    # residual scaled by the keypoint's heatmap peak): lower mean E_q than "uniform" on 34 of 36
    # evaluations (the other two 0.01 deg higher), E_t as low or lower on 26 of 30
    # (benchmarks/results/evaluation.md, "Confidence-weighted refinement").
    refine_weights: Literal["uniform", "confidence"] = "confidence"
    # What is done around cv2.solvePnPRansac (spacepose.pose): "spacepose" drops keypoints under
    # min_confidence (4 kept at least), recounts the inliers under the final pose (>= 4) and rejects
    # a pose with t_z <= 0 or an inlier behind the camera; "opencv" hands every keypoint to OpenCV
    # and returns its answer as it is (min_confidence must then be 0).
    pnp_checks: Literal["opencv", "spacepose"] = "spacepose"
    # Test-time rotation: the final heatmaps are averaged over this many quarter turns of the crops
    # about their centre (1: off; 2: 0 and 180 deg; 4: every quarter turn, square inputs only). A
    # turn about the optical axis is a valid view of a crop-centred body (a flip is not: it mirrors
    # an asymmetric spacecraft), but only for a model trained on every turn, so > 1 needs
    # data.augment.rotation_deg >= 180. Training validation always runs one view (it only ranks
    # checkpoints); evaluate and predict use this.
    test_rotations: int = 1
    # Also solve each test-time view's own pose on the sequence road (predict, track, adapt; not
    # evaluate's annotated crops) and record its largest angle to the averaged maps' pose
    # (Predictions.view_spread_deg, keypoints.csv's last column; 180 where a PnP fails):
    # a look-alike half-turn is rarely read by every view, so a large spread flags it without labels
    # (benchmarks/results/adapt.md, "... the views' agreement"). Costs test_rotations more PnP solves a frame.
    view_spread: bool = False


@dataclass
class InferConfig:
    """How inference runs (evaluate, predict, track, training's validation aside): its own section,
    so that how a model was trained (``train.amp``, ``train.threads``) never decides how it infers."""

    device: str = "auto"  # auto (CUDA when available), cpu, cuda or cuda:N; --device overrides it
    # Autocast of the network's forward on CUDA ("none": fp32). Heatmap decoding and PnP are fp32
    # whatever this says; bf16 rounds the heatmaps' peaks to 8 bits of mantissa, so it is opt-in.
    autocast: Literal["none", "bf16", "fp16"] = "none"
    threads: int = 0  # torch intra-op threads on the CPU; 0 leaves torch's default (capped by the cores)


# The median frame confidence (keypoints' mean heatmap peak, one view) of zoo:cpu-single-frame on
# the demo's validation split (640 frames, benchmarks/results/tracking.md): the scale the
# track.*_confidence thresholds are stated for.
CPU_CONFIDENCE_MEDIAN = 0.97


@dataclass
class TrackConfig:
    """``spacepose track``: the SE(3) filter over per-frame poses and its look-alike hypotheses
    (spacepose.tracking). Angles in degrees, lengths in metres, times in seconds."""

    # Process noise: spectral densities of white angular and linear acceleration, as their square
    # roots (deg/s^2 / sqrt(Hz), m/s^2 / sqrt(Hz)). A tumbling target at constant rate needs little;
    # higher values follow faster changes of rate at the cost of more jitter.
    # Measured on the demo's long sequences (benchmarks/results/tracking.md): 1.0 and 0.2.
    angular_accel_deg: float = 1.0
    linear_accel_m: float = 0.2
    # Velocity uncertainty of a new track (it starts at rest).
    initial_rate_deg_s: float = 30.0
    initial_speed_m_s: float = 0.5
    # A measured pose's covariance is sigma^2 (J^T J)^-1, J the Jacobian of its inlier keypoints'
    # projections (image px) in attitude and position; sigma = max(this, the PnP reprojection
    # error) / the keypoints' mean confidence (an unsure frame weighs less).
    min_keypoint_sigma_px: float = 1.0
    # Innovation gate: the squared Mahalanobis distance (6 degrees of freedom) a measurement may have;
    # 22.46 is the 0.999 quantile. A frame is sure when its keypoints' mean confidence is at least
    # sure_confidence: a track that rejects reinit_after sure frames in a row (reinit_after_unsure,
    # if no sure frame ever supported it) starts again, while an unsure frame it rejects is coasted
    # through. The network's confidence is what tells a wrong pose from a lost track (on the demo's
    # long sequences, 42 of 52 frames below 0.7 are posed > 90 deg off, none of 1377 above 0.9). A
    # track also starts again after max_coast frames in a row without a usable measurement, whatever
    # their confidence; the offline pass bridges a track no sure frame supported from its sure
    # neighbours within max_coast frames.
    gate_chi2: float = 22.46
    reinit_after: int = 5
    reinit_after_unsure: int = 2
    sure_confidence: float = 0.8
    # A heatmap's peak, and so the confidence, depends on how the model was trained: the keypoints'
    # mean confidence of a model's typical frame is 0.96 for the cpu preset's sigma-2 heatmaps and
    # 0.64 (single-frame) or 0.81 (motion-aware) for sigma-1
    # ones, which never reach 0.8. confidence_scale "validation" reads sure_confidence as stated for
    # a model of the cpu preset's scale (CPU_CONFIDENCE_MEDIAN): when a checkpoint is loaded it
    # becomes sure_confidence x its validation's median frame confidence (the checkpoint's
    # metrics.confidence_median) / CPU_CONFIDENCE_MEDIAN, and confidence_scale "absolute", so the
    # loaded config, and an export of it, state the threshold used. "absolute": as it is. The
    # re-detection and detection thresholds below stay absolute: scaled too, they kept crops that
    # had lost the spacecraft (benchmarks/results/tracking.md, 2026-12-24).
    confidence_scale: Literal["absolute", "validation"] = "absolute"
    max_coast: int = 60
    # Look-alike attitudes (body rotation vectors, deg) tried beside each measured pose: the three
    # body half-turns of a box-like spacecraft (Proba-2's, whose wings look alike under each), plus
    # those find_lookalikes finds in points.json within lookalike_tolerance (RMS residual / radius).
    lookalikes: tuple[tuple[float, float, float], ...] = ((180.0, 0.0, 0.0), (0.0, 180.0, 0.0), (0.0, 0.0, 180.0))
    lookalike_tolerance: float = 0.05
    # A candidate's cost adds to its d2 the fit of its reprojected keypoints to the network's:
    # fit_weight x the confidence-weighted mean of min((residual / sigma)^2, fit_clip^2). The PnP
    # pose fits its keypoints; a look-alike fits them only where the keypoint set is symmetric.
    fit_weight: float = 6.0
    fit_clip: float = 3.0
    # Hypotheses: a new track opens one per candidate (the pose and its look-alikes); a track whose
    # summed cost exceeds the best's by prune_margin (~10 frames of full disagreement) is closed.
    # Every hypothesis always finds a candidate in the look-alike orbit, so only the costs part
    # them; and when the best track has taken a look-alike over the network's own pose reopen_after
    # frames in a row, the frame's candidates open as new hypotheses beside it, so a wrong choice
    # made early is undone as soon as the evidence turns.
    prune_margin: float = 500.0
    reopen_after: int = 10
    # The crop of the next frame: the box of the last frame's keypoints moved along the track's
    # prediction. A frame whose keypoints' mean confidence is below redetect_confidence (a crop
    # that lost the spacecraft: 0.4 against 0.9 on the demo's sequences) makes the next frame
    # start again from a whole-image detection.
    crop_from_track: bool = True
    redetect_confidence: float = 0.6
    track_box_enlarge: float = 1.1  # the last keypoints' box, enlarged by this, is the next crop's box
    # The search for the spacecraft in a frame no earlier frame places (spacepose.inference.search):
    # the whole image, then the box of its more confident keypoints (enlarged by detection_enlarge)
    # at detection_scales; the most confident scale's keypoints, their box enlarged by
    # refine_enlarge, give the crop. Below detection_confidence (mean keypoint confidence) the
    # spacecraft is looked for in half-overlapping tiles of tile_fractions of the image's shorter
    # side; a crop from the earlier frames that stays below it is tried again at rescales. A run
    # of unsure frames searches once, then crops where its last frame was seen, searching again
    # every search_every frames of the run: an unsure model costs a few passes a frame, not ~50.
    detection_scales: tuple[float, ...] = (1.0, 1.6, 2.5, 4.0)
    detection_enlarge: float = 1.25
    refine_enlarge: float = 1.1
    detection_confidence: float = 0.75
    tile_fractions: tuple[float, ...] = (0.5, 0.33)
    rescales: tuple[float, ...] = (0.7, 1.6)
    search_every: int = 50


@dataclass
class Config:
    name: str = "custom"
    num_keypoints: int = 8
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    infer: InferConfig = field(default_factory=InferConfig)
    track: TrackConfig = field(default_factory=TrackConfig)

    @property
    def heatmap_size(self) -> tuple[int, int]:
        """(h, w) of the heatmaps: the input size divided by the heatmap stride."""
        h, w = self.data.input_size
        s = self.data.heatmap.stride
        return h // s, w // s


def window_of(offsets: tuple[int, ...]) -> tuple[int, ...]:
    """Every frame offset of a window in time order, 0 (the target) included: (-7, 7) -> (-7, 0, 7).

    ConfigError (a ValueError) unless ``offsets`` are non-empty, non-zero and increasing."""
    offsets = tuple(int(o) for o in offsets)
    if not offsets or 0 in offsets or list(offsets) != sorted(set(offsets)):
        raise ConfigError(f"offsets must be non-zero and increasing, got {list(offsets)}")
    return tuple(sorted(offsets + (0,)))


def _check_offsets(offsets: tuple[int, ...] | None) -> None:
    """ConfigError unless ``data.offsets`` is null or a non-empty increasing list of non-zero frames."""
    if offsets is None:
        return
    try:
        window_of(offsets)
    except ConfigError:
        raise ConfigError(
            f"data.offsets = {list(offsets)}; expected non-zero frame offsets in increasing order, e.g. "
            "[-7, 7] (the paper), [-14, -7] (causal) or [-14, -7, 7, 14] (long); null for [-gap, gap]"
        ) from None


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Check and convert one YAML value to the annotated type, or raise ConfigError naming the key."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Literal:
        if value not in args or isinstance(value, bool):
            raise ConfigError(f"{key}: expected one of {', '.join(map(str, args))}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        item_type = args[0]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, item_type, key) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {value!r}")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args))
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, str):
            # YAML 1.1 reads "1e-4" (no dot) as a string; users write learning rates that way.
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def _apply(obj: Any, values: dict[str, Any], prefix: str, source: str) -> None:
    """Set fields of the dataclass ``obj`` from a nested dict, recursing into sub-configs."""
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: {prefix or 'top level'} must be a mapping, got {values!r}")
    hints = _type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    for key, value in values.items():
        full = f"{prefix}{key}"
        if key not in names:
            raise ConfigError(
                f"{source}: unknown key '{full}'; valid keys here: {', '.join(prefix + n for n in names)}"
            )
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            _apply(current, value, f"{full}.", source)
        else:
            setattr(obj, key, _coerce(value, hints[key], f"{source}: {full}"))


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys at the top level")
    return data


def _resolve_source(preset_or_file: str) -> Path:
    path = Path(preset_or_file)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.exists():
            raise ConfigError(f"config file {path} does not exist")
        return path
    preset = PRESET_DIR / f"{preset_or_file}.yaml"
    if not preset.exists():
        raise ConfigError(
            f"unknown preset '{preset_or_file}'; presets: {', '.join(preset_names())} (or a .yaml file)"
        )
    return preset


def _layers(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[Path, dict[str, Any]]]:
    """The YAML layers of a config, base first, following ``base:`` links."""
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'base' presets form a cycle")
    data = _read_yaml(path)
    base = data.pop("base", None)
    layers = []
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"{path}: 'base' must name a preset or a file")
        base_path = _resolve_source(base if not base.endswith((".yaml", ".yml")) else str(path.parent / base))
        layers = _layers(base_path, seen + (path.resolve(),))
    return layers + [(path, data)]


def parse_override(text: str) -> tuple[str, Any]:
    """``a.b=value`` -> ("a.b", parsed YAML scalar or list)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like key=value (e.g. train.epochs=5)")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw != "" else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def _nest(key: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node[part] = {}
        node = node[part]
    node[parts[-1]] = value
    return out


def load_config(preset_or_file: str = "cpu", overrides: list[str] | None = None) -> Config:
    """Build a Config from a preset name or a YAML file, then apply dotted ``key=value`` overrides."""
    cfg = Config()
    for path, data in _layers(_resolve_source(preset_or_file)):
        _apply(cfg, data, "", str(path))
    for text in overrides or []:
        _apply_override(cfg, text)
    validate_config(cfg)
    return cfg


def _apply_override(cfg: Config, text: str, prefixes: tuple[str, ...] = ("",)) -> None:
    """Apply one dotted ``key=value`` override to ``cfg``; only keys under one of ``prefixes``."""
    key, value = parse_override(text)
    if not key.startswith(prefixes):
        raise ConfigError(f"override '{text}': only {', '.join(p + '*' for p in prefixes)} keys can be set here "
                          "(a checkpoint's model, data and training settings are the ones it was trained with); "
                          "e.g. eval.pnp_checks=opencv or track.sure_confidence=0.6")
    _apply(cfg, _nest(key, value), "", f"override '{text}'")


def with_overrides(cfg: Config, overrides: list[str]) -> Config:
    """A copy of ``cfg`` with dotted ``key=value`` overrides of any key applied, then checked."""
    cfg = copy.deepcopy(cfg)
    for text in overrides:
        _apply_override(cfg, text)
    validate_config(cfg)
    return cfg


INFERENCE_SECTIONS = ("eval.", "infer.", "track.")  # what a command that loads a checkpoint may override


def with_inference_overrides(cfg: Config, overrides: list[str]) -> Config:
    """A copy of ``cfg`` with dotted ``eval.*``, ``infer.*`` and ``track.*`` overrides applied (how to
    infer, evaluate and track; a checkpoint's model, data and training settings stay its own)."""
    cfg = copy.deepcopy(cfg)
    for text in overrides:
        _apply_override(cfg, text, INFERENCE_SECTIONS)
    validate_config(cfg)
    return cfg


def config_from_dict(data: dict[str, Any], source: str = "config") -> Config:
    """Rebuild a Config from ``config_to_dict`` output (e.g. the copy saved in a checkpoint).

    A key the dict lacks (a checkpoint of an earlier spacepose) takes its value from the preset the
    dict names (``name``), or, when it names none, the value every preset agrees on (a key added
    later with one value everywhere, e.g. an augmentation off in all presets); never from a default
    no preset uses. A dict that lacks a key the presets disagree on and names no preset is a
    ConfigError listing the keys."""
    missing = _missing_keys(Config(), data)
    if not missing:
        cfg = Config()
    elif isinstance(data, dict) and data.get("name") in preset_names():
        cfg = load_config(str(data["name"]))
    elif (agreed := _preset_agreeing_on(missing)) is not None:
        cfg = agreed
    else:
        raise ConfigError(f"{source}: lacks {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''} and names no "
                          f"preset to take them from (name = {data.get('name') if isinstance(data, dict) else None!r}); "
                          "`spacepose upgrade-checkpoint OLD NEW --fill-from PRESET` writes a copy with them")
    _apply(cfg, data, "", source)
    validate_config(cfg)
    return cfg


def _preset_agreeing_on(keys: list[str]) -> Config | None:
    """A preset's config when every preset sets each dotted key in ``keys`` to the same value, else None."""
    presets = [load_config(name) for name in preset_names()]

    def value(cfg: Config, key: str) -> Any:
        for part in key.split("."):
            cfg = getattr(cfg, part)
        return cfg

    agreed = all(value(cfg, key) == value(presets[0], key) for key in keys for cfg in presets[1:])
    return presets[0] if agreed else None


def _missing_keys(obj: Any, data: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields of dataclass ``obj`` that the nested dict ``data`` does not set."""
    if not isinstance(data, dict):
        return []
    missing = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name not in data:
            missing.append(f"{prefix}{f.name}")
        elif dataclasses.is_dataclass(value):
            missing += _missing_keys(value, data[f.name], f"{prefix}{f.name}.")
    return missing


def config_to_dict(cfg: Config) -> dict[str, Any]:
    def convert(value: Any) -> Any:
        if isinstance(value, tuple):
            return [convert(v) for v in value]
        if isinstance(value, dict):
            return {k: convert(v) for k, v in value.items()}
        return value

    return convert(dataclasses.asdict(cfg))


def save_config(cfg: Config, path: Path) -> None:
    path.write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


def _check_choice(value: str, choices: tuple[str, ...], key: str) -> None:
    if value not in choices:
        raise ConfigError(f"{key} = {value!r}; expected one of {', '.join(choices)}")


def check_test_rotations(cfg: Config, rotations: int, key: str) -> None:
    """ConfigError unless ``rotations`` quarter turns (the value of ``key``) suit this model's config."""
    if rotations not in (1, 2, 4):
        raise ConfigError(f"{key} = {rotations}; expected 1 (off), 2 (0 and 180 deg) or 4 (every quarter turn)")
    if rotations == 1:
        return
    h, w = cfg.data.input_size
    if rotations == 4 and h != w:
        raise ConfigError(
            f"{key} = 4 needs a square data.input_size (a quarter turn swaps its sides); "
            f"got {cfg.data.input_size}: set it to 2 or 1"
        )
    augment = cfg.data.augment
    if not augment.enabled or augment.rotation_deg < 180.0:
        raise ConfigError(
            f"{key} = {rotations}: the model was trained with in-plane rotations up to "
            f"{augment.rotation_deg if augment.enabled else 0.0} deg (data.augment); averaging over turns "
            "needs a model trained on every turn (rotation_deg >= 180); set it to 1 otherwise"
        )


def _check_track(track: TrackConfig) -> None:
    """The tracker's settings in their ranges: counts of frames >= 1, confidences in [0, 1], the
    gate and the noise levels positive."""
    for name in ("reinit_after", "reinit_after_unsure", "max_coast", "reopen_after", "search_every"):
        if getattr(track, name) < 1:
            raise ConfigError(f"track.{name} = {getattr(track, name)}; expected a number of frames >= 1")
    for name in ("sure_confidence", "redetect_confidence", "detection_confidence"):
        if not 0.0 <= getattr(track, name) <= 1.0:
            raise ConfigError(f"track.{name} = {getattr(track, name)}; expected a mean keypoint confidence in [0, 1]")
    for name in ("gate_chi2", "min_keypoint_sigma_px", "fit_clip", "prune_margin", "angular_accel_deg", "linear_accel_m"):
        if not getattr(track, name) > 0.0:
            raise ConfigError(f"track.{name} = {getattr(track, name)}; expected > 0")
    for name in ("track_box_enlarge", "detection_enlarge", "refine_enlarge"):
        if not getattr(track, name) >= 1.0:
            raise ConfigError(f"track.{name} = {getattr(track, name)}; expected a box enlargement >= 1")
    for name in ("detection_scales", "rescales", "tile_fractions"):
        values = getattr(track, name)
        if not values or min(values) <= 0.0 or (name == "tile_fractions" and max(values) > 1.0):
            raise ConfigError(f"track.{name} = {list(values)}; expected a non-empty list of positive "
                              f"{'shares of the image side, at most 1' if name == 'tile_fractions' else 'scales'}")


# data.augment keys with a bounded range: (low, high, low included, high included, what they are).
_AUGMENT_RANGES = {
    "color_cast": (0.0, 1.0, True, False, "a per-channel gain spread"),
    "erase_prob": (0.0, 1.0, True, True, "a probability"),
    "erase_max_area": (0.02, 1.0, False, True, "the largest erased share of the crop's area"),
    "flare_prob": (0.0, 1.0, True, True, "a probability"),
    "flare_strength": (0.0, 2.0, True, True, "a flare peak as a fraction of full range"),
    "vignetting": (0.0, 1.0, True, False, "a darkening at the crop corner"),
    "style_prob": (0.0, 1.0, True, True, "a probability"),
    "frame_jitter": (0.0, 1.0, True, False, "a per-frame gain spread"),
    "exposure_prob": (0.0, 1.0, True, True, "a probability"),
    "exposure_stops": (0.0, 4.0, False, True, "the largest exposure error in stops (a gain of 2**stops)"),
    "grayscale_prob": (0.0, 1.0, True, True, "a probability"),
    "chroma_blur_prob": (0.0, 1.0, True, True, "a probability"),
    "chroma_blur_sigma": (0.0, 8.0, True, True, "the largest chroma blur sigma in crop px"),
    "jpeg_prob": (0.0, 1.0, True, True, "a probability"),
    "jpeg_quality_min": (5, 95, True, True, "the lowest JPEG quality drawn (the highest is 95)"),
    "randconv_prob": (0.0, 1.0, True, True, "a probability"),
}


def _check_augment(augment: AugmentConfig) -> None:
    """ConfigError unless the window ops' settings lie in their ranges (NaN lies in none)."""
    for name, (low, high, low_in, high_in, what) in _AUGMENT_RANGES.items():
        value = getattr(augment, name)
        if not ((value >= low if low_in else value > low) and (value <= high if high_in else value < high)):
            interval = f"{'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"
            raise ConfigError(f"data.augment.{name} = {value}; expected {what} in {interval}")


def _check_crop_jitter(augment: AugmentConfig) -> None:
    """ConfigError unless the crop jitter's law is known and its rotation probability in [0, 1]."""
    _check_choice(augment.jitter_law, ("uniform", "mmpose"), "data.augment.jitter_law")
    if not 0.0 <= augment.rotation_prob <= 1.0:
        raise ConfigError(f"data.augment.rotation_prob = {augment.rotation_prob}; expected a probability in [0, 1]")


def _check_pnp_checks(evaluation: EvalConfig) -> None:
    """ConfigError unless eval.pnp_checks is known and, for "opencv", no keypoint is dropped."""
    _check_choice(evaluation.pnp_checks, ("opencv", "spacepose"), "eval.pnp_checks")
    if evaluation.pnp_checks == "opencv" and evaluation.min_confidence != 0.0:
        raise ConfigError(
            f"eval.min_confidence = {evaluation.min_confidence} drops keypoints, which eval.pnp_checks = opencv "
            "never does (every keypoint goes to OpenCV); set eval.min_confidence=0 or eval.pnp_checks=spacepose"
        )


def validate_config(cfg: Config) -> None:
    """Cross-field checks that the types alone cannot express."""
    _check_track(cfg.track)
    _check_augment(cfg.data.augment)
    _check_choice(cfg.data.mockup_scale, ("multiply", "divide"), "data.mockup_scale")
    _check_crop_jitter(cfg.data.augment)
    _check_pnp_checks(cfg.eval)
    if cfg.num_keypoints < 4:
        raise ConfigError(f"num_keypoints = {cfg.num_keypoints}; PnP needs at least 4")
    if cfg.data.gap < 1:
        raise ConfigError(f"data.gap = {cfg.data.gap}; expected >= 1")
    _check_offsets(cfg.data.offsets)
    h, w = cfg.data.input_size
    p = cfg.model.encoder.patch_size
    s = cfg.data.heatmap.stride
    if h % p or w % p:
        raise ConfigError(f"data.input_size = {cfg.data.input_size} must be divisible by model.encoder.patch_size = {p}")
    up = 2**cfg.model.head.num_deconv
    if p // up != s:
        raise ConfigError(
            f"patch_size {p} / 2**head.num_deconv ({up}) must equal data.heatmap.stride {s}: "
            "the decoder upsamples tokens to the heatmap grid"
        )
    if (cfg.model.encoder.pixel_mean is None) != (cfg.model.encoder.pixel_std is None):
        raise ConfigError("model.encoder.pixel_mean and model.encoder.pixel_std: set both or neither")
    if cfg.model.encoder.pixel_std is not None and min(cfg.model.encoder.pixel_std) <= 0:
        raise ConfigError(f"model.encoder.pixel_std = {cfg.model.encoder.pixel_std}; expected positive values")
    if cfg.model.encoder.embed_dim % cfg.model.encoder.num_heads:
        raise ConfigError("model.encoder.embed_dim must be divisible by model.encoder.num_heads")
    if cfg.model.encoder.embed_dim % cfg.model.fusion.num_heads:
        raise ConfigError("model.encoder.embed_dim must be divisible by model.fusion.num_heads")
    if cfg.train.steps < 0 or cfg.train.epochs < 1:
        raise ConfigError(f"train.steps = {cfg.train.steps} (expected >= 0; 0 = by epochs) and "
                          f"train.epochs = {cfg.train.epochs} (expected >= 1)")
    if cfg.train.batch_size < 1:
        raise ConfigError("train.batch_size must be >= 1")
    if not 0.0 <= cfg.train.warm_start < 1.0:
        raise ConfigError(f"train.warm_start = {cfg.train.warm_start}; expected a share of the budget in [0, 1)")
    if cfg.eval.ransac_reprojection_px <= 0 or cfg.eval.ransac_reprojection_crop < 0:
        raise ConfigError(
            f"eval.ransac_reprojection_px = {cfg.eval.ransac_reprojection_px} (expected > 0 image px) and "
            f"eval.ransac_reprojection_crop = {cfg.eval.ransac_reprojection_crop} (expected >= 0, a share of the crop diagonal)"
        )
    check_test_rotations(cfg, cfg.eval.test_rotations, "eval.test_rotations")
    if cfg.data.cache and cfg.data.cache_context < 1.0:
        raise ConfigError(f"data.cache_context = {cfg.data.cache_context}; expected >= 1 (crop sides)")
