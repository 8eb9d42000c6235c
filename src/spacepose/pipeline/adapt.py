"""Label-free adaptation to a user's own footage: self-training through the tracker.

Each round: track the unlabelled sequences with the current model (``inference.track_split``,
online and smoothed), keep the frames of the smoothed track that a sure frame supports (and, with
``AdaptPlan.max_view_spread_deg``, whose test-time views agree: ``trusted_views``), turn each
kept pose into keypoint pseudo-labels (the 3D keypoints projected with it; a keypoint counts as
visible where it projects into the image and, when the synthetic set names the spacecraft's mesh
(``known_mesh``), the mesh does not hide it at that pose (``synthetic.labels.mesh_visibility``, the
generator's own rule), else where the network's confidence there reaches
``AdaptPlan.visible_confidence``), and fine-tune on them mixed with the labelled synthetic set's
training split (so the model cannot drift to a self-consistent wrong answer), validating on its
val split. The round's model is then tracked again; a round that makes the track less
self-consistent (fewer supported frames, or per-frame poses further from the smoothed track), or
that loses more than ``AdaptPlan.synthetic_drop`` points of PCK@10 on the labelled synthetic set's
val split against the model before adaptation (the footage learned at the cost of what the model
could already read), stops the loop and the previous model is kept.

The footage's labels, when it has any, are never read for training: pseudo-labels come from the
track alone. They are only compared afterwards (``pseudo_label_error``: the pseudo-labels'
keypoint and rotation errors), and with ``test_split`` the model before and after is evaluated on
a held-out split of the footage.

``--mode tta`` (``adapt_statistics``) is the light alternative: no training, the BatchNorm
statistics outside the frozen flow model re-estimated on the footage's tracked crops, kept under
the same guards.

Files in ``out``: ``round-<k>/`` (the k-th fine-tuning run: ``best.pt``, ``last.pt``, logs),
``adapt.json`` (the visibility's source; per round: pseudo-labels, supported share, disagreement,
agreement with the previous round, pseudo-label error, steps, minutes; rewritten after each round,
so an interrupted run resumes at the round it stopped in, ``train``'s own resume finishing that
round's run) and ``adapted.pt`` (the kept model's checkpoint).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spacepose import metrics
from spacepose.atomic import atomic_write_text
from spacepose.config import INFERENCE_SECTIONS, Config, ConfigError, with_overrides
from spacepose.data.records import Dataset, DataError, Frame, Sequence
from spacepose.geometry import inside_image, project_points
from spacepose.inference.track import TrackRun, track_split
from spacepose.synthetic.labels import mesh_visibility
from spacepose.tracking.tracker import frame_confidence
from spacepose.weights.checkpoint import load_checkpoint, save_checkpoint

ADAPT_RECORD = "adapt.json"


@dataclass(frozen=True)
class AdaptPlan:
    """How ``adapt`` runs: ``rounds`` of ``steps`` optimiser steps each (batch: the checkpoint's;
    rate: ``lr_ratio`` x its fine-tuning rate, ``train.warm_start_lr_ratio`` x ``train.lr``); a keypoint of
    a pseudo-label is visible where the network's confidence reaches ``visible_confidence``; a round
    is kept unless the per-frame poses' mean angle to the smoothed track grows by more than
    ``disagreement_growth`` (a ratio), its supported share falls by more than ``supported_drop``
    (shares in [0, 1]) without that angle falling by the same ratio or by more than
    ``supported_drop_max`` at all (``round_is_better``), or its PCK@10 on the synthetic set's val
    split falls more than ``synthetic_drop`` points below the starting model's. Each pseudo-labelled
    sequence enters a round's training split ``footage_repeats`` times (the footage's share of the
    batches: 1 gives it its frames' share of the joined set). ``max_view_spread_deg``: a frame is kept
    only where its test-time views' own poses lie within this angle of the averaged maps' pose
    (``eval.view_spread``; None: every supported frame)."""

    rounds: int = 2
    steps: int = 400
    # A quarter of the checkpoint's fine-tuning rate: at its full rate a converged model lost 0.5-1.4
    # points of the labelled synthetic set in a round and the guard refused six rounds of seven; at
    # a quarter five rows of eight kept one (benchmarks/results/adapt.md, "A quarter of the rate").
    lr_ratio: float = 0.25
    visible_confidence: float = 0.3
    supported_drop: float = 0.01
    supported_drop_max: float = 0.05
    disagreement_growth: float = 1.1
    synthetic_drop: float = 0.5
    footage_repeats: int = 1
    max_view_spread_deg: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rounds < 1 or self.steps < 1:
            raise ConfigError(f"--rounds {self.rounds} and --steps {self.steps} must be >= 1")
        if not 1 <= self.footage_repeats <= 100:
            raise ConfigError(f"--footage-repeats {self.footage_repeats}: expected a whole number of times in [1, 100]")
        if not 0.0 < self.lr_ratio <= 10.0:
            raise ConfigError(f"--lr-ratio {self.lr_ratio}: expected the rounds' rate over the checkpoint's fine-tuning "
                              "rate in (0, 10]")
        if not 0.0 <= self.visible_confidence <= 1.0:
            raise ConfigError(f"--visible-confidence {self.visible_confidence}: expected a confidence in [0, 1]")
        if not 0.0 <= self.supported_drop <= self.supported_drop_max <= 1.0:
            raise ConfigError(f"supported_drop {self.supported_drop} and supported_drop_max {self.supported_drop_max}: "
                              "expected shares with 0 <= supported_drop <= supported_drop_max <= 1")
        if self.max_view_spread_deg is not None and not 0.0 < self.max_view_spread_deg <= 180.0:
            raise ConfigError(f"--max-view-spread {self.max_view_spread_deg}: expected an angle in (0, 180] deg")
        if not 0.0 <= self.synthetic_drop <= 100.0:
            raise ConfigError(f"--synthetic-drop {self.synthetic_drop}: expected points of PCK@10 in [0, 100]")


# ----------------------------------------------------------------------------------------------
# Checks before anything runs


def check_inputs(checkpoint: Path | str, footage: Dataset, split: str, synthetic: Dataset) -> None:
    """DataError before any work when the inputs do not fit together: an ONNX file (it cannot be
    trained), footage out of time order or whose first image is not its camera's size, a synthetic
    set of another spacecraft (other 3D keypoints) or without a train split."""
    from spacepose.data.table import read_image_size
    from spacepose.pipeline.track import check_time_order

    if str(checkpoint).endswith(".onnx"):
        raise DataError(f"--checkpoint {checkpoint}: an ONNX file cannot be fine-tuned; give its PyTorch checkpoint")
    if split not in footage.splits:
        raise DataError(f"--split {split}: {footage.root} has splits {', '.join(footage.splits)}")
    check_time_order(footage, split)

    if "train" not in synthetic.splits:
        raise DataError(f"--synthetic {synthetic.root}: no train split to mix with the pseudo-labels")
    if synthetic.keypoints_3d.shape != footage.keypoints_3d.shape or not np.allclose(
            synthetic.keypoints_3d, footage.keypoints_3d, atol=1e-3):
        raise DataError(f"--synthetic {synthetic.root}: its 3D keypoints are not the footage's points.json "
                        f"({len(synthetic.keypoints_3d)} against {len(footage.keypoints_3d)} keypoints, or other "
                        "positions): a synthetic set of another spacecraft")
    for sequence in footage.split(split):
        width, height = read_image_size(sequence.frames[0].image_path)
        if (width, height) != (footage.camera.width, footage.camera.height):
            raise DataError(f"{sequence.frames[0].image_path}: image is {width}x{height} px but the camera is "
                            f"{footage.camera.width}x{footage.camera.height}")


# ----------------------------------------------------------------------------------------------
# The spacecraft's mesh, when the synthetic set says which it is


@dataclass(frozen=True)
class KnownMesh:
    """The target's surface for the pseudo-labels' visibility: ``triangles`` (T, 3, 3) in the body
    frame, metres as the model reads points.json; ``length_scale``: its size against the built-in
    model's (the occlusion tolerance's, ``synthetic.labels.depth_tolerance``); ``source``: in words."""

    triangles: np.ndarray
    length_scale: float
    source: str


def known_mesh(synthetic: Dataset, keypoints_3d: np.ndarray) -> tuple[KnownMesh | None, str]:
    """The mesh ``synthetic`` was generated from (its dataset.json's generator record: the built-in
    Proba-2-like model, or the mesh file ``spacepose generate --model`` read, unchanged since: same
    checksum) scaled onto ``keypoints_3d`` (N, 3) m, the footage's points as the model reads them
    (a mock-up's scale); None where there is no such mesh, with the reason, in words."""
    from spacepose.synthetic.spacecraft import proba2_model

    path = Path(synthetic.root) / "dataset.json"
    try:
        generator = json.loads(path.read_text(encoding="utf-8")).get("generator")
    except (OSError, ValueError, AttributeError):
        generator = None
    if not isinstance(generator, dict) or generator.get("name") != "spacepose.synthetic":
        return None, f"{path}: the synthetic set was not made by spacepose generate, so no mesh is known"
    if isinstance(generator.get("mesh"), dict):
        return _recorded_mesh(generator["mesh"], keypoints_3d, path)
    if generator.get("model") != "proba2-like":
        return None, f"{path}: generator model {generator.get('model')!r} is not one mesh (a fleet)"
    model = proba2_model()
    return _scaled_mesh(model.mesh.triangles(), model.keypoints, keypoints_3d, "the built-in Proba-2-like model")


def _recorded_mesh(record: dict, keypoints_3d: np.ndarray, path: Path) -> tuple[KnownMesh | None, str]:
    from spacepose.atomic import file_sha256
    from spacepose.synthetic.mesh_model import body_triangles

    mesh_file = Path(str(record.get("file", "")))
    if not mesh_file.is_file():
        return None, f"{path}: the mesh it was generated from, {mesh_file}, is not there"
    if file_sha256(mesh_file) != record.get("sha256"):
        return None, f"{mesh_file}: changed since the synthetic set was generated from it (another checksum)"
    triangles = body_triangles(mesh_file, np.asarray(record["mesh_to_body"], dtype=np.float64))
    points = np.asarray(record.get("keypoints", {}).get("points_m", []), dtype=np.float64)
    return _scaled_mesh(triangles, points, keypoints_3d, str(mesh_file))


def _scaled_mesh(triangles: np.ndarray, model_points: np.ndarray, keypoints_3d: np.ndarray,
                 source: str) -> tuple[KnownMesh | None, str]:
    """The mesh scaled by the one factor that takes its own keypoints onto ``keypoints_3d``; None
    when no factor does (to 0.1 % of the points' extent)."""
    from spacepose.synthetic.mesh_model import reference_radius

    points = np.asarray(keypoints_3d, dtype=np.float64)
    if model_points.shape != points.shape or not np.any(model_points):
        return None, f"{source}: its keypoints are not the footage's ({len(model_points)} against {len(points)})"
    scale = float(np.sum(points * model_points) / np.sum(model_points * model_points))
    extent = float(np.ptp(points, axis=0).max())
    if scale <= 0 or not np.allclose(scale * model_points, points, atol=1e-3 * extent):
        return None, f"{source}: its keypoints are not the footage's points.json at any one scale"
    scaled = np.asarray(triangles, dtype=np.float64) * scale
    radius = float(np.linalg.norm(scaled.reshape(-1, 3), axis=1).max())
    return (KnownMesh(scaled, radius / reference_radius(), source),
            f"self-occlusion of {source}" + (f" at {scale:g} x its size" if abs(scale - 1.0) > 1e-9 else ""))


# ----------------------------------------------------------------------------------------------
# Pseudo-labels and the track's self-consistency


def tracked_poses(run: TrackRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q (F, 4), t (F, 3), kept (F,)) of the smoothed track: the frames a sure frame supports."""
    track = run.smoothed if run.smoothed is not None else run.online
    kept = track.supported & np.all(np.isfinite(track.q), axis=1) & np.all(np.isfinite(track.t), axis=1)
    return track.q, track.t, kept


def _confidence_note(run: TrackRun, cfg: Config) -> str:
    """Where the footage's confidences lie against ``track.sure_confidence``: a model trained on
    narrower heatmaps (data.heatmap.sigma) peaks lower, and may never reach a threshold set for wider ones."""
    mean = frame_confidence(run.predictions.confidence)
    highest = float(mean.max()) if mean.size else 0.0
    return (f"the keypoints' mean confidence reached at most {highest:.2f} against track.sure_confidence "
            f"{cfg.track.sure_confidence:g}, median {float(np.median(mean)) if mean.size else 0.0:.2f}; "
            "track.confidence_scale=validation (the threshold on the model's own confidence scale) or a lower "
            "track.sure_confidence=VALUE is an override of adapt")


def pseudo_sequences(run: TrackRun, footage: Dataset, split: str, visible_confidence: float,
                     mesh: KnownMesh | None = None) -> list[Sequence]:
    """The footage's pseudo-labelled frames (module docstring) as sequences of consecutive kept
    frames (a window's neighbours must be its real neighbours in time), each carrying the footage's
    camera (``Sequence.camera``); with ``mesh``, visibility from its self-occlusion at each pose."""
    q, t, kept = tracked_poses(run)
    p = run.predictions
    by_row = {(int(s), int(f)): row for row, (s, f) in enumerate(zip(p.sequence_index, p.frame_index))}
    sequences: list[Sequence] = []
    for s_index, sequence in enumerate(footage.split(split)):
        stretch: list[Frame] = []
        for f_index, frame in enumerate(sequence.frames + [None]):
            row = by_row.get((s_index, f_index)) if frame is not None else None
            if row is not None and kept[row]:
                stretch.append(_pseudo_frame(frame, q[row], t[row], p.confidence[row], footage, visible_confidence,
                                             mesh))
                continue
            if stretch:
                name = f"pseudo-{sequence.name}-{stretch[0].index}"
                sequences.append(Sequence(name, [dataclasses.replace(f, sequence=name) for f in stretch],
                                          footage.camera))
                stretch = []
    return sequences


def _pseudo_frame(frame: Frame, q: np.ndarray, t: np.ndarray, confidence: np.ndarray, footage: Dataset,
                  visible_confidence: float, mesh: KnownMesh | None) -> Frame:
    camera = footage.camera
    keypoints = project_points(q, t, footage.keypoints_3d, camera.K, camera.dist)
    if mesh is not None:
        visible = mesh_visibility(q, t, footage.keypoints_3d, mesh.triangles, camera.K, camera.dist,
                                  (camera.width, camera.height), mesh.length_scale)
    else:
        inside = inside_image(keypoints, camera.width, camera.height)
        visible = inside & (np.nan_to_num(confidence) >= visible_confidence)
    return dataclasses.replace(frame, q=np.asarray(q, float), t=np.asarray(t, float), keypoints_2d=keypoints,
                               visibility=visible, bbox=None)


def consistency(run: TrackRun) -> dict[str, float]:
    """How self-consistent a track is, without labels: the share of frames a sure frame supports,
    and the mean angle (deg) between the per-frame PnP poses and the smoothed track there."""
    _, _, kept = tracked_poses(run)
    return {"supported_share": float(kept.mean()) if len(kept) else 0.0,
            "disagreement_deg": disagreement_deg(run, kept), "pseudo_labels": int(kept.sum())}


def disagreement_deg(run: TrackRun, frames: np.ndarray) -> float:
    """Mean angle (deg) between the per-frame PnP poses and the smoothed track over ``frames`` (F,)
    bool (those PnP posed); inf when there is none."""
    q, _, _ = tracked_poses(run)
    poses = run.predictions.poses
    posed = frames & poses.success & np.all(np.isfinite(q), axis=1)
    return float(np.degrees(metrics.rotation_error(poses.q[posed], q[posed])).mean()) if posed.any() else float("inf")


def compare_rounds(after: TrackRun, before: TrackRun) -> dict[str, float]:
    """The guard's like-for-like figures: the disagreement of both rounds over the frames both
    keep (a round that supports more, harder frames is not penalised for their disagreement)."""
    both = tracked_poses(after)[2] & tracked_poses(before)[2]
    return {"common_frames": int(both.sum()), "disagreement_common_deg": disagreement_deg(after, both),
            "disagreement_common_before_deg": disagreement_deg(before, both)}


def agreement_deg(run: TrackRun, previous: TrackRun) -> float:
    """Mean angle (deg) between two rounds' smoothed poses over the frames both keep."""
    q, _, kept = tracked_poses(run)
    q0, _, kept0 = tracked_poses(previous)
    both = kept & kept0
    return float(np.degrees(metrics.rotation_error(q[both], q0[both])).mean()) if both.any() else float("nan")


def pseudo_label_error(run: TrackRun) -> dict[str, float] | None:
    """The pseudo-labels against the footage's own labels, where it has them (never trained on):
    keypoint error (px, visible keypoints) and E_q (deg) of the kept frames; None without labels."""
    p = run.predictions
    q, t, kept = tracked_poses(run)
    labelled = kept & p.labelled
    if not labelled.any():
        return None
    e_q = np.degrees(metrics.rotation_error(q[labelled], p.q_gt[labelled]))
    return {"frames": int(labelled.sum()), "e_q_deg": float(e_q.mean()), "e_q_deg_median": float(np.median(e_q)),
            "e_t_m": float(np.linalg.norm(t[labelled] - p.t_gt[labelled], axis=1).mean())}


def round_is_better(after: dict[str, float], before: dict[str, float], plan: AdaptPlan) -> bool:
    """The guard: a round is kept unless the track got less self-consistent: per-frame poses
    further from the track over the frames both rounds keep (by more than
    ``plan.disagreement_growth``), or fewer supported frames (by more than ``plan.supported_drop``)
    without that disagreement falling by the same factor, or by more than ``plan.supported_drop_max``
    in any case. (Whole sequences gain or lose support together, so the share moves in steps of a
    sequence; a round that loses one while its common frames agree clearly better is kept.)"""
    grown = after.get("disagreement_common_deg", after["disagreement_deg"])
    was = after.get("disagreement_common_before_deg", before["disagreement_deg"])
    if grown > was * plan.disagreement_growth:
        return False
    lost = before["supported_share"] - after["supported_share"]
    if lost > plan.supported_drop_max:
        return False
    return lost <= plan.supported_drop or grown <= was / plan.disagreement_growth


# ----------------------------------------------------------------------------------------------
# The labelled synthetic set's guard


def synthetic_validation(model: torch.nn.Module, cfg: Config, synthetic: Dataset,
                         device: torch.device) -> dict[str, float] | None:
    """The model on the synthetic set's labelled val split as training validates it (annotated
    crops, one view): ``frames``, ``pck10`` (%) and ``e_q_deg`` (mean); None without a val split."""
    from spacepose.inference import annotated_loader
    from spacepose.inference.options import inference_config
    from spacepose.train.validation import validate

    if "val" not in synthetic.splits:
        return None
    cfg = inference_config(cfg)
    synthetic = synthetic.with_mockup_scale(cfg.data.mockup_scale)
    oracle = cfg.model.motion_aware and cfg.model.flow.model == "oracle"
    loader = annotated_loader(cfg, synthetic, "val", device, with_flow=oracle)
    found = validate(model, loader, cfg, synthetic, "val", device)
    return {"frames": found["frames"], "pck10": found["pck10"], "e_q_deg": found.get("e_q_deg", float("nan"))}


def _validated(checkpoint: Path | str, synthetic: Dataset, device: torch.device) -> dict[str, float] | None:
    from spacepose.inference.options import model_for_inference

    model, cfg, _ = model_for_inference(checkpoint, str(device))
    return synthetic_validation(model, cfg, synthetic, device)


def synthetic_holds(after: dict[str, float] | None, start: dict[str, float] | None, plan: AdaptPlan) -> bool:
    """The second guard: a round is kept only if its PCK@10 on the synthetic val split is at most
    ``plan.synthetic_drop`` points below the model's before adaptation (round 0, so small losses
    cannot add up over rounds); it holds trivially without a val split."""
    if after is None or start is None:
        return True
    return after["pck10"] >= start["pck10"] - plan.synthetic_drop


def refusal(what: str, consistent: bool, after: dict[str, float] | None, start: dict[str, float] | None) -> str:
    """Which guard refused ``what`` (a round, the re-estimated statistics), in words."""
    if not consistent:
        return f"{what} made the track less self-consistent"
    assert after is not None and start is not None
    return (f"{what} lost {start['pck10'] - after['pck10']:.2f} points of PCK@10 on the synthetic val split "
            f"({start['pck10']:.2f} -> {after['pck10']:.2f} %)")


# ----------------------------------------------------------------------------------------------
# One round


def training_set(synthetic: Dataset, pseudo: list[Sequence], repeats: int = 1) -> Dataset:
    """The synthetic set's train split joined by the pseudo-labelled sequences (which keep their
    own camera), each ``repeats`` times; its val split, if any, for validation."""
    splits = {"train": list(synthetic.split("train")) + pseudo * repeats}
    if "val" in synthetic.splits:
        splits["val"] = list(synthetic.split("val"))
    return dataclasses.replace(synthetic, splits=splits)


def round_config(cfg: Config, start: Path, plan: AdaptPlan, round_index: int, overrides: list[str]) -> Config:
    """The checkpoint's config fine-tuning from ``start`` for ``plan.steps`` steps (validation at
    the end only), then the user's ``overrides``."""
    train = cfg.train
    rate = train.lr * train.warm_start_lr_ratio * plan.lr_ratio
    base = [f"train.init_from={start}", f"train.steps={plan.steps}", "train.warm_start=0",
            "train.val_every=1000000", f"train.lr={rate}", "train.warmup_steps=20",
            f"train.seed={plan.seed + round_index}", "model.encoder.weights=null", "model.flow.weights=null"]
    return with_overrides(cfg, base + list(overrides))


def run_round(cfg: Config, synthetic: Dataset, pseudo: list[Sequence], run_dir: Path, device: torch.device,
              progress: bool, footage_repeats: int = 1) -> Path:
    """Fine-tune into ``run_dir`` (resumed when a previous attempt left a last.pt); its best.pt."""
    from spacepose.train import train

    dataset = training_set(synthetic, pseudo, footage_repeats)
    resume = (run_dir / "last.pt").exists() and not (run_dir / "best.pt").exists()
    if not (run_dir / "best.pt").exists():
        train(cfg, dataset, run_dir, resume=resume, device=str(device), progress=progress, train_split="train",
              val_split="val" if "val" in dataset.splits else None)
    best = run_dir / "best.pt"
    return best if best.exists() else run_dir / "last.pt"


# ----------------------------------------------------------------------------------------------
# The loop


def _as_trained(footage: Dataset, cfg: Config, checkpoint: Path | str) -> Dataset:
    """The footage with points.json read as the model was trained; DataError when its keypoint
    count is not the model's."""
    from spacepose.inference import check_keypoint_count

    check_keypoint_count(footage, cfg, checkpoint)
    return footage.with_mockup_scale(cfg.data.mockup_scale)


def _load_record(out: Path) -> dict[str, Any]:
    path = out / ADAPT_RECORD
    if not path.exists():
        return {"rounds": []}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc}); remove it to start the adaptation again") from None


def _track(checkpoint: Path | str, footage: Dataset, split: str, device: torch.device,
           overrides: list[str], max_view_spread_deg: float | None = None) -> TrackRun:
    from spacepose.inference.options import model_for_inference

    if max_view_spread_deg is not None:
        overrides = [*overrides, "eval.view_spread=true"]
    model, cfg, _ = model_for_inference(checkpoint, str(device), overrides)
    run = track_split(model, cfg, footage, split, device, smooth=True, progress=False)
    return trusted_views(run, max_view_spread_deg)


def trusted_views(run: TrackRun, max_view_spread_deg: float | None) -> TrackRun:
    """``run`` with its track's ``supported`` frames narrowed to those whose test-time views agree
    within ``max_view_spread_deg`` (``Predictions.view_spread_deg``); as it is for None. A look-alike
    half-turn is rarely read by every view, and a wrong pseudo-label is what self-training must not
    learn (benchmarks/results/adapt.md, "... the views' agreement")."""
    if max_view_spread_deg is None:
        return run
    spread = run.predictions.view_spread_deg
    if spread is None:
        raise ValueError("trusted_views needs the views' spread: track with eval.view_spread=true")
    agree = spread <= max_view_spread_deg
    narrowed = {name: dataclasses.replace(track, supported=track.supported & agree)
                for name, track in (("online", run.online), ("smoothed", run.smoothed)) if track is not None}
    return dataclasses.replace(run, **narrowed)


def _resolved_overrides(checkpoint: Path | str, overrides: list[str],
                        device: torch.device) -> tuple[Config, list[str], list[str]]:
    """(the checkpoint's config with the tracking overrides, the tracking's overrides, the rounds'
    overrides). eval.*, infer.* and track.* overrides also steer the tracking (e.g.
    track.sure_confidence); every override goes into the rounds' configs, so their checkpoints
    track the same way. Every round is tracked at the starting model's sure threshold
    (track.confidence_scale resolved once, here), so that the rounds' supported shares compare."""
    from spacepose.inference.options import model_for_inference

    tracking = [text for text in overrides if text.startswith(INFERENCE_SECTIONS)]
    _, cfg, _ = model_for_inference(checkpoint, str(device), tracking)
    fixed = ["track.confidence_scale=absolute", f"track.sure_confidence={cfg.track.sure_confidence}"]
    return cfg, tracking + fixed, list(overrides) + fixed


def adapt(checkpoint: Path | str, footage: Dataset, split: str, synthetic: Dataset, out: Path,
          plan: AdaptPlan = AdaptPlan(), device: torch.device | str = "cpu", overrides: list[str] | None = None,
          progress: bool = True) -> dict[str, Any]:
    """Self-train ``checkpoint`` on the footage's ``split`` (module docstring); returns the record."""
    device = torch.device(device)
    check_inputs(checkpoint, footage, split, synthetic)
    cfg, tracking, overrides = _resolved_overrides(checkpoint, overrides or [], device)
    footage = _as_trained(footage, cfg, checkpoint)
    mesh, visibility = known_mesh(synthetic, footage.keypoints_3d)
    out.mkdir(parents=True, exist_ok=True)
    record = _load_record(out)
    record["visibility"] = visibility if mesh is not None else f"network confidence ({visibility})"
    kept = Path(record.get("kept", str(checkpoint)))
    start = time.monotonic()
    current = _track(kept, footage, split, device, tracking, plan.max_view_spread_deg)
    if not record["rounds"]:
        record["rounds"].append({"round": 0, "checkpoint": str(checkpoint), **consistency(current),
                                 "pseudo_label_error": pseudo_label_error(current)})
    if "synthetic_val" not in record["rounds"][0]:  # also a record written before this guard existed
        record["rounds"][0]["synthetic_val"] = _validated(checkpoint, synthetic, device)
    start_val = record["rounds"][0]["synthetic_val"]
    while len(record["rounds"]) <= plan.rounds and not record.get("stopped"):
        k = len(record["rounds"])
        pseudo = pseudo_sequences(current, footage, split, plan.visible_confidence, mesh)
        if not pseudo:
            record["stopped"] = (f"round {k}: no frame of the track is supported by a sure frame; nothing to learn "
                                 f"from ({_confidence_note(current, cfg)})")
            break
        t0 = time.monotonic()
        candidate = run_round(round_config(cfg, kept, plan, k, overrides), synthetic, pseudo, out / f"round-{k}",
                              device, progress, plan.footage_repeats)
        after = _track(candidate, footage, split, device, tracking, plan.max_view_spread_deg)
        entry = {"round": k, "checkpoint": str(candidate), "steps": plan.steps,
                 "trained_on_pseudo_labels": sum(len(s) for s in pseudo), "footage_repeats": plan.footage_repeats, **consistency(after),
                 **compare_rounds(after, current),
                 "agreement_with_previous_deg": agreement_deg(after, current),
                 "pseudo_label_error": pseudo_label_error(after),
                 "synthetic_val": _validated(candidate, synthetic, device), "minutes": (time.monotonic() - t0) / 60}
        consistent = round_is_better(entry, record["rounds"][-1], plan)
        entry["kept"] = consistent and synthetic_holds(entry["synthetic_val"], start_val, plan)
        record["rounds"].append(entry)
        if entry["kept"]:
            kept, current = candidate, after
        else:
            record["stopped"] = (f"{refusal(f'round {k}', consistent, entry['synthetic_val'], start_val)}; "
                                 "the previous model is kept")
        record["kept"] = str(kept)
        atomic_write_text(out / ADAPT_RECORD, json.dumps(record, indent=1) + "\n")
    record["kept"] = str(kept)
    record["minutes"] = record.get("minutes", 0.0) + (time.monotonic() - start) / 60
    save_checkpoint(out / "adapted.pt", load_checkpoint(kept))
    atomic_write_text(out / ADAPT_RECORD, json.dumps(record, indent=1) + "\n")
    return record


# ----------------------------------------------------------------------------------------------
# Test-time adaptation: the normalisation statistics re-estimated on the footage


def normalisation_layers(model: torch.nn.Module) -> list[torch.nn.modules.batchnorm._BatchNorm]:
    """The BatchNorm layers whose statistics test-time adaptation re-estimates: every one outside
    the frozen flow model (the encoder's convolutional stem, the decoders)."""
    flow = getattr(model, "flow", None)
    frozen = {id(m) for m in flow.modules()} if isinstance(flow, torch.nn.Module) else set()
    return [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and id(m) not in frozen]


def reestimate_statistics(model: torch.nn.Module, cfg: Config, footage: Dataset, split: str,
                          boxes: np.ndarray, batch_size: int = 16) -> int:
    """Replace the BatchNorm running statistics (``normalisation_layers``) by their averages over
    the footage's crops at ``boxes`` (F, 4) (its frames in split order, as tracking cropped them);
    every other weight is untouched. Returns the frames seen; ConfigError for a model with no such
    layer (the paper's patch-projection ViT: LayerNorm only, nothing to re-estimate)."""
    from spacepose.data.samples import TripletDataset
    from spacepose.inference.options import inference_config

    layers = normalisation_layers(model)
    if not layers:
        raise ConfigError("--mode tta re-estimates BatchNorm statistics, and this model has none outside its flow "
                          "model (a patch-projection ViT normalises with LayerNorm); use --mode self-training")
    samples = TripletDataset(footage, split, inference_config(cfg), train=False)
    model.eval()
    for layer in layers:
        layer.reset_running_stats()
        layer.momentum = None  # a cumulative average over every batch
        layer.train()
    with torch.no_grad():
        for first in range(0, len(samples), batch_size):
            indices = range(first, min(first + batch_size, len(samples)))
            images = torch.stack([samples.sample(i, box=boxes[i])["images"] for i in indices])
            model(images.to(next(model.parameters()).device))
    model.eval()
    return len(samples)


def adapt_statistics(checkpoint: Path | str, footage: Dataset, split: str, out: Path,
                     device: torch.device | str = "cpu", synthetic: Dataset | None = None,
                     plan: AdaptPlan = AdaptPlan(), overrides: list[str] | None = None) -> dict[str, Any]:
    """``--mode tta``: track once, re-estimate the normalisation statistics on the tracked crops,
    track again; ``out/adapted.pt`` and ``out/adapt.json`` as in self-training (one round, under
    both guards; the synthetic one only with ``synthetic``). ``overrides``: eval.*, infer.* and
    track.* ones steer both trackings and go into the adapted checkpoint's config (nothing is
    trained, so any other key is a ConfigError)."""
    from spacepose.config import config_to_dict
    from spacepose.inference.options import model_for_inference

    device = torch.device(device)
    model, cfg, _ = model_for_inference(checkpoint, str(device), overrides or [])
    footage = _as_trained(footage, cfg, checkpoint)
    out.mkdir(parents=True, exist_ok=True)

    def validated() -> dict[str, float] | None:
        return synthetic_validation(model, cfg, synthetic, device) if synthetic is not None else None

    tracking = cfg if plan.max_view_spread_deg is None else with_overrides(cfg, ["eval.view_spread=true"])

    def tracked() -> TrackRun:
        run = track_split(model, tracking, footage, split, device, smooth=True, progress=False)
        return trusted_views(run, plan.max_view_spread_deg)

    before = tracked()
    start_val = validated()
    t0 = time.monotonic()
    frames = reestimate_statistics(model, cfg, footage, split, before.predictions.boxes)
    after = tracked()
    record = {"mode": "tta", "rounds": [
        {"round": 0, "checkpoint": str(checkpoint), **consistency(before), "pseudo_label_error": pseudo_label_error(before),
         "synthetic_val": start_val},
        {"round": 1, "frames_seen": frames, **consistency(after), **compare_rounds(after, before),
         "agreement_with_previous_deg": agreement_deg(after, before),
         "pseudo_label_error": pseudo_label_error(after), "synthetic_val": validated(),
         "minutes": (time.monotonic() - t0) / 60}]}
    entry = record["rounds"][1]
    consistent = round_is_better(entry, record["rounds"][0], plan)
    entry["kept"] = consistent and synthetic_holds(entry["synthetic_val"], start_val, plan)
    if entry["kept"]:
        save_checkpoint(out / "adapted.pt", {"model": model.state_dict(), "config": config_to_dict(cfg)})
    else:
        record["stopped"] = (f"{refusal('the re-estimated statistics', consistent, entry['synthetic_val'], start_val)}; "
                             "the model is kept as it was")
        save_checkpoint(out / "adapted.pt", load_checkpoint(checkpoint))
    record["kept"] = str(out / "adapted.pt")
    atomic_write_text(out / ADAPT_RECORD, json.dumps(record, indent=1) + "\n")
    return record


__all__ = ["AdaptPlan", "KnownMesh", "adapt", "check_inputs", "known_mesh", "reestimate_statistics", "adapt_statistics", "consistency",
           "pseudo_label_error", "pseudo_sequences", "round_is_better", "synthetic_holds", "synthetic_validation",
           "training_set"]
