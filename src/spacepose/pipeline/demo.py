"""``spacepose demo``: the whole system on the embedded synthetic default, on a CPU, defined by work.

The plan (``DemoPlan``) fixes the data (sequences, frames, size, seed), the optimiser steps of
every stage and the seeds, so the same plan gives the same metrics on any machine, up to
floating-point non-determinism (thread counts change the order of sums; ``tests/test_demo.py``
runs a reduced plan with one and two threads and holds the metrics within
``REPRODUCIBILITY_TOLERANCE``). Only the time it takes depends on the machine.

1. generate the demo's dataset with ``spacepose generate``'s generator (train / val / test
   sequences; its seed differs from the zoo's data);
2. measure a few optimiser steps of each stage and print the expected duration on this machine;
3. train, from the same start, the motion-aware model (MA) and the single-frame baseline (N-MA)
   for the same number of optimiser steps each, as the paper trains both for the same epochs. As
   the paper initialises its encoder from ImageNet, both arms take the encoder of spacepose's own
   pretrained single-frame model (``ZOO_START``, ``zoo:cpu-single-frame-exposure``; ImageNet
   weights cannot be downloaded here), their decoders, fusions and deformable fusion fresh
   (``--whole-start``: the start's decoder too, in both MA pair decoders). ``--from-scratch``
   first trains that single-frame model from random weights;
4. evaluate both on the held-out test sequences (every report file of ``spacepose evaluate``),
   write the MA / N-MA comparison (the paper's Table 2 layout) and print a summary with the cost
   of each arm beside its accuracy.

``--minutes M`` is an explicit request to fit M minutes on this machine: the measured costs scale
the steps down (never up) and the demo prints what it cut. Without it the plan runs as it is.

Output folder:
  data/           the generated dataset (reused when it was generated with the same plan)
  single-frame/   with --from-scratch: the single-frame stage
  ma/, n-ma/      training runs (config.yaml, best.pt, last.pt, model.safetensors, log.jsonl, tb/, init_from.json)
  eval-ma/, eval-n-ma/   evaluation reports (report.md, metrics.json, plots, overlays, predictions.csv)
  comparison.md   MA vs N-MA
  summary.json    the headline numbers, the plan, and each stage's steps, minutes and samples/s
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from spacepose.config import Config, ConfigError, load_config

# Metrics of one plan on two machines or thread counts agree within these (points of PCK, deg).
REPRODUCIBILITY_TOLERANCE = {"pck10_pred": 1.0, "pck5_pred": 1.0, "e_q_deg": 1.0}
# The arms' start for the built-in model: an encoder trained on mixed looks, then on exposure
# errors. Against the default-look zoo:cpu-single-frame, on seeds 0 and 1 of the demo's plan (the
# mixed-look encoder alone): in-domain PCK@10 -0.29 and +1.16 points, the polygon renderer +11.5
# and +15.4, another camera +37.7 and +45.8; the exposure errors then: in-domain -0.01 and +0.45,
# the polygons +2.6 and -1.1, the camera +0.2 and +0.3, and seed 1's flipped long track gone
# (benchmarks/results/demo.md, "The demo's start" and "Exposure errors").
ZOO_START = "zoo:cpu-single-frame-exposure"
# The start for a user's mesh (``--model``) at the cpu preset's 64-px crops: on two targets no
# entry has seen, 800 steps from the mixed-look encoder gave in-domain PCK@10 +1.0 and +1.5 points
# over zoo:cpu-single-frame-dr's and the camera look +7.8 and +3.2; the exposure errors' encoder
# then MA's mean E_q -0.2, -0.6 and -0.9 deg on three targets, within 0.3 point of PCK@10
# (benchmarks/results/any_spacecraft.md, "The mixed-look start" and "The exposure errors' start").
MESH_START = "zoo:cpu-single-frame-exposure"
# The start of plans on 80 x 80 crops (``crop_size=80``), built-in model or mesh: the exposure start
# trained 8,000 more steps at that size. Against the 64-px start resampled, on three mesh targets
# MA's mean E_q -0.2, -1.0 and -0.7 deg (two of them within 5 deg); on the built-in model's seeds 0
# and 1 in-domain PCK@10 -0.05 and +0.2 points, PCK@1 +2.0 and +1.6 (benchmarks/results/
# any_spacecraft.md and demo.md, "A start trained on 80 x 80 crops").
CROP_80_START = "zoo:cpu-single-frame-exposure-80"
# The arms' crop side for a mesh (the built-in model's demo keeps the cpu preset's 64, its record),
# from CROP_80_START. The plan (600 steps, 2 turns) on one core of an AVX512 VM, the other core
# busy, 64 -> 80 px: MA's mean E_q 6.34 -> 4.76 deg on a CubeSat (8.08 -> 6.41 on another seed),
# 7.50 -> 4.50 on a box satellite, 9.63 -> 6.90 on a rocket body, 12.73 -> 11.55 on a relay
# satellite (medians 0.6-1.2 deg lower), PCK@10 +0.1 to +2.7 points, for 9.6-10.9 -> 13.6-14.7
# min, generation included (benchmarks/results/any_spacecraft.md, "80 x 80 crops: the mesh plan's
# now").
MESH_CROP_SIZE = 80
# The arms' learning rate over the cpu preset's train.lr (2e-3): half for the built-in model (its
# start knows it already; the demo's record), twice for a mesh, whose decoders and fusions have a
# new object to learn in the same 800 steps: of 0.5, 1, 2 and 4, 2 gave the best N-MA on both
# targets of benchmarks/results/any_spacecraft.md (PCK@10 +3.3 and +3.5 points over 0.5).
LR_RATIO = 0.5
MESH_LR_RATIO = 2.0
# The heatmaps' Gaussian sigma (heatmap px, data.heatmap.sigma) for a mesh's arms; the built-in
# model's demo keeps the cpu preset's 2.0 (its record). On 16x16 maps sigma 2 spreads a keypoint
# over a quarter of the map; of 1, 1.5, 2 and 3, the narrowest gave the best N-MA on the validation
# splits of both targets of benchmarks/results/any_spacecraft.md.
MESH_HEATMAP_SIGMA = 1.0
# Sequences generated for a mesh's plan (the built-in model's keeps 600, its record): twice the
# scenes for the same 800 steps. On the CubeSat and the rocket body of
# benchmarks/results/any_spacecraft.md, MA on splits neither plan trained on: PCK@10 +0.0 / +0.9
# points and mean E_q -0.1 / -1.3 deg (validation), +0.4 / +2.2 and -0.1 / -2.7 (test), for ~0.8
# min more of generation (8.2-8.4 min in all on one core).
MESH_SEQUENCES = 1200
# The arms' optimiser steps (batch 32) and the quarter turns every evaluation of them averages
# (``eval.test_rotations``; the cpu preset's is 4). 800 steps and 4 turns took 20 min on one core
# of a VM 2.5x slower than the one the plan was sized on (8.1 min), over the demo's 15; 600 and 2
# cut a quarter of the training and half the network time of every evaluation and of the tracked
# long sequences, for 0.46 point of MA's PCK@10 in-domain (seed 0; benchmarks/results/demo.md,
# "A plan for a core of half the speed").
STEPS = 600
TEST_ROTATIONS = 2


@dataclass(frozen=True)
class DemoPlan:
    """What the demo generates and how much it trains: work, not minutes."""

    # Short sequences with brisk tumbling at a small image size (the cpu preset sees 64x64 crops).
    sequences: int = 600  # MESH_SEQUENCES for a mesh
    frames: int = 16
    width: int = 256
    height: int = 192
    val_sequences: int = 40  # validated once, at the end of each arm
    test_sequences: int = 80  # 1,280 test frames
    rotation_rate_deg_s: tuple[float, float] = (6.0, 20.0)
    seed: int = 0  # data and training draws
    steps: int = STEPS  # optimiser steps of each arm (MA and N-MA), batch 32
    start: str = ZOO_START  # the arms' initialisation: a zoo entry or a checkpoint path (a mesh's: default_start)
    lr_ratio: float = LR_RATIO  # the arms' rate over the preset's train.lr (MESH_LR_RATIO for a mesh)
    heatmap_sigma: float | None = None  # the arms' data.heatmap.sigma (None: the preset's; MESH_HEATMAP_SIGMA for a mesh)
    # The arms' square crop side in px (data.input_size; None: the preset's 64; MESH_CROP_SIZE for a
    # mesh). A start of another size has its position embedding resampled to the new grid
    # (spacepose.models.encoder), its weights kept.
    crop_size: int | None = None
    # Quarter turns averaged by every evaluation of the arms (1, 2 or 4; saved in their checkpoints).
    test_rotations: int = TEST_ROTATIONS
    scratch_steps: int = 0  # > 0: first train the single-frame start from scratch for this many steps
    # True: the arms take only the start's encoder (as the paper takes ImageNet's encoder), their
    # decoders and fusions fresh; False: the whole start (both MA pair decoders from its decoder).
    # From one zoo checkpoint, 800 steps: MA - N-MA PCK@5 +2.3 encoder-only, +1.2 whole (zoo.md).
    encoder_only: bool = True
    threads: int = 0  # torch threads (0: the preset's, capped by the usable cores)
    # Held-out long sequences (test only, their own seed) on which MA is tracked against per frame
    # (spacepose track); 0 leaves them out. 6 (once 10): 900 tracked frames for ~0.4 min on a slow core.
    long_sequences: int = 6
    long_frames: int = 150
    # The training data's look ("default", "randomized" or "mixed", spacepose generate --appearance) and
    # config overrides every arm trains with (e.g. data.augment.* keys); the test split keeps the
    # data's look.
    appearance: str = "default"
    overrides: tuple[str, ...] = ()
    # Looks of ``spacepose restyle`` in which the test split is drawn again (same scenes and labels)
    # to evaluate both arms on imagery the generator never draws; () leaves them out.
    shifted_looks: tuple[str, ...] = ("polygons", "camera")
    # The target: None, the built-in Proba-2-like model; or a mesh file with its units, up axis and
    # keypoints, as ``spacepose generate --model`` takes them (GeneratorOptions.model and after).
    # Both datasets (training and the long sequences) are of it; the arms still start from ``start``.
    model: str | None = None
    units: Literal["m", "cm", "mm"] = "m"
    up: Literal["y", "z"] | None = None
    keypoints: str = "auto:11"

    def __post_init__(self) -> None:
        if self.sequences < self.val_sequences + self.test_sequences + 1 or min(self.val_sequences, self.test_sequences) < 1:
            raise ConfigError(
                f"the demo needs >= 1 training, validation and test sequence; got --sequences {self.sequences} "
                f"with {self.val_sequences} val and {self.test_sequences} test sequences held out")
        if not 0 < self.lr_ratio <= 10:
            raise ConfigError(f"--lr-ratio {self.lr_ratio} must be in (0, 10]: the arms' rate over the preset's train.lr")
        if self.heatmap_sigma is not None and not 0.5 <= self.heatmap_sigma <= 8:
            raise ConfigError(f"--heatmap-sigma {self.heatmap_sigma} must be in [0.5, 8] heatmap px")
        if self.crop_size is not None and not (32 <= self.crop_size <= 256 and self.crop_size % 8 == 0):
            raise ConfigError(f"--crop-size {self.crop_size} must be a multiple of 8 in [32, 256] px: the cpu preset's 8-px "
                              "patches and stride-4 heatmaps tile it")
        if self.test_rotations not in (1, 2, 4):
            raise ConfigError(f"--test-rotations {self.test_rotations} must be 1, 2 or 4 (evenly spaced quarter turns)")
        if self.steps < 1 or self.scratch_steps < 0:
            raise ConfigError(f"--steps {self.steps} must be >= 1 and --scratch-steps {self.scratch_steps} >= 0")
        if self.model is not None and any(look.startswith("polygons") for look in self.shifted_looks):
            # restyle's polygon looks draw the built-in model's mesh: they would picture another spacecraft.
            raise ConfigError("the polygon looks of spacepose restyle draw the built-in model; with a mesh the demo's "
                              f"shifted_looks can only be ('camera',), got {self.shifted_looks}")

    def target(self) -> dict:
        """The generator options that name the target (empty for the built-in model)."""
        if self.model is None:
            return {}
        return {"model": self.model, "units": self.units, "up": self.up, "keypoints": self.keypoints}

    @property
    def splits(self) -> tuple[float, float, float]:
        """Generator shares (train, val, test): sequence counts, which the generator keeps exactly."""
        held_out = self.val_sequences + self.test_sequences
        return (float(self.sequences - held_out), float(self.val_sequences), float(self.test_sequences))


@dataclass(frozen=True)
class Stage:
    """One training run of the demo: its folder, label, steps and start."""

    label: str
    folder: str
    steps: int
    motion_aware: bool
    init_from: str | None  # None: from scratch


def default_start(mesh: bool, crop_size: int | None) -> str:
    """The arms' start when the user names none: the zoo entry trained at the plan's crop size
    where there is one (80 px), else ``MESH_START`` for a mesh and ``ZOO_START`` for the built-in
    model (both trained at the cpu preset's 64 px)."""
    if crop_size == 80:
        return CROP_80_START
    return MESH_START if mesh else ZOO_START


def demo_stages(plan: DemoPlan, out: Path) -> list[Stage]:
    """The plan's training runs, in order."""
    start = plan.start
    stages = []
    if plan.scratch_steps > 0:
        stages.append(Stage("single-frame (from scratch)", "single-frame", plan.scratch_steps, False, None))
        start = str(out / "single-frame" / "best.pt")
    stages += [Stage("MA", "ma", plan.steps, True, start), Stage("N-MA", "n-ma", plan.steps, False, start)]
    return stages


def stage_config(plan: DemoPlan, stage: Stage) -> Config:
    """The cpu preset for one stage: fixed steps, the plan's seed, validation at the end only.

    Fine-tuning runs at ``plan.lr_ratio`` x the preset's train.lr with a short warm-up for the
    fresh parts; the from-scratch stage uses the preset's own rate.
    """
    preset = load_config("cpu").train
    overrides = [f"name={stage.folder}", f"model.motion_aware={str(stage.motion_aware).lower()}",
                 f"train.steps={stage.steps}", f"train.seed={plan.seed}", "train.val_every=1000000",
                 "train.warm_start=0"]
    if plan.threads > 0:
        overrides.append(f"train.threads={plan.threads}")
    if stage.init_from is not None:
        start = f"model.encoder.weights={stage.init_from}" if plan.encoder_only else f"train.init_from={stage.init_from}"
        overrides += [start, f"train.lr={preset.lr * plan.lr_ratio}", "train.warmup_steps=20"]
    if plan.heatmap_sigma is not None:
        # Other heatmaps, another confidence scale: the tracker's sure threshold on the model's own.
        overrides += [f"data.heatmap.sigma={plan.heatmap_sigma}", "track.confidence_scale=validation"]
    if plan.crop_size is not None:
        overrides.append(f"data.input_size=[{plan.crop_size},{plan.crop_size}]")
    overrides.append(f"eval.test_rotations={plan.test_rotations}")  # saved with the checkpoint: every evaluation's
    return load_config("cpu", overrides + list(plan.overrides))


def plan_for_dataset(plan: DemoPlan, dataset) -> DemoPlan:
    """The plan with ``num_keypoints=N`` added to its overrides when its mesh has N keypoints: the
    cpu preset is set for the built-in model's 8, and training checks the count."""
    if plan.model is None:
        return plan
    return dataclasses.replace(plan, overrides=(*plan.overrides, f"num_keypoints={dataset.num_keypoints}"))


def _elapsed_minutes(start: float) -> float:
    return (time.monotonic() - start) / 60


def generate_demo_data(out: Path, plan: DemoPlan, progress: bool) -> Path:
    """The demo's dataset at ``out / "data"``; a complete earlier one of the same plan is reused."""
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    data = out / "data"
    options = GeneratorOptions(
        sequences=plan.sequences, frames=plan.frames, width=plan.width, height=plan.height, seed=plan.seed,
        splits=plan.splits, background="mixed", lighting="mixed", overwrite=True,
        rotation_rate_deg_s=plan.rotation_rate_deg_s, appearance=plan.appearance, **plan.target(),
    )
    if _same_generator_options(data / "dataset.json", options):
        return data
    return generate_dataset(data, options, progress=progress)


def generate_long_data(out: Path, plan: DemoPlan, progress: bool) -> Path:
    """The demo's held-out long sequences at ``out / "data-long"`` (a test split only; seed plan.seed
    + 500, so no training sequence repeats), same camera, scenes and tumbling as the demo's data."""
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    data = out / "data-long"
    options = GeneratorOptions(
        sequences=plan.long_sequences, frames=plan.long_frames, width=plan.width, height=plan.height,
        seed=plan.seed + 500, splits=(0.0, 0.0, 100.0), background="mixed", lighting="mixed", overwrite=True,
        rotation_rate_deg_s=plan.rotation_rate_deg_s, **plan.target(),
    )
    if _same_generator_options(data / "dataset.json", options):
        return data
    return generate_dataset(data, options, progress=progress)


def track_long_sequences(out: Path, plan: DemoPlan, progress: bool) -> dict | None:
    """MA tracked over the long sequences (crops from the track, online and smoothed) against its
    per-frame poses on annotated crops; writes ``out / "track-ma"`` and returns its comparison."""
    from spacepose.data import load_dataset
    from spacepose.pipeline.track import track_dataset

    if plan.long_sequences < 1:
        return None
    dataset = load_dataset(generate_long_data(out, plan, progress))
    print(f"[demo] tracking MA over {plan.long_sequences} held-out sequences x {plan.long_frames} frames", flush=True)
    result = track_dataset(out / "ma" / "best.pt", dataset, "test", out / "track-ma", smooth=True, device="cpu",
                           setup="MA", progress=progress)
    return result["comparison"]


def shifted_data(out: Path, plan: DemoPlan, look: str, progress: bool) -> Path:
    """The demo's test split redrawn in ``look`` at ``out / "data-LOOK"`` (made once per dataset)."""
    from spacepose.synthetic.restyle import restyle_dataset

    data, target = out / "data", out / f"data-{look}"
    if (target / "dataset.json").exists():
        recorded = json.loads((target / "dataset.json").read_text()).get("generator", {}).get("options")
        if recorded == json.loads((data / "dataset.json").read_text())["generator"]["options"]:
            return target
    if target.exists():
        shutil.rmtree(target)
    return restyle_dataset(data, target, look, seed=plan.seed, splits=["test"], workers=1, progress=progress)


def evaluate_shifted(out: Path, plan: DemoPlan, progress: bool) -> dict[str, dict[str, dict]]:
    """MA and N-MA on the test split in each of ``plan.shifted_looks``: {look: {label: metrics.json}}."""
    import torch

    from spacepose.data import load_dataset
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model

    results: dict[str, dict[str, dict]] = {}
    for look in plan.shifted_looks:
        dataset = load_dataset(shifted_data(out, plan, look, progress))
        results[look] = {}
        for label, folder in (("MA", "ma"), ("N-MA", "n-ma")):
            model, cfg = load_model(out / folder / "best.pt")
            results[look][label] = evaluate_model(
                model, cfg, dataset, "test", out / f"eval-{folder}-{look}", device=torch.device("cpu"), overlays=4,
                info={"checkpoint": str(out / folder / "best.pt"), "setup": f"{label} ({look})"}, progress=progress)
    return results


def _same_generator_options(path: Path, options) -> bool:
    """Whether ``path`` (a dataset.json) records a complete dataset generated with ``options``."""
    if not path.exists():
        return False
    try:
        recorded = json.loads(path.read_text())["generator"]["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    expected = json.loads(json.dumps(dataclasses.asdict(options)))
    keys = ("sequences", "frames", "width", "height", "seed", "splits", "rotation_rate_deg_s", "model")
    same_look = recorded.get("appearance", "default") == expected["appearance"]  # a default record omits it
    if expected["model"] is not None:  # a built-in model's record omits the mesh keys
        keys += ("units", "up", "keypoints")
        same_look = same_look and _same_mesh_file(path, options.model)
    return same_look and all(recorded.get(key) == expected[key] for key in keys)


def _same_mesh_file(path: Path, mesh: str) -> bool:
    """Whether the dataset.json at ``path`` was made from the mesh file as it is now (its checksum)."""
    from spacepose.atomic import file_sha256

    recorded = json.loads(path.read_text()).get("generator", {}).get("mesh", {}).get("sha256")
    return Path(mesh).is_file() and recorded == file_sha256(Path(mesh))


# ----------------------------------------------------------------------------------------------
# Expected duration


# Per optimiser step, the training loop spends ~15 % beyond the network's forward and backward
# (augmenting the batch from the sample cache, the loss terms, logging): measured data_wait_share.
LOOP_OVERHEAD = 1.15


@dataclass(frozen=True)
class StageCost:
    """Measured seconds of one optimiser step of a stage and of decoding one of its samples."""

    stage: Stage
    step_s: float
    sample_s: float

    @property
    def minutes(self) -> float:
        """Expected minutes of the stage's optimiser steps."""
        return self.stage.steps * self.step_s * LOOP_OVERHEAD / 60


def measure_step_seconds(cfg: Config, dataset, steps: int = 3) -> tuple[float, float]:
    """(seconds per optimiser step, seconds to decode one training sample) of ``cfg``'s model on real
    training batches: the median of ``steps`` steps after one warm-up."""
    import torch

    from spacepose.data.samples import TripletDataset
    from spacepose.models import build_model, heatmap_loss
    from spacepose.resources import capped_threads

    torch.set_num_threads(capped_threads(cfg.train.threads))
    samples = TripletDataset(dataset, "train", cfg, train=True)
    loader = torch.utils.data.DataLoader(samples, batch_size=cfg.train.batch_size, shuffle=False, num_workers=0)
    t0 = time.perf_counter()
    batch = next(iter(loader))
    sample_s = (time.perf_counter() - t0) / cfg.train.batch_size
    model = build_model(cfg, load_weights=False).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-6)
    seconds = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss, _ = heatmap_loss(model(batch["images"]), batch["heatmaps"], batch["weights"], cfg.loss,
                               cfg.data.neighbour_offsets)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        seconds.append(time.perf_counter() - t0)
    return sorted(seconds[1:])[len(seconds[1:]) // 2], sample_s


def expected_costs(plan: DemoPlan, stages: list[Stage], dataset) -> list[StageCost]:
    """Each stage's measured step time (stages of the same model share one measurement)."""
    measured: dict[bool, tuple[float, float]] = {}
    costs = []
    for stage in stages:
        if stage.motion_aware not in measured:
            measured[stage.motion_aware] = measure_step_seconds(stage_config(plan, stage), dataset)
        costs.append(StageCost(stage, *measured[stage.motion_aware]))
    return costs


def fit_to_minutes(plan: DemoPlan, costs: list[StageCost], minutes: float, elapsed: float,
                   reserve: float) -> tuple[DemoPlan, str]:
    """The plan with its steps scaled down (never up) so that training fits ``minutes`` in all,
    after ``elapsed`` minutes spent and ``reserve`` kept for caches and evaluations; and a line
    saying what was cut ("" when nothing was)."""
    training = sum(c.minutes for c in costs)
    available = minutes - elapsed - reserve
    if available <= 0.2:
        raise ConfigError(f"--minutes {minutes}: {elapsed:.1f} min already spent and ~{reserve:.1f} min needed for "
                          "caches and evaluation leave no time to train; give more minutes or leave --minutes out")
    if training <= available:
        return plan, ""
    share = available / training
    scaled = dataclasses.replace(plan, steps=max(1, int(plan.steps * share + 1e-9)),
                                 scratch_steps=int(plan.scratch_steps * share + 1e-9))
    cut = f"--minutes {minutes:g}: steps per arm {plan.steps} -> {scaled.steps}"
    if plan.scratch_steps:
        cut += f", single-frame stage {plan.scratch_steps} -> {scaled.scratch_steps}"
    return scaled, cut + f" (the full plan needs ~{training:.1f} min of training here)"


def reserve_minutes(plan: DemoPlan, costs: list[StageCost]) -> float:
    """Expected minutes outside the optimiser steps: each stage's sample cache (every training and
    validation frame decoded once; a measured sample decodes 3 frames for MA, 1 for N-MA) and the
    two evaluations (each test sample decoded, then the network's forward pass, ~1/3 of a training
    step's per-sample cost, on each of ``plan.test_rotations`` turned views)."""
    train_frames = (plan.sequences - plan.val_sequences - plan.test_sequences) * plan.frames
    held_out = (plan.val_sequences + plan.test_sequences) * plan.frames
    test_frames = plan.test_sequences * plan.frames
    views = plan.test_rotations
    total = 0.0
    for cost in costs:
        total += (train_frames + held_out) * cost.sample_s / (3 if cost.stage.motion_aware else 1)
        if cost.stage.folder in ("ma", "n-ma"):  # the test split in the data's look and in each shifted look
            total += (1 + len(plan.shifted_looks)) * test_frames * (cost.sample_s + views * cost.step_s / 32 / 3)
        if cost.stage.folder == "ma":  # tracking the long sequences: ~1.5 passes a frame, in small batches
            total += plan.long_sequences * plan.long_frames * 1.5 * (cost.sample_s + views * cost.step_s / 8 / 3)
    return total / 60


# ----------------------------------------------------------------------------------------------
# The run


def train_stages(plan: DemoPlan, stages: list[Stage], dataset, out: Path, progress: bool) -> dict[str, dict]:
    """Train each stage in order; returns {folder: {label, steps, minutes, samples_per_s}}: minutes
    and samples/s of the whole ``train`` call (sample cache and final validation included), the
    cost a user waits for; the optimiser-step rate alone is in each run's log.jsonl."""
    from spacepose.train import train

    record: dict[str, dict] = {}
    for number, stage in enumerate(stages, start=1):
        start = f"from {stage.init_from}" if stage.init_from else "from random weights"
        print(f"[demo] training {stage.label} ({number}/{len(stages)}): {stage.steps} steps {start}", flush=True)
        cfg = stage_config(plan, stage)
        t0 = time.monotonic()
        result = train(cfg, dataset, out / stage.folder, progress=progress)
        minutes = _elapsed_minutes(t0)
        samples = result.steps * cfg.train.batch_size
        record[stage.folder] = {"label": stage.label, "steps": result.steps, "minutes": minutes,
                                "samples_per_s": samples / max(1e-9, minutes * 60)}
    return record


def evaluate_arms(out: Path, dataset, progress: bool) -> dict[str, dict]:
    """Evaluate MA and N-MA on the test split (their best.pt); returns {label: metrics.json content}."""
    import torch

    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model

    results = {}
    for label, folder in (("MA", "ma"), ("N-MA", "n-ma")):
        model, cfg = load_model(out / folder / "best.pt")
        results[label] = evaluate_model(
            model, cfg, dataset, "test", out / f"eval-{folder}", device=torch.device("cpu"),
            info={"checkpoint": str(out / folder / "best.pt"), "setup": label}, progress=progress,
        )
    return results


SUMMARY_KEYS = ("pck10_pred", "pck5_pred", "pck1_pred", "pck10_gt", "e_t", "e_t_median", "e_q_deg",
                "e_q_deg_median", "e_pose", "failure_rate")


def run_demo(out: Path, plan: DemoPlan = DemoPlan(), progress: bool = True, minutes: float | None = None) -> dict:
    """Run the demo into ``out``; returns the summary written to ``out / "summary.json"``."""
    from spacepose.data import load_dataset

    started = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    train_frames = (plan.sequences - plan.val_sequences - plan.test_sequences) * plan.frames
    print(f"[demo] generating {plan.sequences} sequences x {plan.frames} frames at {plan.width}x{plan.height} "
          f"(seed {plan.seed}; {train_frames} training frames)", flush=True)
    dataset = load_dataset(generate_demo_data(out, plan, progress))
    timings = {"generate_min": _elapsed_minutes(started)}
    plan = plan_for_dataset(plan, dataset)

    stages = demo_stages(plan, out)
    costs = expected_costs(plan, stages, dataset)
    reserve = reserve_minutes(plan, costs)
    if minutes is not None:
        plan, cut = fit_to_minutes(plan, costs, minutes, _elapsed_minutes(started), reserve)
        if cut:
            print(f"[demo] {cut}", flush=True)
            stages = demo_stages(plan, out)
            costs = [StageCost(stage, cost.step_s, cost.sample_s) for stage, cost in zip(stages, costs)]
    _print_expected(costs, reserve)
    _clear_products(out, stages)

    record = train_stages(plan, stages, dataset, out, progress)
    print("[demo] evaluating MA and N-MA on the held-out test sequences", flush=True)
    t0 = time.monotonic()
    results = evaluate_arms(out, dataset, progress)
    timings["evaluate_min"] = _elapsed_minutes(t0)
    t0 = time.monotonic()
    if plan.shifted_looks:
        print(f"[demo] evaluating MA and N-MA on the test sequences redrawn in other looks: "
              f"{', '.join(plan.shifted_looks)}", flush=True)
    shifted = evaluate_shifted(out, plan, progress)
    timings["shifted_min"] = _elapsed_minutes(t0)
    t0 = time.monotonic()
    tracking = track_long_sequences(out, plan, progress)
    timings["track_min"] = _elapsed_minutes(t0)
    timings["total_min"] = _elapsed_minutes(started)
    return _write_summary(out, plan, results, record, timings, costs, tracking, shifted)


def _print_expected(costs: list[StageCost], reserve: float) -> None:
    parts = [f"{c.stage.label} {c.stage.steps} steps x {c.step_s * LOOP_OVERHEAD:.2f} s = {c.minutes:.1f} min"
             for c in costs]
    total = sum(c.minutes for c in costs) + reserve
    print(f"[demo] expected on this machine: {'; '.join(parts)}; caches and evaluation ~{reserve:.1f} min; "
          f"~{total:.0f} min in all. The plan runs whatever this says.", flush=True)


def _clear_products(out: Path, stages: list[Stage]) -> None:
    """Remove an earlier demo's run and report folders: its logs (log.jsonl appends) and checkpoints
    would mix with this run's."""
    shifted = [f"eval-{arm}-{p.name[len('data-'):]}" for p in out.glob("data-*") for arm in ("ma", "n-ma")]
    for folder in [s.folder for s in stages] + ["single-frame", "eval-ma", "eval-n-ma", "track-ma"] + shifted:
        if (out / folder).exists():
            shutil.rmtree(out / folder)


def tracking_table(tracking: dict) -> str:
    """The "MA + tracking" rows: per-frame and tracked poses on the long sequences."""
    from spacepose.reports.tables import markdown_table

    keys = ("e_t", "e_q_deg", "e_q_deg_median", "e_pose", "far_pct", "jitter_deg")
    headers = ["MA on the long sequences", "E_t (m)", "E_q mean (deg)", "E_q median (deg)", "E_P", "> 90 deg (%)",
               "jitter (deg)"]
    labels = {"per-frame": "MA, per frame (crops from the track)", "tracked (online)": "MA + tracking (online)",
              "tracked (smoothed)": "MA + tracking (smoothed)"}
    rows = [[labels.get(name, name)] + [m[k] for k in keys] for name, m in tracking.items()]
    return markdown_table(headers, rows, digits=[0, 4, 2, 2, 4, 2, 3])


def _write_summary(out: Path, plan: DemoPlan, results: dict, record: dict, timings: dict, costs,
                   tracking: dict | None = None, shifted: dict | None = None) -> dict:
    """comparison.md and summary.json; prints the table and each arm's cost."""
    from spacepose.atomic import atomic_write_text
    from spacepose.reports.comparison import collect, comparison_table

    table = comparison_table(collect([out / "eval-ma", out / "eval-n-ma"], names=["MA", "N-MA"]))
    if shifted:
        folders = [out / f"eval-{arm}-{look}" for look in shifted for arm in ("ma", "n-ma")]
        names = [f"{label} ({look})" for look in shifted for label in ("MA", "N-MA")]
        table += ("\n\nThe same test scenes redrawn in looks the training data never shows (`spacepose restyle`):"
                  "\n\n" + comparison_table(collect(folders, names=names)))
    if tracking:
        table += ("\n\nOn the held-out long sequences (crops from the track, no labels; "
                  f"`{out / 'track-ma' / 'report.md'}`):\n\n" + tracking_table(tracking))
    cost_lines = [f"- {r['label']}: {r['steps']} optimiser steps, {r['minutes']:.1f} min, {r['samples_per_s']:.0f} samples/s"
                  for r in record.values()]
    atomic_write_text(out / "comparison.md", "# MA vs N-MA on the synthetic test sequences\n\n" + table
                      + "\n\nTraining cost (this machine):\n\n" + "\n".join(cost_lines) + "\n")
    summary = {
        "out": str(out),
        "plan": json.loads(json.dumps(dataclasses.asdict(plan))),
        "test_frames": int(results["MA"]["metrics"]["frames"]),
        "results": {label: {k: m["metrics"].get(k) for k in SUMMARY_KEYS} for label, m in results.items()},
        "stages": record,
        "tracking": tracking,
        "shifted": {look: {label: {k: m["metrics"].get(k) for k in SUMMARY_KEYS} for label, m in arms.items()}
                    for look, arms in (shifted or {}).items()},
        "expected_step_s": {c.stage.folder: c.step_s for c in costs},
        "timings": timings,
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    print()
    print(table)
    print()
    print("\n".join(cost_lines))
    print(f"[demo] done in {timings['total_min']:.1f} min; reports: {out / 'eval-ma' / 'report.md'}, "
          f"{out / 'eval-n-ma' / 'report.md'}, {out / 'comparison.md'}")
    return summary


