"""Inference latency per stage and throughput, motion-aware (MA) vs single-frame (N-MA).

For each preset (cpu, paper) and batch size (1, 32) it times, on random uint8 triplets and random
weights (speed does not depend on the weights):
  flow       model.compute_flow (both pairs)          MA only
  encoder    the ViT on I_t
  heads      fusion + decoders + deformable fusion    (MA) / the decoder (N-MA)
  decode+pnp heatmap decoding and cv2.solvePnPRansac per frame
and reports ms/frame per stage, frames/s, the MA / N-MA latency ratio (the headline), and achieved
GFLOP/s (FLOPs from spacepose.models.model_summary: matrix products, convolutions, attention) against the machine's measured float32 matmul peak.

    python benchmarks/bench_inference.py [--presets cpu paper] [--batches 1 32] [--repeats 3]
        [--device cpu|cuda] [--amp bf16] [--out benchmarks/results/inference.json]

The recorded results are in benchmarks/results/inference.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch

from spacepose.config import load_config
from spacepose.data.records import Camera
from spacepose.heatmaps import build_codecs
from spacepose.models import build_model, model_summary
from spacepose.pose import solve_pose


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device: torch.device, repeats: int) -> tuple[float, object]:
    """Median seconds of ``repeats`` calls after one warm-up call; returns (seconds, last output)."""
    out = fn()
    sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), out


def matmul_peak_gflops(device: torch.device, dtype: torch.dtype, size: int = 2048, repeats: int = 5) -> float:
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    seconds, _ = timed(lambda: a @ b, device, repeats)
    return 2 * size**3 / seconds / 1e9


def stage_functions(model, cfg, images: torch.Tensor):
    """The model's forward split into stages that can be timed one by one (same maths as forward)."""
    target = images[:, model.target_slot]
    if cfg.model.motion_aware:
        flow = model.compute_flow(images)
        tokens, grid = model.encoder(target)

        def heads():
            pos = model.encoder.position_embedding(grid)
            maps = []
            for index, decoder in enumerate(model.decoders):
                fused = model.fusion[index % len(model.fusion)](tokens, flow[:, index].float(), pos)
                maps.append(decoder(fused, grid))
            return model.deformable_fusion(*maps)

        return {"flow": lambda: model.compute_flow(images), "encoder": lambda: model.encoder(target), "heads": heads}
    tokens, grid = model.encoder(target)
    return {"encoder": lambda: model.encoder(target), "heads": lambda: model.decoder(tokens, grid)}


def decode_and_pnp(cfg, heatmaps: torch.Tensor, keypoints_3d: np.ndarray, camera: Camera) -> None:
    codec, _ = build_codecs(cfg)
    keypoints, confidence = codec.decode(heatmaps.float().cpu())
    for b in range(keypoints.shape[0]):
        solve_pose(keypoints[b], confidence[b], keypoints_3d, camera, cfg.eval)


def bench(preset: str, motion_aware: bool, batch: int, device: torch.device, amp: str, repeats: int) -> dict:
    overrides = ["model.encoder.weights=null", "model.flow.weights=null"]
    if not motion_aware:
        overrides.append("model.motion_aware=false")
    cfg = load_config(preset, overrides)
    torch.manual_seed(0)
    model = build_model(cfg).to(device).eval()
    h, w = cfg.data.input_size
    images = torch.randint(0, 256, (batch, len(cfg.data.window), 3, h, w), dtype=torch.uint8, device=device)
    autocast = (torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" and amp == "bf16"
                else contextlib.nullcontext())
    rng = np.random.default_rng(0)
    keypoints_3d = rng.uniform(-0.5, 0.5, (cfg.num_keypoints, 3))
    camera = Camera(np.array([[300.0, 0, w / 2], [0, 300.0, h / 2], [0, 0, 1]]), np.zeros(0), w, h)
    look_ahead = cfg.data.look_ahead if motion_aware else 0
    result = {"preset": preset, "model": "MA" if motion_aware else "N-MA", "batch": batch,
              # the latency a pose of frame t also waits for: its window's future frames (at 10 Hz)
              "look_ahead_frames": look_ahead, "look_ahead_s_at_10hz": look_ahead / 10.0,
              "stages_ms_per_frame": {}}
    # FLOPs per frame from the model summary (batch 1, deformable convolutions counted by formula);
    # FlopCounterMode's module tracker does not run under inference_mode.
    flops = batch * sum(stage.flops or 0 for stage in model_summary(model, cfg).stages)
    with torch.inference_mode(), autocast:
        total, out = timed(lambda: model(images), device, repeats)
        for name, fn in stage_functions(model, cfg, images).items():
            seconds, _ = timed(fn, device, repeats)
            result["stages_ms_per_frame"][name] = 1000 * seconds / batch
    seconds, _ = timed(lambda: decode_and_pnp(cfg, out["final"], keypoints_3d, camera), device, repeats)
    result["stages_ms_per_frame"]["decode+pnp"] = 1000 * seconds / batch
    result["forward_ms_per_frame"] = 1000 * total / batch
    result["end_to_end_ms_per_frame"] = result["forward_ms_per_frame"] + result["stages_ms_per_frame"]["decode+pnp"]
    result["frames_per_s"] = 1000 / result["end_to_end_ms_per_frame"]
    result["gflops_per_frame"] = flops / batch / 1e9
    result["achieved_gflops_per_s"] = flops / total / 1e9
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 32])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--amp", default="bf16", help="bf16 autocast on CUDA, or none")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    peak_dtype = torch.bfloat16 if device.type == "cuda" and args.amp == "bf16" else torch.float32
    peak = matmul_peak_gflops(device, peak_dtype)
    rows = []
    for preset in args.presets:
        for batch in args.batches:
            pair = {}
            for motion_aware in (True, False):
                row = bench(preset, motion_aware, batch, device, args.amp, args.repeats)
                row["share_of_matmul_peak"] = row["achieved_gflops_per_s"] / peak
                pair[row["model"]] = row
                rows.append(row)
                print(json.dumps(row))
            ratio = pair["MA"]["end_to_end_ms_per_frame"] / pair["N-MA"]["end_to_end_ms_per_frame"]
            print(f"{preset} batch {batch}: MA / N-MA latency ratio {ratio:.2f}")
            pair["MA"]["ma_over_nma"] = ratio
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine()
    record = {"date": str(date.today()), "device": device_name, "threads": args.threads,
              "matmul_peak_gflops": peak, "peak_dtype": str(peak_dtype), "rows": rows}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2))
    print(f"matmul peak {peak:.1f} GFLOP/s ({peak_dtype}) on {device_name}")


if __name__ == "__main__":
    main()
