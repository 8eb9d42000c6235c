"""What tracking costs when the network is unsure on every frame, against a confident network, in one run.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_unsure_track.py [--out runs/bench-unsure]

One generated sequence of 60 frames at 256x192 (seed 11; the default look), posed in time order by
``spacepose.inference.pose_sequences`` with the tracking crop source, as ``spacepose track`` does:

- confident: ``zoo:cpu-single-frame`` (trained at length on this kind of frame);
- unsure: the cpu preset's single-frame network with random weights (its keypoints' mean
  confidence stays far below ``track.redetect_confidence`` on every frame: nothing places a frame);
- unsure, searched on every frame: the same with ``track.search_every=1``, which is what a run of
  unplaced frames cost before the search budget (a whole-image search per frame).

For each: network passes (crops) per frame, seconds per frame (median of 3 repeats), and the ratio
to the confident model. The unsure model's seconds per frame over the confident one's is the
figure the search budget bounds (<= 10x). Work is defined by frames and seeds, so the ratio, not
the seconds, carries from one machine to another.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from spacepose.config import with_inference_overrides
from spacepose.data import load_dataset
from spacepose.inference import pose_sequences
from spacepose.models import build_model
from spacepose.models.loading import load_model
from spacepose.synthetic.writer import GeneratorOptions, generate_dataset


def sequence_data(out: Path) -> Path:
    root = out / "data"
    if not (root / "dataset.json").exists():
        generate_dataset(root, GeneratorOptions(sequences=1, frames=60, width=256, height=192, seed=11,
                                                splits=(0.0, 0.0, 100.0), workers=1), progress=False)
    return root


def measure(model: torch.nn.Module, cfg, dataset, repeats: int) -> dict[str, float]:
    seconds, passes = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = pose_sequences(model, cfg, dataset, "test", torch.device("cpu"), progress=False)
        seconds.append(time.perf_counter() - t0)
        passes = run.passes
    frames = len(run.predictions)
    return {"frames": frames, "passes_per_frame": passes / frames, "s_per_frame": statistics.median(seconds) / frames,
            "searched_frames": int(run.searched.sum()),
            "mean_confidence": float(run.predictions.confidence.mean())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench-unsure"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    dataset = load_dataset(sequence_data(args.out))
    confident, cfg = load_model("zoo:cpu-single-frame", "cpu")
    torch.manual_seed(0)
    unsure = build_model(cfg, load_weights=False).eval()
    rows = {
        "confident (zoo:cpu-single-frame)": measure(confident, cfg, dataset, args.repeats),
        "unsure (random weights)": measure(unsure, cfg, dataset, args.repeats),
        "unsure, searched on every frame": measure(unsure, with_inference_overrides(cfg, ["track.search_every=1"]),
                                                   dataset, 1),
    }
    base = rows["confident (zoo:cpu-single-frame)"]["s_per_frame"]
    print("| model | frames | passes / frame | ms / frame | x confident | searched frames | mean confidence |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['frames']} | {r['passes_per_frame']:.2f} | {1000 * r['s_per_frame']:.1f} | "
              f"{r['s_per_frame'] / base:.1f} | {r['searched_frames']} | {r['mean_confidence']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
