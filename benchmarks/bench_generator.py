"""Synthetic generator speed: frames/s for rendering + ground truth, and for the full writer.

Two measurements per image size, both with ``--workers`` processes (one GL context each):

- render: per worker, one sequence of ``--frames`` frames: shadow pass, ground-truth pass (RGB,
  depth, part ids), read-back and labels (keypoints, visibility, bbox); no PNG, no files. The
  clock starts when every worker has its context and textures (start-up is reported apart).
- writer: ``generate_dataset`` end to end (spawning workers, PNG encoding, CSVs, dataset.json),
  ``--workers`` sequences of ``--frames`` frames.
- CPU per frame: in this process, single-threaded llvmpipe, process CPU time per frame of the
  render + ground-truth loop and of the writer's per-frame work (render, labels, PNG, file). On a
  shared machine this ratio is steadier than the wall-clock one.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_generator.py --sizes 512 1024 --frames 200

Results are printed as a Markdown table; record them in benchmarks/results/generator.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import multiprocessing
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def _render_worker(index: int, options, ready, go, results) -> None:
    from spacepose.synthetic import labels
    from spacepose.synthetic.renderer import configure_llvmpipe_threads
    from spacepose.synthetic.writer import SequenceWriter, sample_sequence_plan

    configure_llvmpipe_threads(1)
    start = time.perf_counter()
    writer = SequenceWriter(options, Path(tempfile.gettempdir()))
    startup = time.perf_counter() - start
    ready.put(index)
    go.wait()
    start = time.perf_counter()
    _, trajectory, scene, _ = sample_sequence_plan(index, options)
    times = np.arange(options.frames) / options.fps
    qs, ts = trajectory.pose_at(times)
    renderer = writer.renderer
    renderer.set_scene(scene)
    K = writer.camera.K
    for k in range(options.frames):
        out = renderer.render(qs[k], ts[k], noise_seed=k)
        labels.frame_labels(qs[k], ts[k], writer.model.keypoints, K, out.depth, out.part_id)
    results.put((index, startup, time.perf_counter() - start))
    writer.close()


def bench_render(options, workers: int) -> dict:
    mp = multiprocessing.get_context("spawn")
    ready, results, go = mp.Queue(), mp.Queue(), mp.Event()
    procs = [mp.Process(target=_render_worker, args=(i, options, ready, go, results)) for i in range(workers)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get()
    start = time.perf_counter()
    go.set()
    outs = [results.get() for _ in procs]
    wall = time.perf_counter() - start
    for p in procs:
        p.join()
    return {"fps": workers * options.frames / wall, "startup_s": max(o[1] for o in outs)}


def bench_cpu(options, frames: int) -> dict:
    """Process CPU ms per frame: render + GT + labels, and the whole per-frame writer work."""
    from spacepose.synthetic import labels
    from spacepose.synthetic.writer import (
        SequenceJob,
        SequenceWriter,
        sample_sequence_plan,
    )

    out = {}
    with tempfile.TemporaryDirectory() as tmp, SequenceWriter(options, Path(tmp)) as writer:
        _, trajectory, scene, _ = sample_sequence_plan(0, options)
        qs, ts = trajectory.pose_at(np.arange(frames) / options.fps)
        start = time.process_time()
        writer.renderer.set_scene(scene)  # the per-sequence background, which the writer draws too
        for k in range(frames):
            o = writer.renderer.render(qs[k], ts[k], noise_seed=k)
            labels.frame_labels(qs[k], ts[k], writer.model.keypoints, writer.camera.K, o.depth, o.part_id)
        out["render_ms"] = 1000 * (time.process_time() - start) / frames
        writer.options = dataclasses.replace(options, frames=frames)
        start = time.process_time()
        writer.write_sequence(SequenceJob(0, "RT000"))
        out["writer_ms"] = 1000 * (time.process_time() - start) / frames
    return out


def bench_png_encoders(options, repeats: int = 15) -> list[tuple[str, float, int]]:
    """(encoder, median ms, KB) of encoding one rendered frame of ``options`` as PNG level 1."""
    import cv2

    from spacepose.data import png
    from spacepose.synthetic.writer import SequenceWriter, sample_sequence_plan

    with tempfile.TemporaryDirectory() as tmp, SequenceWriter(options, Path(tmp)) as writer:
        _, trajectory, scene, _ = sample_sequence_plan(0, options)
        q, t = trajectory.pose_at(np.array([0.0]))
        writer.renderer.set_scene(scene)
        bgr = cv2.cvtColor(writer.renderer.render(q[0], t[0], noise_seed=0).rgba, cv2.COLOR_RGBA2BGR)

    def timed(encode) -> tuple[float, int]:
        encoded = encode()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            encode()
            times.append(time.perf_counter() - start)
        return 1000 * float(np.median(times)), len(encoded) // 1024

    isal = png.isal_zlib
    rows = [("spacepose.data.png, ISA-L (the writer's)", *timed(lambda: png.encode_png(bgr, 1)))]
    png.isal_zlib = None
    try:
        rows.append(("spacepose.data.png, zlib (no isal installed)", *timed(lambda: png.encode_png(bgr, 1))))
    finally:
        png.isal_zlib = isal
    sub = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    rows.append(("cv2.imencode, SUB filter (the writer before 2026-12-15)", *timed(lambda: cv2.imencode(".png", bgr, sub)[1])))
    rows.append(("cv2.imencode, adaptive filters", *timed(lambda: cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1])))
    return rows


def bench_writer(options, workers: int) -> dict:
    from spacepose.synthetic.writer import generate_dataset

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        generate_dataset(Path(tmp) / "data", options, progress=False)
        wall = time.perf_counter() - start
    return {"fps": options.sequences * options.frames / wall, "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024], help="square image sides")
    parser.add_argument("--frames", type=int, default=300, help="frames per worker")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backgrounds", nargs="+", default=["space", "earth"], choices=("earth", "space", "mixed"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--png-compression", type=int, nargs="+", default=[1], help="PNG deflate levels to measure (0: stored)")
    args = parser.parse_args()

    from spacepose.synthetic.renderer import configure_llvmpipe_threads
    from spacepose.synthetic.writer import GeneratorOptions

    configure_llvmpipe_threads(1)  # this process's CPU-time measurement is single-threaded
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs; load average {os.getloadavg()}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M')}; workers {args.workers}; {args.frames} frames a worker; shadows on")
    print()
    print(
        "| size | background | PNG level | render + GT (frames/s) | full writer with PNG (frames/s) | writer / render "
        "| CPU ms/frame render + GT | CPU ms/frame writer | CPU ratio | worker start-up (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for side, background, level in itertools.product(args.sizes, args.backgrounds, args.png_compression):
        options = GeneratorOptions(
            sequences=args.workers,
            frames=args.frames,
            width=side,
            height=side,
            seed=args.seed,
            background=background,
            workers=args.workers,
            png_compression=level,
        )
        render = bench_render(options, args.workers)
        written = bench_writer(options, args.workers)
        cpu = bench_cpu(options, min(args.frames, 100))
        ratio = written["fps"] / render["fps"]
        print(
            f"| {side}x{side} | {background} | {level} | {render['fps']:.0f} | {written['fps']:.0f} | {ratio:.2f} "
            f"| {cpu['render_ms']:.1f} | {cpu['writer_ms']:.1f} | {cpu['render_ms'] / cpu['writer_ms']:.2f} "
            f"| {render['startup_s']:.1f} |",
            flush=True,
        )
    print()
    print("PNG level 1 encoding of one rendered frame, this process:")
    print()
    print("| size | background | encoder | ms | KB |")
    print("|---|---|---|---|---|")
    for side, background in itertools.product(args.sizes, args.backgrounds):
        options = GeneratorOptions(sequences=1, frames=1, width=side, height=side, seed=args.seed, background=background)
        for name, ms, kb in bench_png_encoders(options):
            print(f"| {side}x{side} | {background} | {name} | {ms:.1f} | {kb} |", flush=True)
    print()
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
