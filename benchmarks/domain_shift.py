"""Domain shift: the demo's test scenes in looks no training set uses, models trained with and without
domain randomisation and photometric augmentation, MA against N-MA at equal steps.

For each seed (the demo plan's seed: its data, its test split, its training draws):

1. the demo's data in the default look and, same seed, in the randomized look (``spacepose generate
   --appearance randomized``: the same trajectories, so the same test poses and labels);
2. the default test split redrawn by ``spacepose restyle`` in three looks that no training set
   uses: ``polygons`` (an independent OpenCV renderer, soft light), ``polygons-hard`` (one hard light
   in a dark room) and ``camera`` (the generator's own images through another camera);
3. every arm of ``ARMS`` trains MA and N-MA for the demo's steps (``spacepose demo``'s stages, same
   start, same seed), and each model is evaluated on every test set (``spacepose evaluate``, the
   cpu preset's four test-time turns, annotated boxes).

Everything is defined by steps and seeds. Resumable: a finished training run (``best.pt``) or
evaluation (``metrics.json``) is kept. ``--table`` prints the record's tables from what is there.
``--camera-effects`` evaluates trained arms on the default test split through the camera look with
one of its effects at a time (``spacepose restyle --effects``), to see which costs what.
``--starts zoo:NAME`` evaluates a single-frame start as it is, untrained on the seed's scenes (arm
``start=NAME``, its model in the N-MA rows): what an arm's 800 steps add to it.

    python benchmarks/domain_shift.py --out runs/shift --seeds 0 1 --arms baseline dr+aug+zoo-dr
    python benchmarks/domain_shift.py --out runs/shift --seeds 0 --arms aug dr dr+aug
    python benchmarks/domain_shift.py --out runs/shift --table
    python benchmarks/domain_shift.py --out runs/shift --seeds 0 --arms mix+aug+zoo-dr --camera-effects
    python benchmarks/domain_shift.py --out runs/shift --seeds 0 1 --arms --starts zoo:cpu-single-frame-mixed
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from spacepose.pipeline.demo import (
    DemoPlan,
    demo_stages,
    generate_demo_data,
    train_stages,
)
from spacepose.synthetic.appearance import AppearanceRanges
from spacepose.weights.zoo import (
    COLOUR_AUGMENTATION,
    CPU_SINGLE_FRAME_DR,
    CPU_SINGLE_FRAME_EXPOSURE,
    EXPOSURE_AUGMENTATION,
    STRONG_AUGMENTATION,
    ZooEntry,
)

LOOKS = ("polygons", "polygons-hard", "camera")
TEST_SETS = ("in-domain", "randomized") + LOOKS

# The photometric augmentation of the cpu preset before domain randomisation existed, stated
# explicitly so that an arm means the same whatever the preset says today.
AUGMENT_BEFORE = (
    "data.augment.brightness=0.2", "data.augment.contrast=0.2", "data.augment.gamma=0.2",
    "data.augment.noise_std=0.02", "data.augment.blur_prob=0.2", "data.augment.blur_sigma=1.0",
    "data.augment.color_cast=0.0", "data.augment.erase_prob=0.0", "data.augment.flare_prob=0.0",
    "data.augment.vignetting=0.0", "data.augment.style_prob=0.0", "data.augment.frame_jitter=0.0",
    "data.augment.jpeg_prob=0.0", "data.augment.grayscale_prob=0.0", "data.augment.chroma_blur_prob=0.0",
)
# The stronger recipe (SPNv2 / SPEC2021 style), the zoo's: wider tone and noise, colour cast, random
# erasing, sun flares, vignetting and style randomisation, one draw per window.
COLOUR_OFF = ("data.augment.grayscale_prob=0.0", "data.augment.chroma_blur_prob=0.0")
AUGMENT_STRONG = STRONG_AUGMENTATION + ("data.augment.frame_jitter=0.0", "data.augment.jpeg_prob=0.0") + COLOUR_OFF
# The strong recipe and, for half the windows, a JPEG round trip at quality 30-95 (the camera look's
# JPEG at 40-80 alone had cost the mixed arm 11-12 points of PCK@10).
AUGMENT_STRONG_JPEG = STRONG_AUGMENTATION + ("data.augment.frame_jitter=0.0", "data.augment.jpeg_prob=0.5",
                                             "data.augment.jpeg_quality_min=30") + COLOUR_OFF
# The strong recipe with every window in luma alone: a model for a monochrome camera.
AUGMENT_STRONG_MONO = STRONG_AUGMENTATION + (
    "data.augment.frame_jitter=0.0", "data.augment.jpeg_prob=0.0", "data.augment.grayscale_prob=1.0",
    "data.augment.chroma_blur_prob=0.0")
# The strong recipe and the colour ops: a quarter of the windows in luma alone, half with their
# chroma blurred (sigma up to 3 crop px). The models had leant on colour edges: JPEG's chroma alone
# (its luma kept) cost zoo:cpu-single-frame 12.9 points of PCK@10, its luma alone 0.2, grayscale 75.
AUGMENT_STRONG_COLOUR = STRONG_AUGMENTATION + ("data.augment.frame_jitter=0.0", "data.augment.jpeg_prob=0.0") + (
    COLOUR_AUGMENTATION)


# A start no zoo entry ships, built by the benchmark (``pipeline.zoo.reproduce`` into
# OUT/starts/NAME: generate, train, evaluate, package): zoo:cpu-single-frame-dr fine-tuned for 3,000
# more steps on its own recipe's data (seed 2000, randomised looks) with the colour ops added.
DR_COLOUR_START = dataclasses.replace(
    CPU_SINGLE_FRAME_DR,
    name="cpu-single-frame-dr-colour", filename="cpu-single-frame-dr-colour.safetensors", sha256="", held_out={},
    summary="cpu-single-frame-dr fine-tuned with the colour ops (built by benchmarks/domain_shift.py)",
    recipe=dataclasses.replace(
        CPU_SINGLE_FRAME_DR.recipe,
        overrides=("model.motion_aware=false", "train.init_from=zoo:cpu-single-frame-dr", "train.steps=3000",
                   "train.lr=1.0e-3", "train.warmup_steps=100", "train.warm_start=0", "train.seed=4000",
                   "train.val_every=1") + STRONG_AUGMENTATION + COLOUR_AUGMENTATION,
        steps=3000,  # 46,400 training frames / batch 32 = 1,450 steps an epoch: ~2.1 epochs
    ),
)


# A start no zoo entry ships: zoo:cpu-single-frame-exposure trained 6,000 more steps on its own
# recipe's data, augmentation, colour ops and exposure errors at half its rate (2.5e-4), the end of
# the schedule; the control of the random-convolution start (domain_shift.md, "Random convolutions").
EXPOSURE_LONG_START = dataclasses.replace(
    CPU_SINGLE_FRAME_EXPOSURE,
    name="cpu-single-frame-exposure-long", filename="cpu-single-frame-exposure-long.safetensors", sha256="",
    held_out={}, summary="cpu-single-frame-exposure trained 6,000 more steps at half its rate (built by "
                         "benchmarks/domain_shift.py)",
    recipe=dataclasses.replace(
        CPU_SINGLE_FRAME_EXPOSURE.recipe,
        overrides=("model.motion_aware=false", "train.init_from=zoo:cpu-single-frame-exposure", "train.steps=6000",
                   "train.lr=2.5e-4", "train.warmup_steps=100", "train.warm_start=0", "train.seed=8000",
                   "train.val_every=2", "train.threads=1")
        + STRONG_AUGMENTATION + COLOUR_AUGMENTATION + EXPOSURE_AUGMENTATION,
        steps=6000,  # ~4.1 epochs of 1,450 steps
    ),
)


# A start no zoo entry ships: EXPOSURE_LONG_START's recipe on its data drawn with the surfaces
# randomised as well (synthetic.appearance.Surface: of the randomised sequences, half flat-shaded and
# 70 % with a noise texture over the albedo; the same seed, so every other draw and label is the
# same), the control's data but for the surfaces.
SURFACE_RANGES = AppearanceRanges(flat_shading_probability=0.5, texture_probability=0.7)
SURFACES_START = dataclasses.replace(
    EXPOSURE_LONG_START,
    name="cpu-single-frame-exposure-surfaces", filename="cpu-single-frame-exposure-surfaces.safetensors",
    summary="EXPOSURE_LONG_START's recipe on data with flat shading and textures (built by "
            "benchmarks/domain_shift.py)",
    recipe=dataclasses.replace(EXPOSURE_LONG_START.recipe,
                               generate={**EXPOSURE_LONG_START.recipe.generate, "appearance_ranges": SURFACE_RANGES}),
)


# Motion-aware targets that encode the motion on 64 x 64 crops, where a keypoint moves about a
# heatmap px in g frames, below the preset's threshold (1 heatmap px) that draws its neighbour maps
# circular: here elliptical from a quarter px, twice as long at 1 px.
MOTION_LAW = ("data.heatmap.motion_threshold=0.25", "data.heatmap.elongation=1.0")


@dataclass(frozen=True)
class Arm:
    """One training recipe: the training data's look, the augmentation, the encoder's start (a zoo
    entry or checkpoint path, or ``built_start``: a recipe the benchmark builds first)."""

    appearance: str
    augment: tuple[str, ...]
    start: str = ""
    heatmap_sigma: float | None = None  # the arms' data.heatmap.sigma (None: the cpu preset's 2)
    crop_size: int | None = None  # the arms' crop side in px (DemoPlan.crop_size; None: the cpu preset's 64)
    built_start: ZooEntry | None = None
    encoder_only: bool = True  # False: the whole start, its decoder too (DemoPlan.encoder_only)
    steps: int | None = None  # each model's optimiser steps (None: ARM_STEPS)


ARMS = {
    "baseline": Arm("default", AUGMENT_BEFORE, "zoo:cpu-single-frame"),
    "aug": Arm("default", AUGMENT_STRONG, "zoo:cpu-single-frame"),
    "dr": Arm("randomized", AUGMENT_BEFORE, "zoo:cpu-single-frame"),
    "dr+aug": Arm("randomized", AUGMENT_STRONG, "zoo:cpu-single-frame"),
    "dr+aug+zoo-dr": Arm("randomized", AUGMENT_STRONG, "zoo:cpu-single-frame-dr"),
    # Half the training sequences in each look (the same scenes, so the same labels).
    "mix+aug+zoo-dr": Arm("mixed", AUGMENT_STRONG, "zoo:cpu-single-frame-dr"),
    "mix+aug+jpeg+zoo-dr": Arm("mixed", AUGMENT_STRONG_JPEG, "zoo:cpu-single-frame-dr"),
    # The mixed arm on the narrower heatmaps a mesh's demo arms use (pipeline.demo.MESH_HEATMAP_SIGMA).
    "mix+aug+zoo-dr+sigma1": Arm("mixed", AUGMENT_STRONG, "zoo:cpu-single-frame-dr", heatmap_sigma=1.0),
    # ...and trained not to lean on colour (AUGMENT_STRONG_COLOUR).
    "mix+aug+colour+zoo-dr+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, "zoo:cpu-single-frame-dr", heatmap_sigma=1.0),
    # ...from a start fine-tuned with the colour ops too (DR_COLOUR_START).
    "mix+aug+colour+zoo-drc+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, heatmap_sigma=1.0, built_start=DR_COLOUR_START),
    # ...from the start trained at length on mixed looks with the colour ops (zoo:cpu-single-frame-mixed).
    "mix+aug+colour+zoo-mixed+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, "zoo:cpu-single-frame-mixed",
                                           heatmap_sigma=1.0),
    # ...from that start trained further with exposure errors (zoo:cpu-single-frame-exposure).
    "mix+aug+colour+zoo-exposure+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, "zoo:cpu-single-frame-exposure",
                                              heatmap_sigma=1.0),
    # ...from that start trained 6,000 more steps at half its rate (EXPOSURE_LONG_START).
    "mix+aug+colour+zoo-exposure-long+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, heatmap_sigma=1.0,
                                                   built_start=EXPOSURE_LONG_START),
    # ...with the flow entering the motion tokens at 4x and 10x the preset's scale (model.flow.scale).
    "mix+aug+colour+zoo-exposure-long+sigma1+flow0.2": Arm("mixed", AUGMENT_STRONG_COLOUR + ("model.flow.scale=0.2",),
                                                           heatmap_sigma=1.0, built_start=EXPOSURE_LONG_START),
    "mix+aug+colour+zoo-exposure-long+sigma1+flow0.5": Arm("mixed", AUGMENT_STRONG_COLOUR + ("model.flow.scale=0.5",),
                                                           heatmap_sigma=1.0, built_start=EXPOSURE_LONG_START),
    # ...with motion-aware targets that encode the motion at this crop size (MOTION_LAW).
    "mix+aug+colour+zoo-exposure-long+sigma1+motion-law": Arm(
        "mixed", AUGMENT_STRONG_COLOUR + MOTION_LAW,
        heatmap_sigma=1.0, built_start=EXPOSURE_LONG_START),
    # ...both laws at 2.5 times the steps: whether the motion pays with longer training.
    "mix+aug+colour+zoo-exposure-long+sigma1+steps2000": Arm("mixed", AUGMENT_STRONG_COLOUR, heatmap_sigma=1.0,
                                                             built_start=EXPOSURE_LONG_START, steps=2000),
    "mix+aug+colour+zoo-exposure-long+sigma1+motion-law+steps2000": Arm(
        "mixed", AUGMENT_STRONG_COLOUR + MOTION_LAW,
        heatmap_sigma=1.0, built_start=EXPOSURE_LONG_START, steps=2000),
    # ...and with no flow at all (scale 0: the motion tokens are the position embedding alone), the
    # motion-aware architecture without motion.
    "mix+aug+colour+zoo-exposure-long+sigma1+flow0": Arm("mixed", AUGMENT_STRONG_COLOUR + ("model.flow.scale=0",),
                                                         heatmap_sigma=1.0, built_start=EXPOSURE_LONG_START),
    # ...from the same recipe on data whose surfaces are randomised too (SURFACES_START).
    "mix+aug+colour+zoo-exposure-surfaces+sigma1": Arm("mixed", AUGMENT_STRONG_COLOUR, heatmap_sigma=1.0,
                                                       built_start=SURFACES_START),
    # ...and on 80 x 80 crops instead of 64 x 64 (the start's position embedding resampled).
    "mix+aug+colour+zoo-exposure+sigma1+crop80": Arm("mixed", AUGMENT_STRONG_COLOUR, "zoo:cpu-single-frame-exposure",
                                                     heatmap_sigma=1.0, crop_size=80),
    # ...from the exposure start trained further on 80 x 80 crops (zoo:cpu-single-frame-exposure-80).
    "mix+aug+colour+zoo-exposure80+sigma1+crop80": Arm("mixed", AUGMENT_STRONG_COLOUR,
                                                       "zoo:cpu-single-frame-exposure-80", heatmap_sigma=1.0,
                                                       crop_size=80),
    # ...from the whole start, its decoder too, on the heatmaps it was trained on (sigma 2): the
    # start alone had read every look as well as the encoder-only arm's 800 steps.
    "mix+aug+colour+zoo-mixed+whole": Arm("mixed", AUGMENT_STRONG_COLOUR, "zoo:cpu-single-frame-mixed",
                                          encoder_only=False),
    # ...and trained on luma alone, for a monochrome camera (its test sets are in colour: read its
    # numbers on benchmarks/colour_reliance.py's grayscale variant).
    "mix+aug+mono+zoo-dr+sigma1": Arm("mixed", AUGMENT_STRONG_MONO, "zoo:cpu-single-frame-dr", heatmap_sigma=1.0),
    # The mixed looks from the default-look encoder, the more precise start in-domain.
    "mix+aug": Arm("mixed", AUGMENT_STRONG, "zoo:cpu-single-frame"),
}
METRICS = ("pck10_pred", "pck5_pred", "pck1_pred", "e_t", "e_q_deg", "e_q_deg_median")


# The arms' steps and test-time turns: the demo's plan when this record was made (the demo now runs
# fewer of both to fit a slower core; spacepose.pipeline.demo.STEPS, TEST_ROTATIONS).
ARM_STEPS = 800
ARM_TEST_ROTATIONS = 4


def arm_plan(seed: int, arm: Arm, start: str) -> DemoPlan:
    """The demo plan an arm trains with from ``start`` (its data come from ``arm_data``)."""
    return DemoPlan(seed=seed, overrides=arm.augment, start=start, long_sequences=0, heatmap_sigma=arm.heatmap_sigma,
                    crop_size=arm.crop_size, encoder_only=arm.encoder_only, steps=arm.steps or ARM_STEPS,
                    test_rotations=ARM_TEST_ROTATIONS)


def arm_start(out: Path, arm: Arm, progress: bool) -> str:
    """The arm's start: ``arm.start``, or the checkpoint its built start's recipe ships (best.pt or
    last.pt; built when missing)."""
    if arm.built_start is None:
        return arm.start
    from spacepose.pipeline.zoo import reproduce

    folder = out / "starts" / arm.built_start.name
    if not (folder / Path(arm.built_start.filename).name).exists():
        reproduce(arm.built_start, folder, progress=progress)
    return str(folder / "run" / f"{arm.built_start.recipe.checkpoint}.pt")


def test_sets(root: Path, seed: int, progress: bool) -> dict[str, Path]:
    """{test set: dataset folder} of one seed, made when missing."""
    from spacepose.synthetic.restyle import restyle_dataset

    base = DemoPlan(seed=seed, long_sequences=0)
    default = generate_demo_data(root / "default", base, progress)
    randomized = generate_demo_data(root / "randomized", dataclasses.replace(base, appearance="randomized"), progress)
    sets = {"in-domain": default, "randomized": randomized}
    for look in LOOKS:
        out = root / "looks" / look
        if not (out / "dataset.json").exists():
            restyle_dataset(default, out, look, seed=seed, splits=["test"], progress=progress)
        sets[look] = out
    return sets


def mixed_data(root: Path, seed: int, progress: bool) -> Path:
    """The default data with every second training sequence's images taken from the randomized data
    of the same seed (symbolic links): the same scenes, so every label file is the default one's."""
    base = DemoPlan(seed=seed, long_sequences=0)
    default = generate_demo_data(root / "default", base, progress)
    randomized = generate_demo_data(root / "randomized", dataclasses.replace(base, appearance="randomized"), progress)
    out = root / "mixed" / "data"
    if (out / "dataset.json").exists():
        return out
    out.mkdir(parents=True, exist_ok=True)
    train = (default / "splits" / "train.txt").read_text().split()
    for entry in default.iterdir():
        if entry.name not in ("images", "dataset.json"):
            (out / entry.name).symlink_to(entry.resolve())
    (out / "images").mkdir(exist_ok=True)
    for sequence in sorted(p.name for p in (default / "images").iterdir()):
        source = randomized if sequence in train[1::2] else default
        (out / "images" / sequence).symlink_to((source / "images" / sequence).resolve())
    (out / "dataset.json").write_bytes((default / "dataset.json").read_bytes())
    return out


def arm_data(root: Path, seed: int, arm: Arm, progress: bool) -> Path:
    """The training data folder of ``arm``."""
    if arm.appearance == "mixed":
        return mixed_data(root, seed, progress)
    plan = DemoPlan(seed=seed, long_sequences=0, appearance=arm.appearance)
    return generate_demo_data(root / arm.appearance, plan, progress)


def train_arm(root: Path, seed: int, name: str, progress: bool) -> Path:
    """MA and N-MA of one arm (kept when already trained); returns the arm's folder. ``root`` is
    the seed's folder; a built start lives beside the seeds (it depends on no seed)."""
    from spacepose.data import load_dataset

    out = root / "arms" / name
    if all((out / folder / "best.pt").exists() for folder in ("ma", "n-ma")):
        return out
    plan = arm_plan(seed, ARMS[name], arm_start(root.parent, ARMS[name], progress))
    stages = [s for s in demo_stages(plan, out) if not (out / s.folder / "best.pt").exists()]
    if stages:
        dataset = load_dataset(arm_data(root, seed, ARMS[name], progress))
        record = train_stages(plan, stages, dataset, out, progress)
        (out / "stages.json").write_text(json.dumps(record, indent=2))
    return out


def evaluate_arm(arm_dir: Path, sets: dict[str, Path], progress: bool, folder: str = "eval",
                 checkpoints: dict[str, str] | None = None) -> None:
    """Each of the arm's models (``checkpoints``, default its MA and N-MA best.pt) on every test set
    into ``arm_dir/folder/<model>/<test set>``; what is there is kept."""
    from spacepose.data import load_dataset
    from spacepose.models.loading import load_model
    from spacepose.pipeline.evaluate import evaluate_model

    checkpoints = checkpoints or {name: str(arm_dir / name / "best.pt") for name in ("ma", "n-ma")}
    for model_name, checkpoint in checkpoints.items():
        model, cfg = None, None
        for test_set, data in sets.items():
            out = arm_dir / folder / model_name / test_set
            if (out / "metrics.json").exists():
                continue
            if model is None:
                model, cfg = load_model(checkpoint)
            print(f"[shift] evaluating {arm_dir.name} {model_name} on {test_set}", flush=True)
            evaluate_model(model, cfg, load_dataset(data), "test", out, device=torch.device("cpu"), overlays=4,
                           info={"checkpoint": checkpoint, "test_set": test_set},
                           progress=progress)


def collect(out: Path) -> list[dict]:
    """Every evaluation under ``out``: {seed, arm, model, test_set, metric: value}."""
    rows = []
    for path in sorted(out.glob("seed*/arms/*/eval/*/*/metrics.json")):
        test_set, model, arm, seed = path.parent.name, path.parents[1].name, path.parents[3].name, path.parents[5].name
        metrics = json.loads(path.read_text())["metrics"]
        rows.append({"seed": int(seed[4:]), "arm": arm, "model": model, "test_set": test_set,
                     **{k: metrics.get(k) for k in METRICS}})
    return rows


def effect_sets(root: Path, seed: int, progress: bool) -> dict[str, Path]:
    """{effect: the default test split through the camera look with that effect alone}, made when
    missing (``spacepose restyle --look camera --effects EFFECT``, the camera look's own draws)."""
    from spacepose.synthetic.restyle import CAMERA_EFFECTS, restyle_dataset

    default = generate_demo_data(root / "default", DemoPlan(seed=seed, long_sequences=0), progress)
    sets = {}
    for effect in CAMERA_EFFECTS:
        out = root / "effects" / effect
        if not (out / "dataset.json").exists():
            restyle_dataset(default, out, "camera", seed=seed, splits=["test"], progress=progress, effects=[effect])
        sets[effect] = out
    return sets


def effects_markdown(out: Path) -> str:
    """Per seed, arm and model: PCK@10 / mean E_q in-domain, with each camera effect alone, and
    through the whole camera look."""
    from spacepose.synthetic.restyle import CAMERA_EFFECTS

    columns = ("in-domain",) + CAMERA_EFFECTS + ("camera",)
    lines = ["| seed | arm | model | " + " | ".join(columns) + " |", "|---|---|---|" + "---|" * len(columns)]
    for arm_dir in sorted(out.glob("seed*/arms/*")):
        for model in ("ma", "n-ma"):
            cells = {}
            for folder in ("eval", "eval-effects"):
                for path in (arm_dir / folder / model).glob("*/metrics.json"):
                    cells[path.parent.name] = json.loads(path.read_text())["metrics"]
            if not any(e in cells for e in CAMERA_EFFECTS):
                continue
            text = [f"{cells[c]['pck10_pred']:.2f} / {cells[c]['e_q_deg']:.2f}" if c in cells else "-" for c in columns]
            lines.append(f"| {arm_dir.parents[1].name[4:]} | {arm_dir.name} | {model.upper()} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def markdown(rows: list[dict]) -> str:
    """The record's tables: per seed, arm and model, each test set's PCK@10 / PCK@5 / E_q mean."""
    lines = []
    for seed in sorted({r["seed"] for r in rows}):
        lines += [f"### Seed {seed}", "", "| arm | model | " + " | ".join(TEST_SETS) + " |",
                  "|---|---|" + "---|" * len(TEST_SETS)]
        found = {r["arm"] for r in rows if r["seed"] == seed}
        for arm in [a for a in ARMS if a in found] + sorted(found - set(ARMS)):  # then the starts as they are
            for model in ("ma", "n-ma"):
                cells = {r["test_set"]: r for r in rows if (r["seed"], r["arm"], r["model"]) == (seed, arm, model)}
                if not cells:
                    continue
                text = [f"{cells[t]['pck10_pred']:.2f} / {cells[t]['pck5_pred']:.2f} / {cells[t]['e_q_deg']:.2f}"
                        if t in cells else "-" for t in TEST_SETS]
                lines.append(f"| {arm} | {model.upper()} | " + " | ".join(text) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/shift"))
    parser.add_argument("--seeds", type=int, nargs="*", default=[0])
    parser.add_argument("--arms", nargs="*", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--table", action="store_true", help="only print the tables of what is there")
    parser.add_argument("--camera-effects", action="store_true",
                        help="evaluate the arms' trained models with each camera effect alone, and print that table")
    parser.add_argument("--starts", nargs="*", default=[], metavar="[NAME=]START",
                        help="also evaluate these single-frame starts (zoo:NAME, or NAME=CHECKPOINT) as they are, "
                             "untrained on the seed's scenes, as arm 'start=NAME'")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.camera_effects:
        for seed in [] if args.table else args.seeds:
            root = args.out / f"seed{seed}"
            sets = effect_sets(root, seed, not args.no_progress)
            for name in args.arms:
                evaluate_arm(root / "arms" / name, sets, not args.no_progress, folder="eval-effects")
        print(effects_markdown(args.out))
        return 0
    if not args.table:
        torch.set_num_threads(2)
        for seed in args.seeds:
            root = args.out / f"seed{seed}"
            sets = test_sets(root, seed, not args.no_progress)
            for name in args.arms:
                evaluate_arm(train_arm(root, seed, name, not args.no_progress), sets, not args.no_progress)
            for start in args.starts:
                name, _, checkpoint = start.partition("=") if "=" in start else (start.removeprefix("zoo:"), "", start)
                evaluate_arm(root / "arms" / f"start={name}", sets, not args.no_progress, checkpoints={"n-ma": checkpoint})
    rows = collect(args.out)
    (args.out / "results.json").write_text(json.dumps(rows, indent=2))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
