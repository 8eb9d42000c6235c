"""spacepose's own model zoo: weights trained at length with this project's code, shipped in the package.

The paper starts from ImageNet weights. None can be downloaded where spacepose is meant to run
first (offline machines, CPUs), so the project makes its own: each entry is a safetensors file in
``weights/zoo_files/`` with its SHA-256, the preset whose architecture it has, and the recipe that made it
(generator plan, training overrides, optimiser steps), recorded with its held-out metrics in
``benchmarks/results/zoo.md``. ``spacepose zoo reproduce NAME`` reruns that recipe.

Where weights are accepted, ``zoo:NAME`` names an entry:

- ``train.init_from=zoo:NAME`` (and ``--checkpoint zoo:NAME`` for evaluate / predict / track): the
  whole model, read through ``spacepose.weights.checkpoint.load_checkpoint``;
- ``model.encoder.weights=zoo:NAME``: its encoder only.

An unknown name is refused with the list of entries; a file whose checksum differs from the
recorded one (damaged, replaced, or a partial copy) is refused before anything is read from it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from spacepose.atomic import file_sha256
from spacepose.config import ConfigError
from spacepose.weights import ZOO_PREFIX as PREFIX

ZOO_DIR = Path(__file__).parent / "zoo_files"


class ZooError(ConfigError):
    """An unknown zoo name, or a zoo file that is missing or fails its checksum; names both."""


@dataclass(frozen=True)
class ZooRecipe:
    """How an entry's weights were made: the generator plan, then ``spacepose train`` on it.

    ``generate`` holds ``GeneratorOptions`` fields; ``overrides`` are ``key=value`` overrides of
    ``preset``. ``steps`` is what those overrides amount to (epochs x steps per epoch), stated so
    that a reader needs no arithmetic.
    """

    generate: dict[str, Any]
    preset: str
    overrides: tuple[str, ...]
    steps: int
    # The run's checkpoint the entry ships: "best" by validation PCK@10, or "last", the end of the schedule.
    checkpoint: Literal["best", "last"] = "best"


@dataclass(frozen=True)
class ZooEntry:
    """One shipped set of weights."""

    name: str
    filename: str
    sha256: str
    summary: str
    recipe: ZooRecipe
    record: str = "benchmarks/results/zoo.md"
    held_out: dict[str, float] = field(default_factory=dict)  # test split of the recipe's data

    @property
    def path(self) -> Path:
        return ZOO_DIR / self.filename


# What every entry's data share: the demo's image size and frames, mixed backgrounds and lighting,
# brisk tumbling; the count, seed, splits and look are each entry's.
def _zoo_data(sequences: int, seed: int, splits: tuple[float, float, float], **look) -> dict:
    return dict(sequences=sequences, frames=16, width=256, height=192, seed=seed, splits=splits,
                background="mixed", lighting="mixed", rotation_rate_deg_s=(6.0, 20.0), **look)


# How an entry fine-tunes another, single frame: Adam (1e-3 unless said) after 100 warm-up steps, its own seed.
def _fine_tune(start: str, steps: int, seed: int, lr: str = "1.0e-3") -> tuple[str, ...]:
    return ("model.motion_aware=false", f"train.init_from=zoo:{start}", f"train.steps={steps}", f"train.lr={lr}",
            "train.warmup_steps=100", "train.warm_start=0", f"train.seed={seed}", "train.val_every=2")


# The cpu preset's single-frame model, the demo's start (the paper's ImageNet initialisation plays
# this part there). Data: seed 1000 and 6,000 sequences, disjoint from every demo plan (seed 0..).
CPU_SINGLE_FRAME = ZooEntry(
    name="cpu-single-frame",
    filename="cpu-single-frame.safetensors",
    sha256="5ef96ea3ec49f159a33463af40f1236b6c5e7e0b79f4792c1f917754e87166b1",
    summary="cpu preset, single frame (N-MA): ViT 96-d x 4 blocks, conv stem, 64x64 crops, 8 keypoints",
    recipe=ZooRecipe(
        generate=_zoo_data(6000, 1000, (5800.0, 100.0, 100.0)),
        preset="cpu",
        overrides=("model.motion_aware=false", "train.epochs=14", "train.seed=1000", "train.val_every=2"),
        steps=14 * 2900,  # 92,800 training frames / batch 32 = 2,900 steps an epoch
    ),
    # The recipe's test split: 100 sequences, 1,600 frames, four test-time turns (zoo.md).
    held_out={"pck10_pred": 99.86, "pck5_pred": 98.92, "e_t": 0.178, "e_q_deg": 2.31, "e_q_deg_median": 1.67,
              "e_pose": 0.062},
)

# The same architecture fine-tuned from cpu-single-frame on domain-randomised data (spacepose generate
# --appearance randomized) with the strong photometric augmentation: the demo's start, so that its
# models hold on imagery the generator's default look never draws (domain_shift.md). Data: seed
# 2000, disjoint from every demo plan and from cpu-single-frame's data.
STRONG_AUGMENTATION = (
    "data.augment.brightness=0.4", "data.augment.contrast=0.3", "data.augment.gamma=0.35",
    "data.augment.noise_std=0.05", "data.augment.blur_prob=0.4", "data.augment.blur_sigma=1.5",
    "data.augment.color_cast=0.2", "data.augment.erase_prob=0.3", "data.augment.flare_prob=0.25",
    "data.augment.vignetting=0.4", "data.augment.style_prob=0.3",
)
CPU_SINGLE_FRAME_DR = ZooEntry(
    name="cpu-single-frame-dr",
    filename="cpu-single-frame-dr.safetensors",
    sha256="bb7440cf187c93d2c41fb995c148979d8b66f8454f93960dd3a1ea1c86065f94",
    summary="cpu-single-frame fine-tuned on domain-randomised looks with strong photometric augmentation",
    recipe=ZooRecipe(
        generate=_zoo_data(3000, 2000, (2900.0, 50.0, 50.0), appearance="randomized"),
        preset="cpu",
        overrides=_fine_tune("cpu-single-frame", 6000, 2000) + STRONG_AUGMENTATION,
        steps=6000,  # 46,400 training frames / batch 32 = 1,450 steps an epoch: ~4.1 epochs
    ),
    # The recipe's test split (randomised looks): 50 sequences, 800 frames, four test-time turns.
    held_out={"pck10_pred": 86.61, "pck5_pred": 77.87, "e_t": 0.314, "e_q_deg": 22.99, "e_q_deg_median": 5.19,
              "e_pose": 0.440},
)

CPU_GENERIC = ZooEntry(
    name="cpu-generic",
    filename="cpu-generic.safetensors",
    sha256="bd66806345042123191b63fcba73cfdd9b010ee887194072fcffb52f7ef4b917",
    summary="a generic start for a new target: cpu-single-frame-dr fine-tuned on a fleet of procedural spacecraft",
    recipe=ZooRecipe(
        generate=_zoo_data(1500, 3000, (1420.0, 40.0, 40.0), appearance="randomized", fleet=20),
        preset="cpu",
        overrides=_fine_tune("cpu-single-frame-dr", 6000, 3000) + STRONG_AUGMENTATION,
        steps=6000,  # 22,720 training frames (20 spacecraft, 71 sequences each) / batch 32 = 710 an epoch
    ),
    held_out={"pck10_pred": 29.39, "pck5_pred": 15.08, "e_t": 2.707, "e_q_deg": 110.11, "e_q_deg_median": 123.05,
              "e_pose": 2.273},
)

# The colour ops (spacepose.data.augment): a quarter of the windows in luma alone, half with their
# chroma blurred by up to 3 crop px. Models trained without them leant on colour edges, which a
# JPEG camera's quantised chroma breaks (benchmarks/results/domain_shift.md, "Colour").
COLOUR_AUGMENTATION = ("data.augment.grayscale_prob=0.25", "data.augment.chroma_blur_prob=0.5",
                       "data.augment.chroma_blur_sigma=3.0")
# cpu-single-frame-dr trained at length on mixed looks (odd sequences randomised, even ones in the
# default look) with the strong augmentation and the colour ops: a start that keeps the default
# look's precision and has seen the varied ones for nearly as many steps as cpu-single-frame saw
# its one (6,000 + 30,000 against 40,600).
# Data: seed 5000, disjoint from every demo plan and every other entry's data.
CPU_SINGLE_FRAME_MIXED = ZooEntry(
    name="cpu-single-frame-mixed",
    filename="cpu-single-frame-mixed.safetensors",
    sha256="635d2c5538dc49e1b253e02496cb4b968cd43f0391983364b49b609e91cbc9a4",
    summary="cpu-single-frame-dr trained at length on mixed looks with strong augmentation and the colour ops",
    recipe=ZooRecipe(
        generate=_zoo_data(3000, 5000, (2900.0, 50.0, 50.0), appearance="mixed"),
        preset="cpu",
        overrides=_fine_tune("cpu-single-frame-dr", 30000, 5000) + STRONG_AUGMENTATION + COLOUR_AUGMENTATION,
        steps=30000,  # 46,400 training frames / batch 32 = 1,450 steps an epoch: ~20.7 epochs
    ),
    # The recipe's test split (mixed looks): 50 sequences, 800 frames, four test-time turns.
    held_out={"pck10_pred": 91.39, "pck5_pred": 87.18, "e_t": 0.259, "e_q_deg": 18.96, "e_q_deg_median": 3.48,
              "e_pose": 0.362},
)

# Exposure errors (spacepose.data.augment): half the windows over- or under-exposed by up to two
# stops, highlights saturating. The mixed start lost 4.6-8.5 points of PCK@10 on test images 1-2.3
# stops off (benchmarks/stress_looks.py; domain_shift.md, "Exposure errors").
EXPOSURE_AUGMENTATION = ("data.augment.exposure_prob=0.5", "data.augment.exposure_stops=2.0")
# cpu-single-frame-mixed trained further on its own data with its augmentation and the exposure
# errors, at half its rate; the entry is the end of the schedule (validation on the mixed val split
# peaked at step 2,900, a model that reads all shifted looks but one worse: domain_shift.md). One
# torch thread, as it was run: bit-identical files need the same thread count.
CPU_SINGLE_FRAME_EXPOSURE = ZooEntry(
    name="cpu-single-frame-exposure",
    filename="cpu-single-frame-exposure.safetensors",
    sha256="a53fdb815c459c6ca839252acf8237bbeae06c51ee345cb6ba198dcb8177a5af",
    summary="cpu-single-frame-mixed trained further with exposure errors of up to two stops, highlights saturating",
    recipe=ZooRecipe(
        generate=CPU_SINGLE_FRAME_MIXED.recipe.generate,  # its data: the same plan, the same bytes
        preset="cpu",
        overrides=(_fine_tune("cpu-single-frame-mixed", 15000, 6000, lr="5.0e-4") + ("train.threads=1",)
                   + STRONG_AUGMENTATION + COLOUR_AUGMENTATION + EXPOSURE_AUGMENTATION),
        steps=15000,  # ~10.3 epochs of 1,450 steps
        checkpoint="last",
    ),
    # The recipe's test split (mixed looks): 50 sequences, 800 frames, four test-time turns.
    held_out={"pck10_pred": 92.72, "pck5_pred": 89.61, "e_t": 0.244, "e_q_deg": 15.63, "e_q_deg_median": 3.18,
              "e_pose": 0.302},
)

# cpu-single-frame-exposure trained further on 80 x 80 crops (train.init_from resamples its 8 x 8
# position embedding to 10 x 10): the start of 80-px plans (a mesh's demo, `--crop-size 80`), which
# the 64-px entries serve only through that resampling. Its data, augmentation and rate are its
# parent's; one torch thread.
CPU_SINGLE_FRAME_EXPOSURE_80 = ZooEntry(
    name="cpu-single-frame-exposure-80",
    filename="cpu-single-frame-exposure-80.safetensors",
    sha256="0849715af19edf827dddbbbe4dfce6e768c1a31c7e8a3c0511bad3bcecf42696",
    summary="cpu-single-frame-exposure trained 8,000 more steps on 80x80 crops (10x10 tokens, 20x20 heatmaps)",
    recipe=ZooRecipe(
        generate=CPU_SINGLE_FRAME_MIXED.recipe.generate,  # its data: the same plan, the same bytes
        preset="cpu",
        overrides=(_fine_tune("cpu-single-frame-exposure", 8000, 7000, lr="5.0e-4")
                   + ("train.threads=1", "data.input_size=[80,80]")
                   + STRONG_AUGMENTATION + COLOUR_AUGMENTATION + EXPOSURE_AUGMENTATION),
        steps=8000,  # ~5.5 epochs of 1,450 steps
        checkpoint="last",
    ),
    # The recipe's test split (mixed looks): 50 sequences, 800 frames, four test-time turns, 80-px crops.
    held_out={"pck10_pred": 94.13, "pck5_pred": 90.92, "e_t": 0.206, "e_q_deg": 12.86, "e_q_deg_median": 2.66,
              "e_pose": 0.250},
)

ENTRIES: tuple[ZooEntry, ...] = (CPU_SINGLE_FRAME, CPU_SINGLE_FRAME_DR, CPU_GENERIC, CPU_SINGLE_FRAME_MIXED,
                                 CPU_SINGLE_FRAME_EXPOSURE, CPU_SINGLE_FRAME_EXPOSURE_80)


def zoo_entry(name: str) -> ZooEntry:
    """The entry called ``name`` (with or without the ``zoo:`` prefix); ZooError lists the others."""
    bare = name[len(PREFIX):] if name.startswith(PREFIX) else name
    for entry in ENTRIES:
        if entry.name == bare:
            return entry
    raise ZooError(f"zoo:{bare}: no such entry in spacepose's zoo; entries: "
                   f"{', '.join(e.name for e in ENTRIES)} (spacepose zoo list)")


def zoo_weights(name: str) -> Path:
    """The verified file of entry ``name``: ZooError when it is missing or its SHA-256 differs."""
    entry = zoo_entry(name)
    if not entry.path.is_file():
        raise ZooError(f"zoo:{entry.name}: its weights {entry.path} are missing from this installation; "
                       f"reinstall spacepose or rebuild them with `spacepose zoo reproduce {entry.name}`")
    actual = file_sha256(entry.path)
    if actual != entry.sha256:
        raise ZooError(f"zoo:{entry.name}: {entry.path} has SHA-256 {actual}, expected {entry.sha256} "
                       "(a damaged or replaced file); reinstall spacepose")
    return entry.path


def read_zoo_model(name: str) -> dict[str, Any]:
    """``{"model": state dict, "config": config dict, "zoo": metadata}`` of entry ``name``, verified."""
    from safetensors import safe_open

    path = zoo_weights(name)
    with safe_open(str(path), framework="pt", device="cpu") as handle:
        metadata = handle.metadata() or {}
        tensors = {key: handle.get_tensor(key) for key in handle.keys()}
    if "config" not in metadata:
        raise ZooError(f"zoo:{zoo_entry(name).name}: {path} carries no spacepose config in its metadata")
    return {"model": tensors, "config": json.loads(metadata["config"]),
            "zoo": json.loads(metadata.get("zoo", "{}"))}
