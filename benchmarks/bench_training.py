"""Training throughput of a preset: optimiser steps on random triplets, with the flow live or cached.

Measures, for ``--steps`` Adam steps at ``--batch`` (random uint8 triplets and random targets, so
the data loader is out of the measurement; benchmarks/bench_loader.py measures it):
  samples/s with the frozen flow model run every step (as without train.flow_cache),
  samples/s with the flow given (as with train.flow_cache: the cache lookup is excluded),
  the share of a live step spent in the flow model, and peak memory.

    python benchmarks/bench_training.py --preset cpu --batch 32 --steps 20            # this machine
    python benchmarks/bench_training.py --preset paper --batch 128 --steps 50 --device cuda --amp bf16
                                                                                       # the GPU check

The recorded results are in benchmarks/results/training.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import resource
import time
from datetime import date
from pathlib import Path

import torch

from spacepose.config import load_config
from spacepose.models import build_model, heatmap_loss


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def run_steps(model, optimizer, cfg, images, targets, weights, flow, steps: int, device, amp: str) -> float:
    """Seconds per optimiser step (median over ``steps`` after two warm-up steps)."""
    autocast = (torch.autocast("cuda", dtype=torch.bfloat16 if amp == "bf16" else torch.float16)
                if device.type == "cuda" and amp != "none" else contextlib.nullcontext())
    times = []
    for i in range(steps + 2):
        sync(device)
        start = time.perf_counter()
        with autocast:
            outputs = model(images, flow=flow) if flow is not None else model(images)
        loss, _ = heatmap_loss(outputs, targets, weights, cfg.loss)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        sync(device)
        if i >= 2:
            times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--amp", default="bf16", choices=["bf16", "fp16", "none"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. model.motion_aware=false")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = load_config(args.preset, ["model.encoder.weights=null", "model.flow.weights=null", *args.overrides])
    torch.manual_seed(0)
    model = build_model(cfg).to(device).train()
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.train.lr)
    h, w = cfg.data.input_size
    hh, ww = cfg.heatmap_size
    images = torch.randint(0, 256, (args.batch, 3, 3, h, w), dtype=torch.uint8, device=device)
    targets = torch.rand(args.batch, 3, cfg.num_keypoints, hh, ww, device=device)
    weights = torch.ones(args.batch, 3, cfg.num_keypoints, device=device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    record = {"date": str(date.today()), "preset": args.preset, "overrides": args.overrides, "batch": args.batch,
              "steps": args.steps, "amp": args.amp if device.type == "cuda" else "none", "threads": args.threads,
              "device": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine(),
              "motion_aware": cfg.model.motion_aware}
    live = run_steps(model, optimizer, cfg, images, targets, weights, None, args.steps, device, args.amp)
    record["samples_per_s_live_flow"] = args.batch / live
    if cfg.model.motion_aware:
        with torch.no_grad():
            flow = model.compute_flow(images)
            times = []
            for _ in range(max(3, args.steps // 4)):
                sync(device)
                start = time.perf_counter()
                model.compute_flow(images)
                sync(device)
                times.append(time.perf_counter() - start)
        flow_s = sorted(times)[len(times) // 2]
        cached = run_steps(model, optimizer, cfg, images, targets, weights, flow, args.steps, device, args.amp)
        record["samples_per_s_cached_flow"] = args.batch / cached
        record["flow_share_of_live_step"] = flow_s / live
    if device.type == "cuda":
        record["peak_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
    else:
        record["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps(record, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "a") as handle:
            handle.write(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
