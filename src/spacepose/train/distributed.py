"""Where a training process sits among the torchrun processes, and the checks that they agree."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist

from spacepose.config import Config, ConfigError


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



def parameter_fingerprint(model: torch.nn.Module) -> str:
    """SHA-256 of every parameter's bytes: equal exactly when the weights are equal.

    Buffers are left out: BatchNorm running statistics are updated locally by each rank's last
    forward pass (DDP broadcasts rank 0's at the start of each forward), and rank 0's are saved.
    """
    digest = hashlib.sha256()
    for name, tensor in model.named_parameters():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def check_ranks_agree(model: torch.nn.Module, run_dir: Path, ctx: DistributedContext) -> None:
    """After DDP training every rank must hold the same weights; rank 0 records the fingerprints."""
    fingerprints: list[str | None] = [None] * ctx.world_size
    dist.all_gather_object(fingerprints, parameter_fingerprint(model))
    if ctx.is_main:
        identical = len(set(fingerprints)) == 1
        (run_dir / "ddp_ranks.json").write_text(json.dumps({"fingerprints": fingerprints, "identical": identical}))
        if not identical:
            print(f"warning: the {ctx.world_size} processes ended with different weights; see {run_dir / 'ddp_ranks.json'}")
    dist.barrier()

