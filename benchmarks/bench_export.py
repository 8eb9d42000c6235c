"""Latency per frame of the exported networks: PyTorch eager vs ONNX Runtime, same run, same threads.

For each case it builds the preset's network with random weights (speed does not depend on them),
exports it with ``spacepose.export.export_onnx``, checks parity on the timed batch, and times both
backends on the same random uint8 triplets in alternating blocks (``paired_medians``: drift in a
shared machine's load hits both alike); each figure is the median of ``--rounds`` x ``--repeats``
calls after warm-up, divided by the batch.

Cases (MA: motion-aware; N-MA: ``model.motion_aware=false``):
  cpu    MA, N-MA at batch 1 and 32; MA twice: with DIS flow (computed outside the graph by both
         backends, in the same OpenCV code) and with the flow given (the network alone)
  paper  MA, N-MA at batch 1 (ViT-B/16 at 256 x 256); MA twice: RAFT-Large inside the ONNX graph vs
         torch's RAFT, and the flow given (exported with ``flow_input=True``)

    python benchmarks/bench_export.py [--threads 2] [--rounds 4] [--repeats 5] [--presets cpu paper]
        [--out benchmarks/results/export.md] [--note TEXT]

torch uses ``torch.set_num_threads(threads)``, ORT ``intra_op_num_threads = threads`` (and one
inter-op thread). The recorded results are in benchmarks/results/export.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from spacepose.atomic import atomic_write_text
from spacepose.config import Config, load_config
from spacepose.models import build_model
from spacepose.models.onnx import OnnxKeypointNet, export_onnx, temporal_window

RANDOM_WEIGHTS = ["model.encoder.weights=null", "model.flow.weights=null"]


@dataclass(frozen=True)
class Case:
    """One timed row: preset, MA or N-MA, batch, and whether the flow is given to both backends."""

    preset: str
    motion_aware: bool
    batch: int
    flow_given: bool = False

    @property
    def scope(self) -> str:
        if not self.motion_aware:
            return "network"
        if self.flow_given:
            return "network, flow given"
        if self.preset == "cpu":
            return "network + DIS flow (outside the graph)"
        return "network + RAFT-Large (in the graph)"


def cases(presets: list[str]) -> list[Case]:
    rows = []
    for preset in presets:
        for batch in (1, 32) if preset == "cpu" else (1,):
            rows += [Case(preset, True, batch), Case(preset, True, batch, flow_given=True), Case(preset, False, batch)]
    return rows


def paired_medians(first: Callable[[], object], second: Callable[[], object], rounds: int, repeats: int,
                   warmup: int) -> tuple[float, float]:
    """Median seconds of ``first`` and ``second`` over ``rounds`` of alternating blocks.

    Each block is one untimed call then ``repeats`` timed ones of one backend. Blocks rather than
    call-by-call alternation: both runtimes keep their worker threads spinning for a while after
    a call (OpenMP's and ORT's wait policies), which on a 2-core machine slows whichever backend
    runs next; the untimed call absorbs that tail, and alternating the blocks spreads load drift
    over both backends.
    """
    for _ in range(warmup):
        first()
        second()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(rounds):
        for fn, out in ((first, times[0]), (second, times[1])):
            fn()
            for _ in range(repeats):
                start = time.perf_counter()
                fn()
                out.append(time.perf_counter() - start)
    return float(np.median(times[0])), float(np.median(times[1]))


def build(case: Case) -> tuple[torch.nn.Module, Config]:
    overrides = RANDOM_WEIGHTS + ([] if case.motion_aware else ["model.motion_aware=false"])
    cfg = load_config(case.preset, overrides)
    torch.manual_seed(0)
    return build_model(cfg, load_weights=False).eval(), cfg


def bench_case(case: Case, folder: Path, threads: int, rounds: int, repeats: int) -> dict[str, object]:
    """Export, parity and paired timing of one case; times in ms per frame."""
    model, cfg = build(case)
    path = folder / f"{case.preset}-{'ma' if case.motion_aware else 'nma'}-{int(case.flow_given)}.onnx"
    start = time.perf_counter()
    # Flow as an input: DIS always; RAFT only for the "flow given" row.
    export_onnx(model, cfg, path, flow_input=True if case.flow_given else None)
    export_s = time.perf_counter() - start
    net = OnnxKeypointNet(path, threads=threads)
    gen = torch.Generator().manual_seed(1)
    frames = len(temporal_window(cfg)[1])  # 3 (t-g, t, t+g) in both presets
    images = torch.randint(0, 256, (case.batch, frames, 3, *cfg.data.input_size), dtype=torch.uint8, generator=gen)
    with torch.inference_mode():
        flow = model.compute_flow(images) if case.flow_given else None
        reference = model(images, flow=flow)["final"]
        parity = float((net(images, flow=flow)["final"] - reference).abs().max())
        warmup = 1 if case.preset == "paper" else 3
        torch_s, ort_s = paired_medians(lambda: model(images, flow=flow), lambda: net(images, flow=flow),
                                        rounds, repeats, warmup)
    return {"case": case, "torch_ms": 1000 * torch_s / case.batch, "ort_ms": 1000 * ort_s / case.batch,
            "parity": parity, "export_s": export_s, "size_mb": path.stat().st_size / 2**20}


def table(rows: list[dict[str, object]]) -> str:
    header = ["preset", "model", "batch", "timed", "PyTorch ms/frame", "ORT ms/frame", "PyTorch / ORT",
              "max abs diff", "export s", "file MB"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        case: Case = row["case"]  # type: ignore[assignment]
        lines.append(
            f"| {case.preset} | {'MA' if case.motion_aware else 'N-MA'} | {case.batch} | {case.scope} | "
            f"{row['torch_ms']:.2f} | {row['ort_ms']:.2f} | {row['torch_ms'] / row['ort_ms']:.2f} | "
            f"{row['parity']:.1e} | {row['export_s']:.1f} | {row['size_mb']:.1f} |"
        )
    return "\n".join(lines)


def machine() -> str:
    """CPU model, cores, load: what the figures depend on."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{model}, {os.cpu_count()} cores ({usable} usable by this process), load average {load:.1f} at the end"


def record(rows: list[dict[str, object]], args: argparse.Namespace, wall_s: float) -> str:
    import onnx
    import onnxruntime

    command = " ".join(shlex.quote(a) for a in [".venv/bin/python", *sys.argv])
    return "\n".join([
        "# ONNX export: latency, PyTorch eager vs ONNX Runtime",
        "",
        f"Date: {date.today()}. Machine: {machine()}. No GPU. torch {torch.__version__}, onnxruntime "
        f"{onnxruntime.__version__}, onnx {onnx.__version__}, ORT providers: CPUExecutionProvider. "
        f"{args.threads} thread{'s' if args.threads > 1 else ''} for each backend (torch.set_num_threads, "
        f"ORT intra_op_num_threads). "
        f"float32, random weights, random uint8 triplets; median of {args.rounds} x {args.repeats} calls per "
        f"backend after warm-up, in {args.rounds} alternating blocks of {args.repeats} timed calls (each "
        f"after one untimed call). Whole run {wall_s / 60:.1f} min.",
        "",
        "Command:",
        "",
        "```",
        command,
        "```",
        "",
        table(rows),
        "",
        "\"PyTorch / ORT\" above 1 means ONNX Runtime is faster. \"max abs diff\" is |ORT - PyTorch| on the",
        "final heatmaps of the timed batch (random-initialised heads give maps of ~1e-5, so it is a sanity",
        "check here; tests/test_export.py checks parity on O(1) maps and on the trained zoo model).",
        "The machine is shared with another engineer's jobs: absolute times are noisy, the ratios of one",
        "run (both backends timed in alternating blocks on the same inputs) are what to read.",
        *(["", args.note] if args.note else []),
        "",
    ])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=4, help="alternating blocks per backend")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per block")
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/export.md"))
    parser.add_argument("--note", default="", help="a paragraph appended to the record (conditions of the run)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-export-") as folder:
        for case in cases(args.presets):
            rows.append(bench_case(case, Path(folder), args.threads, args.rounds, args.repeats))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    text = record(rows, args, time.perf_counter() - start)
    print("\n" + table(rows))
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
