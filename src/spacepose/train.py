"""``spacepose train``: the paper's recipe on one GPU or many, and a CPU preset that learns in minutes.

One process trains on one device. Under ``torchrun --nproc_per_node=N -m spacepose train ...`` each
process joins a DistributedDataParallel group (NCCL on GPUs, gloo on CPUs; multi-node through
torchrun's rendezvous) and reads a DistributedSampler shard. The global batch
``cfg.train.batch_size`` is kept whatever the number of processes: each optimiser step sums
``accumulation`` micro-batches of ``micro_batch`` samples on each of ``world_size`` processes.

Schedule: Adam (the paper) with linear warm-up then cosine decay per optimiser step. Mixed
precision (bf16, or fp16 with a GradScaler) on GPUs. Gradient clipping by global norm.

Run folder (rank 0 writes):
  config.yaml        the resolved config
  last.pt, best.pt   checkpoints (atomic), best by ``cfg.train.best_metric`` on the val split
  model.safetensors  the final weights
  log.jsonl          one JSON record per log step, validation and epoch
  tb/                TensorBoard scalars
  flow_cache/        the frozen flow model's outputs per target crop (with ``train.flow_cache``)
  warm-start/        with ``train.warm_start`` (the cpu preset): the single-frame stage's own run
                     folder; the motion-aware model starts from its best.pt (init_from.json)

Warm start: a motion-aware model trained from scratch (no ImageNet weights) first spends
``train.warm_start`` of the budget as the single-frame model, whose steps cost less than half as
much on a CPU, then continues as the motion-aware model from it (``warm_start_stages``).

Resuming (``--resume RUN_DIR``) restores model, optimiser, scheduler, scaler, RNG states and the
position inside the epoch, so the next step is the one an uninterrupted run would have taken.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler

from spacepose.atomic import atomic_write_text
from spacepose.checkpoint import (
    config_of,
    export_safetensors,
    init_from_checkpoint,
    load_checkpoint,
    numpy_state_as_plain_data,
    numpy_state_from_plain_data,
    save_checkpoint,
)
from spacepose.config import Config, ConfigError, config_to_dict, load_config, save_config
from spacepose.data.records import DataError, Dataset
from spacepose.resources import capped_threads, capped_workers


class TrainingError(RuntimeError):
    """Training cannot go on (a NaN or infinite loss); the last good checkpoint is kept."""


# ----------------------------------------------------------------------------------------------
# Distributed set-up


@dataclass(frozen=True)
class DistributedContext:
    """Where this process sits: rank among world_size processes, its device, and whether DDP is on."""

    rank: int
    local_rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | None = None) -> DistributedContext:
    """Join the process group that torchrun describes in the environment, or run alone."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda asked for, but torch sees no CUDA device")
        torch.cuda.set_device(local_rank)
        torch_device = torch.device("cuda", local_rank)
    else:
        torch_device = torch.device("cpu")
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch_device.type == "cuda" else "gloo")
    return DistributedContext(rank, local_rank, world_size, torch_device)


def batch_plan(cfg: Config, world_size: int) -> tuple[int, int]:
    """(micro_batch per process, accumulation steps) keeping the global batch size exact."""
    global_batch = cfg.train.batch_size
    micro = cfg.train.micro_batch or max(1, global_batch // world_size)
    if global_batch % (micro * world_size):
        raise ConfigError(
            f"train.batch_size = {global_batch} is not a multiple of micro_batch ({micro}) x processes ({world_size})"
        )
    return micro, global_batch // (micro * world_size)


# ----------------------------------------------------------------------------------------------
# Reproducible sampling that can restart mid-epoch


class EpochSampler(Sampler[int]):
    """A permutation of the dataset per epoch, seeded by (seed, epoch), sharded across ranks.

    Like DistributedSampler (padding by repetition so every rank gets the same count), plus
    ``start``: the number of this rank's samples already consumed in the epoch, so a resumed run
    continues at the same sample.
    """

    def __init__(self, size: int, seed: int, rank: int = 0, world_size: int = 1, shuffle: bool = True):
        self.size = size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.shuffle = shuffle
        self.epoch = 0
        self.start = 0
        self.per_rank = math.ceil(size / world_size)

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch = epoch
        self.start = start

    def indices(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
            order = torch.randperm(self.size, generator=g).tolist()
        else:
            order = list(range(self.size))
        total = self.per_rank * self.world_size
        order = (order * math.ceil(total / max(1, len(order))))[:total]
        return order[self.rank : total : self.world_size]

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices()[self.start :])

    def __len__(self) -> int:
        return self.per_rank - self.start


# ----------------------------------------------------------------------------------------------
# Schedule and RNG state

BUDGET_TRAIN_SHARE = 0.97  # of train.max_minutes spent on optimiser steps; the rest validates and saves


def budget_progress(elapsed_s: float, budget_s: float) -> float:
    """Fraction of a time budget spent, in [0, 1]."""
    return min(1.0, max(0.0, elapsed_s / budget_s))


def lr_factor(step: int, total_steps: int, warmup_steps: int, min_ratio: float, progress: float | None = None) -> float:
    """Linear warm-up from ~0 to 1 over ``warmup_steps``, then cosine from 1 to ``min_ratio``.

    The cosine runs over the steps after warm-up, or over ``progress`` in [0, 1] when given (a
    run with a time budget anneals over its wall time, so it ends annealed whatever the pace).
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    if progress is None:
        span = max(1, total_steps - warmup_steps)
        progress = min(1.0, (step - warmup_steps) / span)
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def rng_state() -> dict[str, Any]:
    """Every RNG's state as tensors and plain data (checkpoints load with ``weights_only=True``)."""
    state = {"python": random.getstate(), "numpy": numpy_state_as_plain_data(np.random.get_state()),
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(numpy_state_from_plain_data(state["numpy"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# ----------------------------------------------------------------------------------------------
# Flow cache


class FlowCache:
    """The frozen flow model's output per training target, computed once on the un-augmented crop.

    Stored as float16 in a memory-mapped file ``flow_cache/flow.f16`` of shape (targets, 2, 2, H, W)
    with a ``filled`` flag per target, so it survives resumes and is shared by the processes of a
    node. Under geometric augmentation the cached field is warped into the augmented crop
    (``warp_to``): the flow between two frames seen through the same affine S is
    ``f_aug(x) = L f_base(S^-1 x)`` with L the linear part of S.
    """

    def __init__(self, folder: Path, num_targets: int, input_size: tuple[int, int]):
        folder.mkdir(parents=True, exist_ok=True)
        h, w = input_size
        shape = (num_targets, 2, 2, h, w)
        data_path, flag_path = folder / "flow.f16", folder / "filled.u8"
        mode = "r+" if data_path.exists() and flag_path.exists() else "w+"
        self.data = np.memmap(data_path, dtype=np.float16, mode=mode, shape=shape)
        self.filled = np.memmap(flag_path, dtype=np.uint8, mode=mode, shape=(num_targets,))

    def missing(self) -> np.ndarray:
        return np.flatnonzero(self.filled == 0)

    def store(self, indices: np.ndarray, flow: torch.Tensor) -> None:
        self.data[indices] = flow.detach().float().cpu().numpy().astype(np.float16)
        self.filled[indices] = 1

    def flush(self) -> None:
        self.data.flush()
        self.filled.flush()

    def fetch(self, indices: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(np.asarray(self.data[indices.numpy()], dtype=np.float32))


def warp_cached_flow(flow: torch.Tensor, base_affine: torch.Tensor, aug_affine: torch.Tensor) -> torch.Tensor:
    """Move flow fields from the base crop into the augmented crop of the same frames.

    flow: (B, 2, 2, H, W) crop px of the base crop; base_affine, aug_affine: (B, 2, 3) full image
    -> crop px. Returns (B, 2, 2, H, W) in the augmented crop (zero where the base crop saw nothing).
    """
    b, pairs, _, h, w = flow.shape
    def full(a: torch.Tensor) -> torch.Tensor:
        bottom = torch.tensor([0.0, 0.0, 1.0], dtype=a.dtype).expand(a.shape[0], 1, 3)
        return torch.cat([a, bottom], dim=1)

    rel = full(aug_affine.double()) @ torch.linalg.inv(full(base_affine.double()))  # base crop -> aug crop
    inv = torch.linalg.inv(rel)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    grid = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(1, -1, 3)  # aug crop pixels
    src = (grid @ inv.transpose(1, 2))[..., :2]  # where each aug pixel was in the base crop
    # grid_sample with align_corners=True maps -1..1 onto pixel centres 0..W-1 (OpenCV convention).
    norm = torch.stack([src[..., 0] / (w - 1) * 2 - 1, src[..., 1] / (h - 1) * 2 - 1], dim=-1)
    norm = norm.reshape(b, h, w, 2).float()
    sampled = torch.nn.functional.grid_sample(
        flow.reshape(b, pairs * 2, h, w), norm, mode="bilinear", padding_mode="zeros", align_corners=True
    ).reshape(b, pairs, 2, h, w)
    linear = rel[:, :2, :2].float()  # vectors transform by the linear part of base -> aug
    return torch.einsum("bij,bpjhw->bpihw", linear, sampled)


# ----------------------------------------------------------------------------------------------
# Validation


@torch.inference_mode()
def validate(model: torch.nn.Module, loader: DataLoader, cfg: Config, dataset: Dataset, split: str,
             device: torch.device, poses: bool = True, distributed: bool = False) -> dict[str, float]:
    """PCK@1/5/10 (ground-truth box normalisation) and, when ``poses``, E_t, E_q and E_P on a split.

    One view per crop whatever ``eval.test_rotations`` says: validation only ranks checkpoints, and
    averaging turns would multiply its cost (``spacepose evaluate`` reports the averaged figures).
    ``distributed``: ``loader`` holds this rank's shard (``validation_shard``); every rank predicts
    its shard, the predictions are gathered, and every rank computes the same metrics over the
    whole split, so no rank waits in a collective while another validates.
    """
    from spacepose.evaluate import predict_loader
    from spacepose.predict import concatenate_predictions, with_test_rotations
    from spacepose import metrics

    was_training = model.training
    model.eval()
    if distributed:
        # BatchNorm statistics are updated by each rank's own last forward pass: validate the model
        # rank 0 saves, on every rank.
        for buffer in model.buffers():
            dist.broadcast(buffer, src=0)
    cfg = with_test_rotations(cfg, 1)
    result = predict_loader(model, loader, cfg, dataset, split, device, solve_poses=poses, progress=False)
    model.train(was_training)
    if distributed:
        shards: list[Any] = [None] * dist.get_world_size()
        dist.all_gather_object(shards, result)
        result = concatenate_predictions(shards)
    return metrics.summary_metrics(result, dataset)


def validation_shard(samples: torch.utils.data.Dataset, ctx: DistributedContext) -> torch.utils.data.Dataset:
    """This rank's part of the validation samples: every world_size-th one from its rank (no padding,
    so the gathered shards are the split exactly once)."""
    if not ctx.enabled:
        return samples
    return torch.utils.data.Subset(samples, list(range(ctx.rank, len(samples), ctx.world_size)))


def _metric_improves(name: str, value: float, best: float | None) -> bool:
    if best is None:
        return math.isfinite(value)
    lower_is_better = name.startswith("e_") or "err" in name or name.startswith("speed")
    return value < best if lower_is_better else value > best


# ----------------------------------------------------------------------------------------------
# The loop


@dataclass
class TrainResult:
    run_dir: Path
    epochs: int
    steps: int
    best_metric: float | None
    last_metrics: dict[str, float]
    stopped_early: bool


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
    from spacepose.progress import progress_bar

    from spacepose.data.cache import CachedTriplets, MaterializedSamples
    from spacepose.data.samples import TripletDataset
    from spacepose.models import build_model, heatmap_loss

    run_dir = Path(run_dir)
    if cfg.train.warm_start > 0 and cfg.model.motion_aware and not cfg.train.init_from:
        cfg = _single_frame_warm_start(cfg, dataset, run_dir, resume, device, progress, train_split, val_split)
    if resume and not (run_dir / "last.pt").exists() and (run_dir / WARM_START_DIR).exists():
        resume = False  # the motion-aware stage after a warm start had not begun: it starts now
    cfg = _run_config(cfg)
    ctx = init_distributed(device)
    if cfg.train.threads > 0:
        torch.set_num_threads(capped_threads(cfg.train.threads))
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")
    seed_everything(cfg.train.seed + ctx.rank)

    oracle = cfg.model.motion_aware and cfg.model.flow.model == "oracle"
    if cfg.data.cache and oracle:
        raise ConfigError("data.cache = true does not carry the oracle flow; add data.cache=false for model.flow.model=oracle")
    if cfg.data.cache and cfg.train.flow_cache and cfg.model.motion_aware:
        raise ConfigError("data.cache = true computes the flow of each augmented batch; add train.flow_cache=false")
    train_set = TripletDataset(dataset, train_split, cfg, train=True, with_flow=oracle)
    if len(train_set) == 0:
        raise DataError(f"{dataset.root}: split '{train_split}' yields no training triplets")
    micro, accumulation = batch_plan(cfg, ctx.world_size)
    sampler = EpochSampler(len(train_set), cfg.train.seed, ctx.rank, ctx.world_size)
    loader_kwargs = dict(num_workers=cfg.data.workers, pin_memory=ctx.device.type == "cuda",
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

    model = build_model(cfg)
    if cfg.train.init_from and not resume:
        report = init_from_checkpoint(model, Path(cfg.train.init_from))
        if ctx.is_main:
            atomic_write_text(run_dir / "init_from.json", json.dumps({"checkpoint": cfg.train.init_from, **report}, indent=1))
            print(f"train.init_from: {len(report['loaded'])} tensors from {cfg.train.init_from}, "
                  f"{len(report['missing'])} left at their initialisation (see {run_dir / 'init_from.json'})")
    model = model.to(ctx.device)
    if ctx.enabled and ctx.device.type == "cuda":
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    steps_per_epoch = max(1, len(sampler) // (micro * accumulation))
    # With train.max_minutes the cosine follows the wall time spent (time_spent_s before this
    # process plus this process's time), and training stops when the budget is spent.
    budget_s = cfg.train.max_minutes * 60
    # train.steps fixes the run's length in optimiser steps (the demo's plans); else train.epochs do.
    total_steps = cfg.train.steps if cfg.train.steps > 0 else steps_per_epoch * cfg.train.epochs
    total_epochs = math.ceil(total_steps / steps_per_epoch)
    schedule = {"total_steps": total_steps, "time_spent_s": 0.0}
    clock = {"start": time.monotonic()}

    def spent_s() -> float:
        return schedule["time_spent_s"] + time.monotonic() - clock["start"]

    def factor(s: int) -> float:
        progress = budget_progress(spent_s(), budget_s) if budget_s > 0 else None
        return lr_factor(s, schedule["total_steps"], cfg.train.warmup_steps, cfg.train.min_lr_ratio, progress)

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    use_scaler = ctx.device.type == "cuda" and cfg.train.amp == "fp16"
    scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)

    epoch, step, batch_in_epoch, best = 0, 0, 0, None
    if resume:
        state = load_checkpoint(run_dir / "last.pt")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        scaler.load_state_dict(state["scaler"])
        set_rng_state(state["rng"][ctx.rank] if isinstance(state["rng"], list) else state["rng"])
        epoch, step, batch_in_epoch = state["epoch"], state["step"], state["batch_in_epoch"]
        best = state.get("best")
        schedule.update(state["schedule"])
        clock["start"] = time.monotonic()
    ddp_model = model
    if ctx.enabled:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ctx.local_rank] if ctx.device.type == "cuda" else None
        )

    flow_cache = None
    if cfg.train.flow_cache and cfg.model.motion_aware and cfg.model.flow.model != "oracle":
        flow_cache = _fill_flow_cache(model, cfg, dataset, train_split, run_dir, ctx, progress)
    base_set = TripletDataset(dataset, train_split, cfg, train=False) if flow_cache is not None else None

    writer = None
    if ctx.is_main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"))
    log = JsonlLog(run_dir / "log.jsonl" if ctx.is_main else None)
    last_metrics: dict[str, float] = {}
    stopped_early = False
    model.train()

    def gather_rng() -> Any:
        """Every rank's RNG state (a collective call under DDP: all ranks must make it)."""
        if not ctx.enabled:
            return rng_state()
        states: list[Any] = [None] * ctx.world_size
        dist.all_gather_object(states, rng_state())
        return states

    def checkpoint(path_name: str, metrics: dict[str, float], rng: Any) -> None:
        """Rank 0 writes the training state; ``rng`` from gather_rng()."""
        if ctx.is_main:
            save_checkpoint(run_dir / path_name, {
                "model": model.state_dict(), "config": config_to_dict(cfg), "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(), "scaler": scaler.state_dict(),
                "rng": rng, "epoch": epoch, "step": step,
                "batch_in_epoch": batch_in_epoch, "best": best, "metrics": metrics,
                "schedule": {**schedule, "time_spent_s": spent_s()},
            })

    try:
        while step < total_steps:
            sampler.set_epoch(epoch, start=batch_in_epoch * micro * accumulation)
            # Augmentation drawn from (seed, epoch, sample index) alone: a resumed run sees the same.
            epoch_seed = cfg.train.seed * 100003 + epoch
            if cached is not None:
                batches = cached.batches(list(sampler), micro, epoch_seed,
                                         first_batch=batch_in_epoch * accumulation, device=ctx.device)
            else:
                train_set.set_epoch_seed(epoch_seed)
                loader = DataLoader(
                    train_set, batch_size=micro, sampler=sampler, drop_last=True,
                    generator=torch.Generator().manual_seed(cfg.train.seed * 7919 + epoch),
                    **loader_kwargs,
                )
                batches = iter(loader)
            steps_left = min((len(sampler) // micro) // accumulation, total_steps - step)
            bar = progress_bar(total=steps_per_epoch, initial=batch_in_epoch, desc=f"epoch {epoch + 1}/{total_epochs}",
                               enabled=progress and ctx.is_main, leave=False)
            wait_time = compute_time = 0.0
            for _ in range(steps_left):
                terms_sum: dict[str, float] = {}
                t0 = time.perf_counter()
                for micro_step in range(accumulation):
                    t_wait = time.perf_counter()
                    batch = next(batches)
                    wait_time += time.perf_counter() - t_wait
                    batch = _to_device(batch, ctx.device)
                    flow = None
                    if flow_cache is not None:
                        flow = _cached_flow_for(batch, flow_cache, base_set, train_set).to(ctx.device)
                    elif oracle:
                        flow = batch["flow"]
                    sync = micro_step == accumulation - 1
                    context = ddp_model.no_sync() if (ctx.enabled and not sync) else contextlib.nullcontext()
                    with context:
                        with _autocast(cfg, ctx.device):
                            outputs = ddp_model(batch["images"], flow=flow) if flow is not None else ddp_model(batch["images"])
                        loss, terms = heatmap_loss(outputs, batch["heatmaps"], batch["weights"], cfg.loss)
                        if not torch.isfinite(loss):
                            raise TrainingError(
                                f"loss became {loss.item()} at epoch {epoch + 1}, step {step}; "
                                f"the last good checkpoint is {run_dir / 'last.pt'}. Lower train.lr or check the data."
                            )
                        scaler.scale(loss / accumulation).backward()
                    for k, v in terms.items():
                        terms_sum[k] = terms_sum.get(k, 0.0) + float(v) / accumulation
                    terms_sum["loss"] = terms_sum.get("loss", 0.0) + float(loss.detach()) / accumulation
                if cfg.train.grad_clip > 0:
                    scaler.unscale_(optimizer)
                    grad_norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.train.grad_clip))
                else:
                    grad_norm = float("nan")
                scaler.step(optimizer)
                scaler.update()
                optimizer.zero_grad(set_to_none=True)
                scheduler.step()
                step += 1
                batch_in_epoch += 1
                compute_time += time.perf_counter() - t0
                samples_per_s = micro * accumulation * ctx.world_size * batch_in_epoch / max(1e-9, compute_time)
                bar.set_postfix(loss=f"{terms_sum['loss']:.2e}", sps=f"{samples_per_s:.1f}")
                bar.update(1)
                if ctx.is_main and (step % cfg.train.log_every == 0 or step == 1):
                    record = {"kind": "step", "epoch": epoch, "step": step, "lr": scheduler.get_last_lr()[0],
                              "grad_norm": grad_norm, "samples_per_s": samples_per_s,
                              "data_wait_share": wait_time / max(1e-9, compute_time),
                              "minutes": spent_s() / 60, **terms_sum}
                    log.write(record)
                    for k, v in record.items():
                        if k not in ("kind", "epoch", "step") and isinstance(v, float) and math.isfinite(v):
                            writer.add_scalar(f"train/{k}", v, step)
                # Stop a little early so the final validation and checkpoint fit in the budget.
                out_of_time = budget_s > 0 and spent_s() > budget_s * BUDGET_TRAIN_SHARE
                if (max_steps is not None and step >= max_steps) or out_of_time:
                    stopped_early = True
                    break
            bar.close()
            finished = step >= total_steps
            epoch_done = batch_in_epoch >= steps_per_epoch
            if not stopped_early and epoch_done:
                epoch += 1
                batch_in_epoch = 0
            at_val_epoch = epoch_done and epoch % cfg.train.val_every == 0
            if val_loader is not None and (stopped_early or finished or at_val_epoch):
                last_metrics = validate(model, val_loader, cfg, dataset, val_split, ctx.device, distributed=ctx.enabled)
                model.train()
                value = last_metrics.get(cfg.train.best_metric, float("nan"))
                if cfg.train.best_metric not in last_metrics:
                    raise ConfigError(
                        f"train.best_metric = {cfg.train.best_metric!r}; validation reports {', '.join(last_metrics)}"
                    )
                improved = _metric_improves(cfg.train.best_metric, value, best)
                if improved:
                    best = value
                record = {"kind": "val", "epoch": epoch, "step": step,
                          "minutes": spent_s() / 60, **last_metrics}
                log.write(record)
                for k, v in last_metrics.items():
                    if writer is not None and isinstance(v, float) and math.isfinite(v):
                        writer.add_scalar(f"val/{k}", v, step)
                if improved:
                    checkpoint("best.pt", last_metrics, rng_state())
            checkpoint("last.pt", last_metrics, gather_rng())
            if stopped_early:
                break
    finally:
        log.close()
        if writer is not None:
            writer.close()
    if ctx.is_main:
        if not (run_dir / "best.pt").exists():
            checkpoint("best.pt", last_metrics, rng_state())
        export_safetensors(model, cfg, run_dir / "model.safetensors")
    if ctx.enabled:
        _check_ranks_agree(model, run_dir, ctx)
    return TrainResult(run_dir, epoch, step, best, last_metrics, stopped_early)


def _run_config(cfg: Config) -> Config:
    """The config a run records and uses: the encoder's input normalisation resolved from its
    weights (saved in config.yaml and every checkpoint) and data.workers capped by the usable cores."""
    from spacepose.models.encoder import resolve_normalization

    cfg = copy.deepcopy(cfg)
    cfg.model.encoder = resolve_normalization(cfg.model.encoder)
    cfg.data.workers = capped_workers(cfg.data.workers)
    return cfg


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


def _single_frame_warm_start(cfg: Config, dataset: Dataset, run_dir: Path, resume: bool, device: str | None,
                             progress: bool, train_split: str, val_split: str | None) -> Config:
    """Train (or finish, or reuse) the single-frame stage in ``run_dir/warm-start``; returns the
    motion-aware stage's config."""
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
        train(single, dataset, warm_dir, resume=continuing, device=device, progress=progress,
              train_split=train_split, val_split=val_split)
        spent = None if continuing else (time.monotonic() - start) / 60
    _, motion = warm_start_stages(cfg, warm_dir / "best.pt", spent)
    return motion


def parameter_fingerprint(model: torch.nn.Module) -> str:
    """SHA-256 of every parameter's bytes: equal exactly when the weights are equal.

    Buffers are left out: BatchNorm running statistics are updated locally by each rank's last
    forward pass (DDP broadcasts rank 0's at the start of each forward), and rank 0's are saved.
    """
    import hashlib

    digest = hashlib.sha256()
    for name, tensor in model.named_parameters():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _check_ranks_agree(model: torch.nn.Module, run_dir: Path, ctx: DistributedContext) -> None:
    """After DDP training every rank must hold the same weights; rank 0 records the fingerprints."""
    fingerprints: list[str | None] = [None] * ctx.world_size
    dist.all_gather_object(fingerprints, parameter_fingerprint(model))
    if ctx.is_main:
        identical = len(set(fingerprints)) == 1
        (run_dir / "ddp_ranks.json").write_text(json.dumps({"fingerprints": fingerprints, "identical": identical}))
        if not identical:
            print(f"warning: the {ctx.world_size} processes ended with different weights; see {run_dir / 'ddp_ranks.json'}")
    dist.barrier()


def _fill_flow_cache(model, cfg: Config, dataset: Dataset, split: str, run_dir: Path,
                     ctx: DistributedContext, progress: bool) -> FlowCache:
    """Compute the frozen flow of every training target once (each rank a shard), on base crops."""
    from spacepose.progress import progress_bar

    from spacepose.data.samples import TripletDataset

    base_set = TripletDataset(dataset, split, cfg, train=False)
    cache = FlowCache(run_dir / "flow_cache", len(base_set), cfg.data.input_size)
    todo = cache.missing()
    todo = todo[ctx.rank :: ctx.world_size]
    if len(todo):
        subset = torch.utils.data.Subset(base_set, todo.tolist())
        loader = DataLoader(subset, batch_size=cfg.eval.batch_size, num_workers=cfg.data.workers, shuffle=False)
        offset = 0
        for batch in progress_bar(loader, desc="flow cache", enabled=progress and ctx.is_main, leave=False):
            flow = model.compute_flow(batch["images"].to(ctx.device))
            n = flow.shape[0]
            cache.store(todo[offset : offset + n], flow)
            offset += n
        cache.flush()
    if ctx.enabled:
        dist.barrier()
    return cache


def _cached_flow_for(batch: dict[str, torch.Tensor], cache: FlowCache, base_set, train_set) -> torch.Tensor:
    """Cached flows for a batch, warped from the base crops into the batch's augmented crops."""
    indices = batch["sample_index"].cpu()
    flow = cache.fetch(indices)
    base_affine = torch.stack([torch.as_tensor(base_set.base_affine(int(i))) for i in indices])
    return warp_cached_flow(flow, base_affine, batch["affine"].cpu())


# ----------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="cpu", help="preset name (cpu, paper, n-ma, fe) or a YAML file")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. train.epochs=5")
    parser.add_argument("--data", type=Path, help="dataset folder (neutral, SPADES-RGB or SPARK-2024 layout)")
    parser.add_argument("--format", default="auto", help="dataset format: auto, neutral, spades, spark")
    parser.add_argument("--camera", type=Path, help="camera.json overriding the dataset's")
    parser.add_argument("--points", type=Path, help="points.json with the 3D keypoints")
    parser.add_argument("--splits", type=Path, help="folder of split lists ({train,val,test}.txt)")
    parser.add_argument("--out", type=Path, help="run folder to create")
    parser.add_argument("--resume", type=Path, help="run folder to continue exactly where it stopped")
    parser.add_argument("--device", help="cpu or cuda (default: cuda when available)")
    parser.add_argument("--train-split", default="train")
    parser.add_argument("--val-split", default="val")
    parser.add_argument("--no-progress", action="store_true")


DATA_RECORD = "data.json"  # in the run folder: what --data and its options were, for --resume


def _data_arguments(args: argparse.Namespace) -> dict[str, str | None]:
    """The dataset options of a ``spacepose train`` command line, paths made absolute."""
    def absolute(path: Path | None) -> str | None:
        return None if path is None else str(Path(path).resolve())

    return {"data": absolute(args.data), "format": args.format, "camera": absolute(args.camera),
            "points": absolute(args.points), "splits": absolute(args.splits)}


def _resume_data(args: argparse.Namespace, run_dir: Path) -> None:
    """Fill ``args``' dataset options from the run folder's record; a --data given anyway must
    name the same folder (ConfigError otherwise)."""
    path = run_dir / DATA_RECORD
    if not path.exists():
        if args.data is None:
            raise DataError(f"--resume {run_dir}: the run folder has no {DATA_RECORD} (a run of an older spacepose); "
                            "give its --data PATH")
        return
    try:
        recorded = json.loads(path.read_text())
    except ValueError as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if args.data is not None and Path(args.data).resolve() != Path(recorded["data"]):
        raise ConfigError(f"--resume {run_dir} trained on {recorded['data']}; --data {args.data} is another folder "
                          "(leave --data out to continue on the run's own data)")
    args.data = Path(recorded["data"])
    args.format = recorded.get("format", args.format)
    for key in ("camera", "points", "splits"):
        if getattr(args, key) is None and recorded.get(key):
            setattr(args, key, Path(recorded[key]))


def run(args: argparse.Namespace) -> int:
    from spacepose.data import load_dataset

    if args.resume is not None:
        _resume_data(args, args.resume)
        if (args.resume / "last.pt").exists():
            state = load_checkpoint(args.resume / "last.pt")
            cfg = config_of(state, args.resume / "last.pt")
        elif (args.resume / WARM_START_DIR / "last.pt").exists() and (args.resume / "config.yaml").exists():
            cfg = load_config(str(args.resume / "config.yaml"))  # stopped during the warm start
        else:
            raise DataError(f"--resume {args.resume}: no last.pt there to resume from")
        run_dir = args.resume
        if args.overrides:
            raise ConfigError("--resume continues the saved config; overrides are not allowed")
    else:
        cfg = load_config(args.config, args.overrides)
        if args.out is None:
            raise ConfigError("--out RUN_DIR is required (or --resume RUN_DIR)")
        run_dir = args.out
        if (run_dir / "last.pt").exists() or (run_dir / WARM_START_DIR / "last.pt").exists():
            raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    if args.data is None:
        raise DataError("--data PATH is required")
    if not args.data.exists():
        raise DataError(f"--data {args.data} does not exist")
    dataset = load_dataset(args.data, format=args.format, camera=args.camera, points=args.points, splits=args.splits)
    if dataset.num_keypoints != cfg.num_keypoints:
        raise ConfigError(
            f"the dataset has {dataset.num_keypoints} keypoints but num_keypoints = {cfg.num_keypoints}; "
            f"add num_keypoints={dataset.num_keypoints}"
        )
    val_split = args.val_split if args.val_split in dataset.splits else None
    if args.resume is None and int(os.environ.get("RANK", "0")) == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / DATA_RECORD, json.dumps(_data_arguments(args), indent=1))
    result = train(cfg, dataset, run_dir, resume=args.resume is not None, device=args.device,
                   progress=not args.no_progress, train_split=args.train_split, val_split=val_split)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"run_dir": str(result.run_dir), "epochs": result.epochs, "steps": result.steps,
                          "best": result.best_metric, "val": result.last_metrics}, indent=2))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0
