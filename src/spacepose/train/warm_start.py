"""``train.warm_start``: a motion-aware model from scratch first trains as the single-frame model.

A motion-aware model trained from scratch (no ImageNet weights) first spends ``train.warm_start``
of the budget as the single-frame model, whose steps cost less than half as much on a CPU, then
continues as the motion-aware model from it. The single-frame stage has its own run folder,
``RUN/warm-start``; the motion-aware model starts from its best.pt (init_from.json).
"""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path
from typing import Any, Callable

from spacepose.config import Config, ConfigError, save_config
from spacepose.data.records import Dataset
from spacepose.train.state import TrainingError

WARM_START_DIR = "warm-start"


def warm_start_stages(cfg: Config, checkpoint: Path, spent_minutes: float | None = None) -> tuple[Config, Config]:
    """(single-frame stage, motion-aware stage) configs of ``train.warm_start``.

    The single-frame stage gets ``warm_start`` of the budget: of ``train.max_minutes`` when set,
    else of ``train.epochs``. The motion-aware stage starts from ``checkpoint`` (the first stage's
    best) at ``warm_start_lr_ratio`` x ``train.lr`` and gets the rest: the minutes the first stage
    did not use (``spent_minutes``; its share of the budget when unknown, e.g. after a resume), or
    the remaining epochs.
    """
    share = cfg.train.warm_start
    single = copy.deepcopy(cfg)
    single.model.motion_aware = False
    single.train.warm_start = 0.0
    motion = copy.deepcopy(cfg)
    motion.train.init_from = str(checkpoint)
    motion.train.lr = cfg.train.lr * cfg.train.warm_start_lr_ratio
    if cfg.train.max_minutes > 0:
        single.train.max_minutes = cfg.train.max_minutes * share
        spent = single.train.max_minutes if spent_minutes is None else spent_minutes
        motion.train.max_minutes = cfg.train.max_minutes - spent
        if motion.train.max_minutes <= 0.05 * cfg.train.max_minutes:
            raise TrainingError(
                f"train.warm_start: the single-frame stage took {spent:.1f} of the {cfg.train.max_minutes:.1f} "
                "minutes of train.max_minutes; lower train.warm_start or give more minutes"
            )
    else:
        single.train.epochs = min(cfg.train.epochs - 1, max(1, round(cfg.train.epochs * share)))
        motion.train.epochs = cfg.train.epochs - single.train.epochs
        if single.train.epochs < 1:
            raise ConfigError(f"train.warm_start needs train.epochs >= 2, got {cfg.train.epochs}")
    return single, motion


def single_frame_warm_start(cfg: Config, dataset: Dataset, run_dir: Path, resume: bool, device: str | None,
                            progress: bool, train_split: str, val_split: str | None,
                            train_stage: Callable[..., Any]) -> Config:
    """Train (or finish, or reuse) the single-frame stage in ``run_dir/warm-start`` with
    ``train_stage`` (``spacepose.train.train``); returns the motion-aware stage's config."""
    warm_dir = run_dir / WARM_START_DIR
    if int(os.environ.get("RANK", "0")) == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        # What --resume RUN_DIR restarts from until the motion-aware stage writes its own.
        save_config(cfg, run_dir / "config.yaml")
    single, _ = warm_start_stages(cfg, warm_dir / "best.pt")
    spent = None
    if not (warm_dir / "model.safetensors").exists():  # written when a run ends
        start = time.monotonic()
        continuing = resume and (warm_dir / "last.pt").exists()
        if progress:
            print(f"train.warm_start: single-frame stage into {warm_dir}")
        train_stage(single, dataset, warm_dir, resume=continuing, device=device, progress=progress,
              train_split=train_split, val_split=val_split)
        spent = None if continuing else (time.monotonic() - start) / 60
    _, motion = warm_start_stages(cfg, warm_dir / "best.pt", spent)
    return motion
