"""The training loop, as named phases over a ``TrainState``: build the data, build the model and
its optimiser, restore, then epochs of steps, each epoch ending in validation and checkpoints."""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from spacepose import models
from spacepose.atomic import atomic_write_text
from spacepose.config import Config, ConfigError, config_to_dict, save_config
from spacepose.data.cache import CachedTriplets, MaterializedSamples
from spacepose.data.flow_cache import FlowCache, cached_flow_for, fill_flow_cache
from spacepose.data.records import DataError, Dataset
from spacepose.data.samples import TripletDataset
from spacepose.models.loading import export_safetensors, init_from_checkpoint
from spacepose.progress import progress_bar
from spacepose.resources import capped_threads, capped_workers
from spacepose.train.distributed import (
    DistributedContext,
    batch_plan,
    check_ranks_agree,
    init_distributed,
)
from spacepose.train.schedule import (
    BUDGET_TRAIN_SHARE,
    EpochSampler,
    rng_state,
    seed_everything,
    set_rng_state,
)
from spacepose.train.state import (
    RunClock,
    TrainingError,
    TrainResult,
    TrainState,
    scheduled_lr_factor,
)
from spacepose.train.validation import metric_improves, validate, validation_shard
from spacepose.train.warm_start import WARM_START_DIR, single_frame_warm_start
from spacepose.weights.checkpoint import load_checkpoint, save_checkpoint


def train(
    cfg: Config,
    dataset: Dataset,
    run_dir: Path,
    resume: bool = False,
    device: str | None = None,
    progress: bool = True,
    train_split: str = "train",
    val_split: str | None = "val",
    max_steps: int | None = None,
) -> TrainResult:
    """Train ``cfg``'s model on ``dataset`` into ``run_dir``; returns where it ended.

    ``max_steps`` stops after that many optimiser steps in total (for tests and benchmarks); the
    schedule still spans the configured epochs.
    """
    run_dir = Path(run_dir)
    dataset = dataset.with_mockup_scale(cfg.data.mockup_scale)  # points.json read as the config says
    if cfg.train.warm_start > 0 and cfg.model.motion_aware and not cfg.train.init_from:
        cfg = single_frame_warm_start(cfg, dataset, run_dir, resume, device, progress, train_split, val_split,
                                      train_stage=train)
    if resume and not (run_dir / "last.pt").exists() and (run_dir / WARM_START_DIR).exists():
        resume = False  # the motion-aware stage after a warm start had not begun: it starts now
    cfg = run_config(cfg)
    ctx = init_distributed(device)
    _start_run(cfg, run_dir, ctx)
    data = build_data(cfg, dataset, train_split, val_split, ctx, progress)
    state = build_state(cfg, data, run_dir, ctx, resume)
    flow = prepare_flow_cache(state.model, cfg, dataset, train_split, run_dir, ctx, progress)
    run = _Run(cfg, dataset, run_dir, ctx, data, flow, val_split, max_steps, progress)
    run.epochs(state)
    return run.finish(state)


def run_config(cfg: Config) -> Config:
    """The config a run records and uses: the encoder's input normalisation resolved from its
    weights (saved in config.yaml and every checkpoint) and data.workers capped by the usable cores."""
    from spacepose.models.encoder import resolve_normalization

    cfg = copy.deepcopy(cfg)
    cfg.model.encoder = resolve_normalization(cfg.model.encoder)
    cfg.data.workers = capped_workers(cfg.data.workers)
    return cfg


def _start_run(cfg: Config, run_dir: Path, ctx: DistributedContext) -> None:
    """Threads, the run folder's config.yaml (rank 0), and every RNG seeded."""
    if cfg.train.threads > 0:
        torch.set_num_threads(capped_threads(cfg.train.threads))
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")
    seed_everything(cfg.train.seed + ctx.rank)


# ----------------------------------------------------------------------------------------------
# Data


@dataclass
class TrainData:
    """The run's samples and how they are batched: ``micro`` samples per forward pass,
    ``accumulation`` passes per optimiser step on each process."""

    train_set: TripletDataset
    sampler: EpochSampler
    micro: int
    accumulation: int
    steps_per_epoch: int
    loader_kwargs: dict[str, Any]
    cached: CachedTriplets | None
    val_loader: DataLoader | None
    oracle: bool


def _check_data_options(cfg: Config, oracle: bool) -> None:
    if cfg.data.cache and oracle:
        raise ConfigError("data.cache = true does not carry the oracle flow; add data.cache=false for model.flow.model=oracle")
    if cfg.data.cache and cfg.train.flow_cache and cfg.model.motion_aware:
        raise ConfigError("data.cache = true computes the flow of each augmented batch; add train.flow_cache=false")


def build_data(cfg: Config, dataset: Dataset, train_split: str, val_split: str | None,
               ctx: DistributedContext, progress: bool) -> TrainData:
    """The training samples, their sampler and batch plan, and the validation loader (this rank's
    shard of ``val_split``, or None without one)."""
    oracle = cfg.model.motion_aware and cfg.model.flow.model == "oracle"
    _check_data_options(cfg, oracle)
    train_set = TripletDataset(dataset, train_split, cfg, train=True, with_flow=oracle)
    if len(train_set) == 0:
        raise DataError(f"{dataset.root}: split '{train_split}' yields no training triplets")
    micro, accumulation = batch_plan(cfg, ctx.world_size)
    sampler = EpochSampler(len(train_set), cfg.train.seed, ctx.rank, ctx.world_size)
    loader_kwargs: dict[str, Any] = dict(num_workers=cfg.data.workers, pin_memory=ctx.device.type == "cuda",
                                         persistent_workers=False)
    if cfg.data.workers > 0:
        loader_kwargs["prefetch_factor"] = 4
    # data.cache: decode once, augment whole batches on the device (spacepose.data.cache).
    cached = CachedTriplets.build(train_set, cfg.data.workers, progress and ctx.is_main) if cfg.data.cache else None
    val_loader = None
    if val_split is not None and val_split in dataset.splits:
        val_set = validation_shard(TripletDataset(dataset, val_split, cfg, train=False, with_flow=oracle), ctx)
        if cfg.data.cache:
            val_set = MaterializedSamples(val_set, cfg.data.workers, cfg.eval.batch_size, progress and ctx.is_main)
        # Its own generator: validation must not consume the global RNG, or a resumed run would differ.
        val_loader = DataLoader(val_set, batch_size=cfg.eval.batch_size, shuffle=False,
                                generator=torch.Generator().manual_seed(0),
                                **(loader_kwargs if not cfg.data.cache else {}))
    steps_per_epoch = max(1, len(sampler) // (micro * accumulation))
    return TrainData(train_set, sampler, micro, accumulation, steps_per_epoch, loader_kwargs, cached, val_loader, oracle)


# ----------------------------------------------------------------------------------------------
# Model, optimiser and their state


def _build_model(cfg: Config, run_dir: Path, ctx: DistributedContext, resume: bool) -> torch.nn.Module:
    """The network on this process's device, started from ``train.init_from`` when set."""
    model = models.build_model(cfg)
    if cfg.train.init_from and not resume:
        report = init_from_checkpoint(model, cfg.train.init_from)  # a path or zoo:NAME
        if ctx.is_main:
            atomic_write_text(run_dir / "init_from.json", json.dumps({"checkpoint": cfg.train.init_from, **report}, indent=1))
            resampled = f" ({', '.join(report['resampled'])} resampled to this crop's grid)" if report["resampled"] else ""
            print(f"train.init_from: {len(report['loaded'])} tensors from {cfg.train.init_from}{resampled}, "
                  f"{len(report['missing'])} left at their initialisation (see {run_dir / 'init_from.json'})")
    model = model.to(ctx.device)
    if ctx.enabled and ctx.device.type == "cuda":
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return model


def build_state(cfg: Config, data: TrainData, run_dir: Path, ctx: DistributedContext, resume: bool) -> TrainState:
    """Model, Adam, the warm-up + cosine schedule (``train.steps`` fix the run's length, else
    ``train.epochs``) and the fp16 scaler; restored from ``run_dir/last.pt`` when resuming."""
    model = _build_model(cfg, run_dir, ctx, resume)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    total_steps = cfg.train.steps if cfg.train.steps > 0 else data.steps_per_epoch * cfg.train.epochs
    clock = RunClock(total_steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: scheduled_lr_factor(cfg, clock, step))
    scaler = torch.amp.GradScaler("cuda", enabled=ctx.device.type == "cuda" and cfg.train.amp == "fp16")
    state = TrainState(model, model, params, optimizer, scheduler, scaler, clock, total_steps)
    if resume:
        _restore(state, run_dir / "last.pt", ctx)
    if ctx.enabled:
        state.ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ctx.local_rank] if ctx.device.type == "cuda" else None
        )
    return state


def _restore(state: TrainState, path: Path, ctx: DistributedContext) -> None:
    """Model, optimiser, schedule, scaler, RNG states and the position inside the epoch, so the next
    step is the one an uninterrupted run would have taken."""
    saved = load_checkpoint(path)
    state.model.load_state_dict(saved["model"])
    state.optimizer.load_state_dict(saved["optimizer"])
    state.scheduler.load_state_dict(saved["scheduler"])
    state.scaler.load_state_dict(saved["scaler"])
    set_rng_state(saved["rng"][ctx.rank] if isinstance(saved["rng"], list) else saved["rng"])
    state.epoch, state.step, state.batch_in_epoch = saved["epoch"], saved["step"], saved["batch_in_epoch"]
    state.best = saved.get("best")
    state.clock.restore(saved["schedule"])


@dataclass
class CachedFlow:
    """The flow cache of a run and the un-augmented samples its fields were computed on."""

    cache: FlowCache
    base_set: TripletDataset


def prepare_flow_cache(model: torch.nn.Module, cfg: Config, dataset: Dataset, split: str, run_dir: Path,
                       ctx: DistributedContext, progress: bool) -> CachedFlow | None:
    """With ``train.flow_cache`` (a motion-aware model, not oracle flow): every training target's
    flow computed once (each rank a shard) into ``run_dir/flow_cache``."""
    if not (cfg.train.flow_cache and cfg.model.motion_aware and cfg.model.flow.model != "oracle"):
        return None
    base_set = TripletDataset(dataset, split, cfg, train=False)
    cache = FlowCache(run_dir / "flow_cache", len(base_set), cfg.data.input_size, len(cfg.data.neighbour_offsets))
    fill_flow_cache(cache, base_set, model.compute_flow, ctx.device, cfg.eval.batch_size, cfg.data.workers,
                    ctx.rank, ctx.world_size, progress and ctx.is_main)
    if ctx.enabled:
        dist.barrier()
    return CachedFlow(cache, base_set)


# ----------------------------------------------------------------------------------------------
# Epochs and steps


def _autocast(cfg: Config, device: torch.device):
    if device.type != "cuda" or cfg.train.amp == "none":
        return torch.autocast(device_type=device.type, enabled=False)
    dtype = torch.bfloat16 if cfg.train.amp == "bf16" else torch.float16
    return torch.autocast(device_type="cuda", dtype=dtype)


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


class JsonlLog:
    """Appends one JSON object per line; flushed each write so a crash loses nothing logged."""

    def __init__(self, path: Path | None):
        self.handle = open(path, "a") if path is not None else None

    def write(self, record: dict[str, Any]) -> None:
        if self.handle is not None:
            self.handle.write(json.dumps(record) + "\n")
            self.handle.flush()

    def close(self) -> None:
        if self.handle is not None:
            self.handle.close()


@dataclass
class StepTimes:
    """Seconds of the current epoch spent waiting for batches and in whole steps."""

    wait: float = 0.0
    compute: float = 0.0


class _Run:
    """One process's pass through a run's epochs: steps, logs, validation and checkpoints."""

    def __init__(self, cfg: Config, dataset: Dataset, run_dir: Path, ctx: DistributedContext, data: TrainData,
                 flow: CachedFlow | None, val_split: str | None, max_steps: int | None, progress: bool) -> None:
        self.cfg, self.dataset, self.run_dir, self.ctx, self.data = cfg, dataset, run_dir, ctx, data
        self.flow, self.val_split, self.max_steps, self.progress = flow, val_split, max_steps, progress
        self.writer = None
        if ctx.is_main:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tb"))
        self.log = JsonlLog(run_dir / "log.jsonl" if ctx.is_main else None)

    def epochs(self, state: TrainState) -> None:
        """Epochs until the run's steps are done or it stops early; each ends in a checkpoint."""
        state.model.train()
        try:
            while state.step < state.total_steps:
                self._epoch(state)
                self._end_epoch(state)
                if state.stopped_early:
                    break
        finally:
            self.log.close()
            if self.writer is not None:
                self.writer.close()

    def _epoch_batches(self, state: TrainState) -> Iterator[dict[str, torch.Tensor]]:
        """This epoch's micro-batches from the current position in it."""
        data, cfg = self.data, self.cfg
        data.sampler.set_epoch(state.epoch, start=state.batch_in_epoch * data.micro * data.accumulation)
        # Augmentation drawn from (seed, epoch, sample index) alone: a resumed run sees the same.
        epoch_seed = cfg.train.seed * 100003 + state.epoch
        if data.cached is not None:
            return data.cached.batches(list(data.sampler), data.micro, epoch_seed,
                                       first_batch=state.batch_in_epoch * data.accumulation, device=self.ctx.device)
        data.train_set.set_epoch_seed(epoch_seed)
        loader = DataLoader(
            data.train_set, batch_size=data.micro, sampler=data.sampler, drop_last=True,
            generator=torch.Generator().manual_seed(cfg.train.seed * 7919 + state.epoch),
            **data.loader_kwargs,
        )
        return iter(loader)

    def _epoch(self, state: TrainState) -> None:
        """The optimiser steps left in the current epoch (fewer when the run ends or stops)."""
        data, cfg = self.data, self.cfg
        batches = self._epoch_batches(state)
        steps_left = min((len(data.sampler) // data.micro) // data.accumulation, state.total_steps - state.step)
        total_epochs = math.ceil(state.total_steps / data.steps_per_epoch)
        bar = progress_bar(total=data.steps_per_epoch, initial=state.batch_in_epoch,
                           desc=f"epoch {state.epoch + 1}/{total_epochs}",
                           enabled=self.progress and self.ctx.is_main, leave=False)
        times = StepTimes()
        budget_s = cfg.train.max_minutes * 60
        for _ in range(steps_left):
            terms, grad_norm = self._step(state, batches, times)
            samples_per_s = data.micro * data.accumulation * self.ctx.world_size * state.batch_in_epoch / max(1e-9, times.compute)
            bar.set_postfix(loss=f"{terms['loss']:.2e}", sps=f"{samples_per_s:.1f}")
            bar.update(1)
            if self.ctx.is_main and (state.step % cfg.train.log_every == 0 or state.step == 1):
                self._log_step(state, terms, grad_norm, samples_per_s, times)
            # Stop a little early so the final validation and checkpoint fit in the budget.
            out_of_time = budget_s > 0 and state.clock.spent_s() > budget_s * BUDGET_TRAIN_SHARE
            if (self.max_steps is not None and state.step >= self.max_steps) or out_of_time:
                state.stopped_early = True
                break
        bar.close()

    def _step(self, state: TrainState, batches: Iterator[dict[str, torch.Tensor]], times: StepTimes) -> tuple[dict[str, float], float]:
        """One optimiser step over ``accumulation`` micro-batches; returns the mean loss terms and the
        gradient norm before clipping (NaN without clipping)."""
        cfg, accumulation = self.cfg, self.data.accumulation
        terms_sum: dict[str, float] = {}
        t0 = time.perf_counter()
        for micro_step in range(accumulation):
            t_wait = time.perf_counter()
            batch = next(batches)
            times.wait += time.perf_counter() - t_wait
            sync = micro_step == accumulation - 1
            context = state.ddp_model.no_sync() if (self.ctx.enabled and not sync) else contextlib.nullcontext()
            with context:
                loss, terms = self._loss(state, _to_device(batch, self.ctx.device))
                state.scaler.scale(loss / accumulation).backward()
            for k, v in terms.items():
                terms_sum[k] = terms_sum.get(k, 0.0) + float(v) / accumulation
            terms_sum["loss"] = terms_sum.get("loss", 0.0) + float(loss.detach()) / accumulation
        if cfg.train.grad_clip > 0:
            state.scaler.unscale_(state.optimizer)
            grad_norm = float(torch.nn.utils.clip_grad_norm_(state.params, cfg.train.grad_clip))
        else:
            grad_norm = float("nan")
        state.scaler.step(state.optimizer)
        state.scaler.update()
        state.optimizer.zero_grad(set_to_none=True)
        state.scheduler.step()
        state.step += 1
        state.batch_in_epoch += 1
        times.compute += time.perf_counter() - t0
        return terms_sum, grad_norm

    def _loss(self, state: TrainState, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The heatmap loss of one micro-batch; TrainingError when it is not finite."""
        flow = None
        if self.flow is not None:
            flow = cached_flow_for(batch, self.flow.cache, self.flow.base_set).to(self.ctx.device)
        elif self.data.oracle:
            flow = batch["flow"]
        with _autocast(self.cfg, self.ctx.device):
            outputs = state.ddp_model(batch["images"], flow=flow) if flow is not None else state.ddp_model(batch["images"])
        loss, terms = models.heatmap_loss(outputs, batch["heatmaps"], batch["weights"], self.cfg.loss,
                                          self.cfg.data.neighbour_offsets)
        if not torch.isfinite(loss):
            raise TrainingError(
                f"loss became {loss.item()} at epoch {state.epoch + 1}, step {state.step}; "
                f"the last good checkpoint is {self.run_dir / 'last.pt'}. Lower train.lr or check the data."
            )
        return loss, terms

    def _log_step(self, state: TrainState, terms: dict[str, float], grad_norm: float, samples_per_s: float,
                  times: StepTimes) -> None:
        record = {"kind": "step", "epoch": state.epoch, "step": state.step, "lr": state.scheduler.get_last_lr()[0],
                  "grad_norm": grad_norm, "samples_per_s": samples_per_s,
                  "data_wait_share": times.wait / max(1e-9, times.compute),
                  "minutes": state.clock.spent_s() / 60, **terms}
        self.log.write(record)
        for k, v in record.items():
            if k not in ("kind", "epoch", "step") and isinstance(v, float) and math.isfinite(v):
                self.writer.add_scalar(f"train/{k}", v, state.step)

    def _end_epoch(self, state: TrainState) -> None:
        """Count a finished epoch, validate at validation epochs and at the end, save checkpoints."""
        finished = state.step >= state.total_steps
        epoch_done = state.batch_in_epoch >= self.data.steps_per_epoch
        if not state.stopped_early and epoch_done:
            state.epoch += 1
            state.batch_in_epoch = 0
        at_val_epoch = epoch_done and state.epoch % self.cfg.train.val_every == 0
        if self.data.val_loader is not None and (state.stopped_early or finished or at_val_epoch):
            if self._validate(state):
                self._save(state, "best.pt", rng_state())
        self._save(state, "last.pt", self._gather_rng())

    def _validate(self, state: TrainState) -> bool:
        """Validation metrics into the state and the logs; whether ``train.best_metric`` improved."""
        name = self.cfg.train.best_metric
        state.last_metrics = validate(state.model, self.data.val_loader, self.cfg, self.dataset, self.val_split,
                                      self.ctx.device, distributed=self.ctx.enabled)
        state.model.train()
        if name not in state.last_metrics:
            raise ConfigError(f"train.best_metric = {name!r}; validation reports {', '.join(state.last_metrics)}")
        value = state.last_metrics[name]
        improved = metric_improves(name, value, state.best)
        if improved:
            state.best = value
        self.log.write({"kind": "val", "epoch": state.epoch, "step": state.step,
                        "minutes": state.clock.spent_s() / 60, **state.last_metrics})
        for k, v in state.last_metrics.items():
            if self.writer is not None and isinstance(v, float) and math.isfinite(v):
                self.writer.add_scalar(f"val/{k}", v, state.step)
        return improved

    def _gather_rng(self) -> Any:
        """Every rank's RNG state (a collective call under DDP: all ranks must make it)."""
        if not self.ctx.enabled:
            return rng_state()
        states: list[Any] = [None] * self.ctx.world_size
        dist.all_gather_object(states, rng_state())
        return states

    def _save(self, state: TrainState, name: str, rng: Any) -> None:
        """Rank 0 writes the training state (atomically)."""
        if self.ctx.is_main:
            save_checkpoint(self.run_dir / name, state.checkpoint(config_to_dict(self.cfg), rng))

    def finish(self, state: TrainState) -> TrainResult:
        """best.pt when no validation wrote one, the final weights, and the ranks' agreement."""
        if self.ctx.is_main:
            if not (self.run_dir / "best.pt").exists():
                self._save(state, "best.pt", rng_state())
            export_safetensors(state.model, self.cfg, self.run_dir / "model.safetensors")
        if self.ctx.enabled:
            check_ranks_agree(state.model, self.run_dir, self.ctx)
        return TrainResult(self.run_dir, state.epoch, state.step, state.best, state.last_metrics, state.stopped_early)
