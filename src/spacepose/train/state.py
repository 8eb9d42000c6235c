"""What a training run carries from step to step (``TrainState``) and what it returns."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from spacepose.config import Config
from spacepose.train.schedule import budget_progress, lr_factor


class TrainingError(RuntimeError):
    """Training cannot go on (a NaN or infinite loss); the last good checkpoint is kept."""


@dataclass
class TrainResult:
    """Where a run ended: its folder, epochs and optimiser steps done, the best validation value of
    ``train.best_metric``, the last validation metrics, and whether it stopped before the plan."""

    run_dir: Path
    epochs: int
    steps: int
    best_metric: float | None
    last_metrics: dict[str, float]
    stopped_early: bool


@dataclass
class RunClock:
    """The learning-rate schedule's span in optimiser steps and the run's wall time, across resumes.

    ``schedule_steps``: the steps the cosine spans (the first process's plan, kept on resume);
    ``time_spent_s``: seconds spent by the processes before this one (restored on resume);
    ``start``: when this process started counting (``time.monotonic``).
    """

    schedule_steps: int
    time_spent_s: float = 0.0
    start: float = field(default_factory=time.monotonic)

    def spent_s(self) -> float:
        return self.time_spent_s + time.monotonic() - self.start

    def record(self) -> dict[str, float]:
        """What a checkpoint keeps (``schedule``)."""
        return {"total_steps": self.schedule_steps, "time_spent_s": self.spent_s()}

    def restore(self, record: dict[str, float]) -> None:
        self.schedule_steps = int(record["total_steps"])
        self.time_spent_s = float(record["time_spent_s"])
        self.start = time.monotonic()


def scheduled_lr_factor(cfg: Config, clock: RunClock, step: int) -> float:
    """The learning-rate factor at ``step``: warm-up then cosine over the run's steps, or, with
    ``train.max_minutes``, over the wall time spent (a timed run ends annealed whatever its pace)."""
    budget_s = cfg.train.max_minutes * 60
    progress = budget_progress(clock.spent_s(), budget_s) if budget_s > 0 else None
    return lr_factor(step, clock.schedule_steps, cfg.train.warmup_steps, cfg.train.min_lr_ratio, progress)


@dataclass
class TrainState:
    """Everything a step changes and a checkpoint saves.

    ``model`` is the bare network (saved); ``ddp_model`` the one that runs forward (the same module,
    or its DistributedDataParallel wrapper). ``epoch`` counts finished epochs; ``batch_in_epoch`` the
    optimiser steps done in the current one; ``total_steps`` the steps the run trains for (the
    config's ``train.steps``, else its epochs); ``best`` the best validation value so far.
    """

    model: torch.nn.Module
    ddp_model: torch.nn.Module
    params: list[torch.nn.Parameter]
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    clock: RunClock
    total_steps: int
    epoch: int = 0
    step: int = 0
    batch_in_epoch: int = 0
    best: float | None = None
    last_metrics: dict[str, float] = field(default_factory=dict)
    stopped_early: bool = False

    def checkpoint(self, cfg_dict: dict[str, Any], rng: Any) -> dict[str, Any]:
        """The checkpoint of this state (plain data and tensors; ``rng`` from ``gather_rng``)."""
        return {
            "model": self.model.state_dict(), "config": cfg_dict, "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(), "scaler": self.scaler.state_dict(),
            "rng": rng, "epoch": self.epoch, "step": self.step,
            "batch_in_epoch": self.batch_in_epoch, "best": self.best, "metrics": self.last_metrics,
            "schedule": self.clock.record(),
        }
