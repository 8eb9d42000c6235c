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

Warm start (``warm_start.py``): a motion-aware model trained from scratch first spends
``train.warm_start`` of the budget as the single-frame model, then continues from it.

Modules: ``loop`` (``train``: named phases over a ``TrainState``), ``state``, ``schedule`` (sampler,
learning rate, RNG states), ``distributed``, ``validation``, ``warm_start``; the command is ``spacepose.cli.train``.
The flow cache lives with the data (``spacepose.data.flow_cache``).

Resuming (``--resume RUN_DIR``) restores model, optimiser, scheduler, scaler, RNG states and the
position inside the epoch, so the next step is the one an uninterrupted run would have taken.
"""

from spacepose.train.distributed import (
    DistributedContext,
    batch_plan,
    init_distributed,
    parameter_fingerprint,
)
from spacepose.train.loop import run_config, train
from spacepose.train.schedule import EpochSampler, lr_factor, rng_state, set_rng_state
from spacepose.train.state import TrainingError, TrainResult, TrainState
from spacepose.train.validation import validate, validation_metrics
from spacepose.train.warm_start import warm_start_stages

__all__ = [
    "DistributedContext",
    "EpochSampler",
    "TrainResult",
    "TrainState",
    "TrainingError",
    "batch_plan",
    "init_distributed",
    "lr_factor",
    "parameter_fingerprint",
    "rng_state",
    "run_config",
    "set_rng_state",
    "train",
    "validate",
    "validation_metrics",
    "warm_start_stages",
]
