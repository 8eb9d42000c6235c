"""The paper preset end to end on one machine: generate, train, validate, evaluate, export, time.

What ``benchmarks/gpu_check.sh`` runs the first time a GPU is at hand, in one process so that
peak memory can be read per stage:

1. data: a small synthetic dataset from ``spacepose generate`` (30 sequences x 240 frames at
   512x384; 21 / 4 / 5 train / val / test), or, where the renderer cannot start (no EGL), plain
   frames written here (smooth noise with the keypoints drawn in): speed and memory do not depend
   on the pixels;
2. train: ``spacepose train --config paper`` for ``--steps`` optimiser steps (200) at the paper's
   batch of 128 in bf16, ViT-B/16 + RAFT-Large, the final step validating and keeping best.pt.
   ENCODER_WEIGHTS and FLOW_WEIGHTS set the weights as model.encoder.weights and
   model.flow.weights take them (files, or ``hub:vit_base_patch16_224.augreg_in21k_ft_in1k`` and
   ``hub`` where the hubs can be reached); without them the weights are random: the numbers are
   then speed and memory only, and the accuracy means nothing;
3. evaluate: ``spacepose evaluate`` of best.pt on the test split;
4. export: ``spacepose export`` to ONNX (checked against PyTorch by the command itself) and an
   evaluation of the ONNX file on a few test frames; skipped with a note when onnx/onnxruntime are
   not installed;
5. latency: the trained network's forward at batch 1 and 32 (bf16 autocast on a GPU).

Everything is written to ``--out`` (``gpu_check.json``: the device, versions, per stage its wall
time and peak GPU memory, training samples/s from the run's log, the evaluation's metrics and
frames/s, latencies; the run folders beside it). ``--cpu-smoke`` runs the same stages on the CPU
at a tiny size (3 sequences of 8 frames at 160x128, a one-layer ViT, RAFT-Large with 1 update,
2 steps at batch 2, a few frames evaluated) in well under a minute, so the script itself can be checked anywhere.

    python benchmarks/gpu_paper.py --out benchmarks/results/gpu            # on a GPU machine
    python benchmarks/gpu_paper.py --out /tmp/gpu-smoke --cpu-smoke        # anywhere, < 1 min
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch

from spacepose.cli import main as spacepose
from spacepose.config import load_config

# Sizes of the two modes: the data, the training steps, the frames evaluated (None: the whole test
# split; the ONNX evaluation takes onnx_frames) and the timed batches with their repeats.
SMOKE = {"sequences": 3, "frames": 8, "size": "160x128", "splits": "34/33/33", "steps": 2, "eval_frames": 4,
         "onnx_frames": 2, "batches": (1, 2), "repeats": 2}
FULL = {"sequences": 30, "frames": 240, "size": "512x384", "splits": "70/15/15", "steps": 200, "eval_frames": None,
        "onnx_frames": 32, "batches": (1, 32), "repeats": 10}
# The paper preset shrunk to run on a CPU in seconds; every stage and code path stays the same.
SMOKE_OVERRIDES = [
    "data.input_size=[128,128]", "model.encoder.embed_dim=96", "model.encoder.depth=1",
    "model.flow.num_flow_updates=1", "model.head.deconv_channels=32", "model.head.fusion_channels=16",
    "train.batch_size=2", "eval.batch_size=2", "data.workers=0",
]


def peak_gb(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


@contextlib.contextmanager
def stage(record: dict, name: str, device: torch.device):
    """Time a stage and record its wall seconds and peak GPU memory under ``record[name]``."""
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    start = time.perf_counter()
    entry = record.setdefault(name, {})
    yield entry
    entry["seconds"] = time.perf_counter() - start
    entry["peak_memory_gb"] = peak_gb(device)
    print(f"gpu_paper: {name} done in {entry['seconds']:.1f} s", flush=True)


def run_spacepose(*argv: str) -> None:
    """One spacepose command in this process; RuntimeError naming it when it fails."""
    status = spacepose([str(a) for a in argv])
    if status:
        raise RuntimeError(f"spacepose {' '.join(map(str, argv))} exited with {status}")


def generate_data(out: Path, size: dict) -> str:
    """A synthetic dataset in ``out``: the generator's when it runs here, else plain frames."""
    command = [sys.executable, "-m", "spacepose", "generate", "--out", str(out), "--sequences", str(size["sequences"]),
               "--frames", str(size["frames"]), "--size", size["size"], "--shares", size["splits"], "--seed", "0",
               "--no-progress"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode == 0:
        return "spacepose generate"
    reason = (result.stderr.strip().splitlines() or ["no message"])[-1]
    write_plain_dataset(out / "plain", size)
    return f"plain frames (the generator did not run: {reason})"


def write_plain_dataset(root: Path, size: dict) -> None:
    """A neutral-format dataset of smooth noise frames with 8 box corners drawn in, at 10 Hz."""
    import cv2

    from spacepose.data.neutral import (
        write_camera_json,
        write_dataset_json,
        write_points_json,
        write_split_lists,
        write_table_csv,
    )
    from spacepose.data.records import Camera, Frame
    from spacepose.geometry import bounding_box, project_points, quat_from_axis_angle

    width, height = (int(v) for v in size["size"].split("x"))
    K = np.array([[1.2 * width, 0, width / 2], [0, 1.2 * width, height / 2], [0, 0, 1.0]])
    camera = Camera(K, np.zeros(5), width, height)
    points = 0.6 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    rng = np.random.default_rng(0)
    names = [f"GT{i:03d}" for i in range(size["sequences"])]
    shares = [int(s) for s in size["splits"].split("/")]
    bounds = np.cumsum([0] + [max(1, round(len(names) * s / sum(shares))) for s in shares])
    splits = {split: names[bounds[i]:bounds[i + 1]] for i, split in enumerate(("train", "val", "test"))}
    write_dataset_json(root / "dataset.json", {"source": "plain", "image_size": [width, height], "fps": 10.0,
                                               "num_keypoints": 8})
    write_camera_json(root / "camera.json", camera)
    write_points_json(root / "points.json", points, [f"corner{i}" for i in range(8)])
    write_split_lists(root, splits)
    for split, members in splits.items():
        frames = []
        for name in members:
            axis, rate = rng.normal(size=3), rng.uniform(0.02, 0.08)
            for i in range(size["frames"]):
                q = quat_from_axis_angle(axis, rate * i)
                t = np.array([0.2 * np.sin(0.05 * i), 0.1, 8.0])
                uv = project_points(q, t, points, camera.K)
                image = cv2.GaussianBlur(rng.integers(0, 90, (height, width, 3), dtype=np.uint8), (0, 0), 3)
                for u, v in uv:
                    cv2.circle(image, (int(u), int(v)), 3, (255, 255, 255), -1)
                path = root / "images" / name / f"img{i:03d}_{name}.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(path), image)
                frames.append(Frame(path, name, i, i / 10.0, q, t, uv, np.ones(8, bool), bounding_box(uv)))
        write_table_csv(root / f"{split}.csv", frames, 8)


def dataset_root(out: Path) -> Path:
    return out / "plain" if (out / "plain" / "dataset.json").is_file() else out


def train_samples_per_s(run: Path) -> dict:
    """Samples/s of the run's logged steps (the first 10 % left out as warm-up), and the share of
    step time spent waiting for data."""
    steps = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    steps = [s for s in steps if s.get("kind") == "step"]
    kept = steps[len(steps) // 10:] or steps
    return {"logged_steps": len(steps),
            "median": float(np.median([s["samples_per_s"] for s in kept])) if kept else None,
            "data_wait_share": float(np.median([s["data_wait_share"] for s in kept])) if kept else None}


def weight_overrides() -> tuple[list[str], str]:
    """The weight overrides from ENCODER_WEIGHTS / FLOW_WEIGHTS, and what the weights are."""
    encoder, flow = os.environ.get("ENCODER_WEIGHTS"), os.environ.get("FLOW_WEIGHTS")
    overrides = [f"model.encoder.weights={encoder or 'null'}", f"model.flow.weights={flow or 'null'}"]
    described = f"encoder {encoder or 'random'}, flow {flow or 'random'}"
    return overrides, described + ("" if encoder and flow else " (random weights: speed and memory only)")


def latency(checkpoint: Path, device: torch.device, batches: tuple[int, ...], repeats: int = 10) -> list[dict]:
    """The trained network's forward, ms per frame at each batch (median of ``repeats``)."""
    from spacepose.models.loading import load_model

    model, cfg = load_model(checkpoint, device)
    h, w = cfg.data.input_size
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else contextlib.nullcontext()
    rows = []
    for batch in batches:
        images = torch.randint(0, 256, (batch, len(cfg.data.window), 3, h, w), dtype=torch.uint8, device=device)
        with torch.inference_mode(), autocast:
            model(images)  # warm-up
            times = []
            for _ in range(repeats):
                if device.type == "cuda":
                    torch.cuda.synchronize()
                start = time.perf_counter()
                model(images)
                if device.type == "cuda":
                    torch.cuda.synchronize()
                times.append(time.perf_counter() - start)
        seconds = float(np.median(times))
        rows.append({"batch": batch, "ms_per_frame": 1000 * seconds / batch, "frames_per_s": batch / seconds})
    return rows


def export_and_check(checkpoint: Path, data: Path, out: Path, entry: dict, frames: int) -> None:
    """ONNX export (the command compares it with PyTorch) and an ONNX evaluation of a few frames."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError as exc:
        entry["skipped"] = f"onnx/onnxruntime not installed ({exc}); pip install 'spacepose[export]'"
        return
    run_spacepose("export", "--checkpoint", checkpoint, "--out", out)  # writes out/model.onnx
    entry["onnx_mb"] = (out / "model.onnx").stat().st_size / 2**20
    start = time.perf_counter()
    metrics = _evaluate(out / "model.onnx", data, out / "eval-onnx", ["--limit-frames", str(frames)])
    entry["onnx_eval_frames_per_s"] = metrics["evaluation"]["frames"] / (time.perf_counter() - start)


def _evaluate(checkpoint: Path, data: Path, out: Path, extra: list[str]) -> dict:
    run_spacepose("evaluate", "--checkpoint", checkpoint, "--data", data, "--split", "test", "--out", out,
                  "--overlays", "2", *extra)
    return json.loads((out / "metrics.json").read_text())


def run_check(out: Path, smoke: bool) -> dict:
    """Every stage of the module docstring; returns the record written to gpu_check.json."""
    size = SMOKE if smoke else FULL
    device = torch.device("cpu" if smoke else "cuda")
    weights, described = weight_overrides()
    name = torch.cuda.get_device_name(0) if device.type == "cuda" else platform.processor() or "cpu"
    record: dict = {"date": date.today().isoformat(), "mode": "cpu-smoke" if smoke else "gpu", "device": name,
                    "python": platform.python_version(), "torch": torch.__version__, "weights": described,
                    "size": dict(size), "stages": {}}
    stages, run, data = record["stages"], out / "run", out / "data"
    with stage(stages, "data", device) as entry:
        entry["source"] = generate_data(data, size)
    data = dataset_root(data)
    overrides = (SMOKE_OVERRIDES if smoke else []) + weights + [f"train.steps={size['steps']}", "train.val_every=1000"]
    with stage(stages, "train", device) as entry:
        run_spacepose("train", "--config", "paper", "--data", data, "--out", run, "--device", device.type,
                      "--no-progress", *overrides)
        logged = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
        entry.update(steps=size["steps"], batch=load_config("paper", overrides).train.batch_size,
                     samples_per_s=train_samples_per_s(run), validation=[r for r in logged if r.get("kind") == "val"][-1:])
    with stage(stages, "evaluate", device) as entry:
        start = time.perf_counter()
        limit = ["--limit-frames", str(size["eval_frames"])] if size["eval_frames"] else []
        metrics = _evaluate(run / "best.pt", data, run / "eval", ["--device", device.type, *limit])
        entry["frames_per_s"] = metrics["evaluation"]["frames"] / (time.perf_counter() - start)
        keys = ("pck10_gt", "pck5_gt", "pck10_pred", "e_t", "e_q_deg", "e_t_all", "e_q_deg_all")
        entry["metrics"] = {k: metrics["metrics"].get(k) for k in keys}
        entry["failures"] = metrics["failures"]["count"]
    with stage(stages, "export", device) as entry:
        export_and_check(run / "best.pt", data, run, entry, size["onnx_frames"])
    with stage(stages, "latency", device) as entry:
        entry["forward"] = latency(run / "best.pt", device, size["batches"], size["repeats"])
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="results folder (gpu_check.json, run/, data/)")
    parser.add_argument("--cpu-smoke", action="store_true", help="the same stages on the CPU at a tiny size (< 1 min)")
    args = parser.parse_args()
    if not args.cpu_smoke and not torch.cuda.is_available():
        raise SystemExit("gpu_paper: no CUDA device; run with --cpu-smoke to check the script on a CPU")
    if (args.out / "run").exists() or (args.out / "data").exists():
        raise SystemExit(f"gpu_paper: {args.out} already holds run/ or data/; pass an empty --out")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    record = run_check(args.out, args.cpu_smoke)
    (args.out / "gpu_check.json").write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
