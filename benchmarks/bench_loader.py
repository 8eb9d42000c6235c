"""Training-loader throughput: triplets/s from 1280x720 images to 256x256 tensors.

It writes its own frames (``--source blobs``, the default: black space, a few stars and a bright
textured box-shaped spacecraft seen from 4 to 10 m, 4 sequences x 60 frames of PNG), or renders
them with the project's generator (``--source synthetic``, Earth backgrounds included), or reads
an existing dataset (``--source PATH``). Then it reports

- per-stage times of one training sample in this process (decode, warp, augmentation, heatmaps),
- PNG and JPEG decode at full and reduced size (cv2.IMREAD_REDUCED_COLOR_2/4),
- heatmap decoding (argmax, DARK) of a validation batch,
- the headline: triplets/s through a DataLoader with ``--workers`` workers, augmentation on,
- and the cached path (``data.cache``): cache build rate, then augmented batches/s from memory.

    python benchmarks/bench_loader.py [--source blobs|synthetic|PATH] [--workers 2]
        [--format png|png-opencv|png-fast|png-stored|jpg] [--batch-size 32] [--input-size 256 256] [--triplets 960]
        [--out benchmarks/results/loader.md]

The recorded results are in benchmarks/results/loader.md.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import tempfile
import time
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader

from spacepose.atomic import atomic_write_text
from spacepose.config import Config
from spacepose.data.augment import apply_photometric, sample_photometric
from spacepose.data.crop import crop_affine, crop_footprint, image_to_crop, warp_to_crop
from spacepose.data.jitter import sample_crop_jitter_for
from spacepose.data.png import encode_png, read_image_window
from spacepose.data.records import Camera, Dataset, Frame, Sequence
from spacepose.data.samples import (
    TripletDataset,
    frame_box,
    frame_keypoints,
    read_image,
)
from spacepose.geometry import project_points, quat_from_axis_angle

WIDTH, HEIGHT = 1280, 720
FOCAL = 640.0 / np.tan(np.radians(27.5))  # 55 degrees horizontal field of view
HALF_EXTENT = np.array([1.0, 0.7, 0.5])  # metres: a Proba-2-sized box with panels
CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * HALF_EXTENT


def panel_texture(rng: np.random.Generator) -> np.ndarray:
    """A 1280x720 BGR texture: foil-like noise, panel grid lines and a shading gradient."""
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (HEIGHT, WIDTH, 3)).astype(np.float32), (0, 0), 2.0)
    texture = 120 + 0.5 * (noise - 128)
    texture[::24] *= 0.55
    texture[:, ::24] *= 0.55
    texture *= np.linspace(0.7, 1.3, WIDTH, dtype=np.float32)[None, :, None]
    return np.clip(texture, 0, 255).astype(np.uint8)


# How blob frames are written: "png" as the project's generator writes them (spacepose.data.png:
# ISA-L deflate at level 1 in bands of rows with indexed restart points, which the loader
# inflates only over the crop's rows), "png-opencv" as OpenCV writes them at level 1 (libpng's adaptive row filters: what PNGs
# from other tools look like, decoded in full), PNG restricted to the fast-to-undo filters, stored
# PNG, or JPEG quality 95.
WRITE_FORMATS = {
    "png": (".png", None),
    "png-opencv": (".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
    "png-fast": (".png", [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FAST_FILTERS]),
    "png-stored": (".png", [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]),
    "jpg": (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95]),
}


def write_image(path: Path, image: np.ndarray, image_format: str) -> None:
    _, write_params = WRITE_FORMATS[image_format]
    if write_params is None:
        path.write_bytes(encode_png(image, 1))
    else:
        cv2.imwrite(str(path), image, write_params)


def write_blob_dataset(root: Path, sequences: int = 4, frames: int = 60, seed: int = 0, image_format: str = "png") -> Dataset:
    """Frames of a textured box moving and turning in front of stars; returns its records."""
    suffix, _ = WRITE_FORMATS[image_format]
    rng = np.random.default_rng(seed)
    texture = panel_texture(rng)
    K = np.array([[FOCAL, 0.0, 639.5], [0.0, FOCAL, 359.5], [0.0, 0.0, 1.0]])
    split = []
    for s in range(sequences):
        name = f"RT{s:03d}"
        folder = root / "images" / name
        folder.mkdir(parents=True, exist_ok=True)
        stars = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        stars[rng.integers(0, HEIGHT, 300), rng.integers(0, WIDTH, 300)] = rng.integers(60, 255, (300, 1))
        axis = rng.normal(size=3)
        start = rng.uniform([-1.0, -0.6, 4.0], [1.0, 0.6, 10.0])
        velocity = rng.uniform([-0.02, -0.01, -0.05], [0.02, 0.01, 0.05])
        records = []
        for i in range(frames):
            q = quat_from_axis_angle(axis, 0.3 + 0.03 * i)
            t = start + velocity * i
            corners = project_points(q, t, CORNERS, K)
            mask = np.zeros((HEIGHT, WIDTH), np.uint8)
            cv2.fillConvexPoly(mask, cv2.convexHull(np.round(corners * 16).astype(np.int32)), 255, shift=4)
            image = np.where(mask[..., None] > 0, np.roll(texture, 7 * i, axis=1), stars)
            path = folder / f"img{i:03d}_{name}{suffix}"
            write_image(path, image, image_format)
            box = np.concatenate([corners.min(axis=0), corners.max(axis=0)])
            records.append(Frame(path, name, i, i / 10.0, q, t, bbox=box))
        split.append(Sequence(name, records))
    camera = Camera(K, np.zeros(5), WIDTH, HEIGHT)
    names = [f"corner{i}" for i in range(8)]
    return Dataset(root, "blobs", camera, 0.8 * CORNERS, names, {"train": split}, None, 10.0)


def synthetic_dataset(root: Path) -> Dataset:
    """Render a small dataset with the project's generator and read it back."""
    from spacepose.data import load_dataset
    from spacepose.synthetic.writer import GeneratorOptions, generate_dataset

    generate_dataset(root, GeneratorOptions(sequences=4, frames=60, splits=(1.0, 0.0, 0.0), workers=2), progress=False)
    return load_dataset(root)


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def jittered_affine(box: np.ndarray, cfg: Config, rng: np.random.Generator) -> np.ndarray:
    jitter = sample_crop_jitter_for(rng, cfg.data.augment)
    return crop_affine(box, cfg.data.input_size, cfg.data.crop_margin, jitter.scale, jitter.shift, jitter.rotation_deg)


def stage_times(data: TripletDataset, repeats: int) -> list[tuple[str, float]]:
    """ms per triplet of each stage of a training sample, on triplet 10 (three distinct frames)."""
    cfg = data.cfg
    triplet = data.triplets[min(10, len(data) - 1)]
    sequence = data.sequences[triplet.sequence_index]
    frames = [sequence.frames[i] for i in triplet.frames]
    keypoints, _ = frame_keypoints(frames[1], data.dataset)
    affine = crop_affine(frame_box(frames[1], keypoints), data.input_size, cfg.data.crop_margin)
    images = [read_image(f.image_path) for f in frames]
    crops = [warp_to_crop(image, affine, data.input_size) for image in images]
    rng = np.random.default_rng(0)
    labels = [frame_keypoints(f, data.dataset) for f in frames]
    crop_keypoints = [image_to_crop(k, affine) for k, _ in labels]
    return [
        ("decode 3 images (full)", median_ms(lambda: [read_image(f.image_path) for f in frames], repeats)),
        ("decode 3 crop windows (what a sample decodes)", median_ms(
            lambda: [data.read_frame_window(f, [affine], data.input_size) for f in frames], repeats)),
        ("warp 3 crops", median_ms(lambda: [warp_to_crop(image, affine, data.input_size) for image in images], repeats)),
        ("photometric augmentation", median_ms(
            lambda: apply_photometric(crops, sample_photometric(rng, cfg.data.augment), rng), repeats)),
        ("heatmap targets H_t-g, H_t, H_t+g", median_ms(
            lambda: data._targets(crop_keypoints, [v for _, v in labels]), repeats)),
        ("jitter draw + affine", median_ms(lambda: jittered_affine(frame_box(frames[1], keypoints), cfg, rng), repeats)),
        ("whole training sample", median_ms(lambda: data.sample(10, rng), repeats)),
    ]


def decode_formats(data: TripletDataset, repeats: int) -> list[tuple[str, float]]:
    """ms per image: one frame rewritten in each of WRITE_FORMATS, decoded full, reduced and as
    the window of its crop."""
    frame = data.sequences[0].frames[len(data.sequences[0].frames) // 2]
    image = read_image(frame.image_path)
    keypoints, _ = frame_keypoints(frame, data.dataset)
    affine = crop_affine(frame_box(frame, keypoints), data.input_size, data.cfg.data.crop_margin)
    rows_, columns = crop_footprint([affine], data.input_size)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_loader_") as folder:
        for image_format, (suffix, _) in WRITE_FORMATS.items():
            file = Path(folder) / f"{image_format}{suffix}"
            write_image(file, image, image_format)
            for name, flag in (("full", cv2.IMREAD_COLOR), ("1/2", cv2.IMREAD_REDUCED_COLOR_2), ("1/4", cv2.IMREAD_REDUCED_COLOR_4)):
                rows.append((f"{image_format} {name} ({file.stat().st_size // 1024} KB)",
                             median_ms(lambda: cv2.imread(str(file), flag), repeats)))
            rows.append((f"{image_format} crop window (rows {max(0, rows_[0])}-{rows_[1]})",
                         median_ms(lambda: read_image_window(file, rows_, columns), repeats)))
    return rows


def heatmap_decode_times(cfg: Config, repeats: int) -> list[tuple[str, float]]:
    from spacepose.heatmaps import HeatmapCodec

    h, w = cfg.heatmap_size
    maps = torch.rand(32, cfg.num_keypoints, h, w)
    rows = []
    for method in ("argmax", "dark"):
        codec = HeatmapCodec(cfg.data.input_size, cfg.data.heatmap.stride, cfg.data.heatmap.sigma, method)
        rows.append((f"decode {method}, batch 32 x {cfg.num_keypoints} maps {h}x{w}", median_ms(lambda: codec.decode(maps), repeats)))
    return rows


def loader_throughput(data: TripletDataset, workers: int, batch_size: int, triplets: int) -> tuple[float, float]:
    """(triplets/s after the first batch, seconds to the first batch) through a DataLoader."""
    loader = DataLoader(
        data, batch_size=batch_size, shuffle=True, num_workers=workers, drop_last=True,
        persistent_workers=workers > 0, generator=torch.Generator().manual_seed(0),
    )
    start = time.perf_counter()
    seen, first, timer = 0, None, None
    while seen < triplets + batch_size:
        for batch in loader:
            if first is None:
                first = time.perf_counter() - start
                timer = time.perf_counter()
            else:
                seen += batch["images"].shape[0]
            if seen >= triplets:
                break
        if seen >= triplets:
            break
    return seen / (time.perf_counter() - timer), first


def cached_throughput(data: TripletDataset, workers: int, batch_size: int, triplets: int,
                      threads: int) -> tuple[float, float]:
    """The cached path (data.cache): (triplets/s of building the cache with ``workers`` workers,
    triplets/s of augmented batches from it in this process with ``threads`` torch threads)."""
    from spacepose.data.cache import CachedTriplets

    subset = copy.copy(data)  # the first ``triplets`` triplets: a large dataset's cache need not fit
    subset.triplets = data.triplets[:triplets]
    start = time.perf_counter()
    cache = CachedTriplets.build(subset, workers)
    build_rate = len(cache) / (time.perf_counter() - start)
    torch.set_num_threads(threads)
    order = torch.randperm(len(cache), generator=torch.Generator().manual_seed(0)).tolist()
    order = (order * (triplets // max(1, len(order)) + 2))[: triplets + batch_size]
    batches = cache.batches(order, batch_size, seed=0)
    next(batches)  # warm-up
    start = time.perf_counter()
    seen = sum(batch["images"].shape[0] for batch in batches)
    rate = seen / (time.perf_counter() - start)
    torch.set_num_threads(1)
    return build_rate, rate


def table(rows: list[tuple[str, float]], unit: str) -> str:
    lines = [f"| stage | {unit} |", "|---|---|"]
    lines += [f"| {name} | {value:.2f} |" for name, value in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--source", default="blobs", help="blobs (default), synthetic, or a dataset folder")
    parser.add_argument("--format", default="png", choices=sorted(WRITE_FORMATS), help="how blob frames are written")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--input-size", type=int, nargs=2, default=(256, 256), metavar=("H", "W"))
    parser.add_argument("--triplets", type=int, default=960, help="triplets timed through the DataLoader")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown report here")
    args = parser.parse_args()

    torch.set_num_threads(1)
    cv2.setNumThreads(1)  # before the workers fork: they inherit one OpenCV thread each
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_loader_") as tmp:
        if args.source == "blobs":
            dataset = write_blob_dataset(Path(tmp), image_format=args.format)
        elif args.source == "synthetic":
            dataset = synthetic_dataset(Path(tmp) / "synthetic")
        else:
            from spacepose.data import load_dataset

            dataset = load_dataset(Path(args.source))
        split = "train" if "train" in dataset.splits else next(iter(dataset.splits))
        cfg = Config()
        cfg.num_keypoints = dataset.num_keypoints
        cfg.data.input_size = tuple(args.input_size)
        data = TripletDataset(dataset, split, cfg, train=True)
        stages = stage_times(data, args.repeats)
        formats = decode_formats(data, args.repeats)
        decoding = heatmap_decode_times(cfg, args.repeats)
        rate, first = loader_throughput(data, args.workers, args.batch_size, args.triplets)
        single_rate, _ = loader_throughput(data, 0, args.batch_size, max(args.triplets // 4, args.batch_size))
        build_rate, cached_rate = cached_throughput(data, args.workers, args.batch_size, args.triplets, max(1, args.workers))
    load_after = os.getloadavg()
    source = f"{args.source} ({args.format})" if args.source == "blobs" else args.source
    format_option = f" --format {args.format}" if args.source == "blobs" else ""

    header = "\n".join([
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, OpenCV {cv2.__version__}, Python {platform.python_version()}",
        f"- command: `python benchmarks/bench_loader.py --source {args.source}{format_option} --workers {args.workers} "
        f"--batch-size {args.batch_size} --input-size {args.input_size[0]} {args.input_size[1]} --triplets {args.triplets}`",
        f"- load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f}",
        f"- **{rate:.1f} triplets/s** with {args.workers} workers, batch {args.batch_size}, augmentation on "
        f"({single_rate:.1f} triplets/s in the main process alone; first batch after {first:.2f} s)",
        f"- cached path (`data.cache=true`): **{cached_rate:.1f} triplets/s** of augmented batches in the main "
        f"process ({max(1, args.workers)} torch threads), after building the cache once at {build_rate:.1f} triplets/s "
        f"({args.workers} workers)",
    ])
    report = "\n\n".join([
        f"### {datetime.now():%Y-%m-%d %H:%M} — {source}, {args.input_size[0]}x{args.input_size[1]}",
        header,
        "One training sample, in this process (ms):\n\n" + table(stages, "ms"),
        "Decoding one frame (ms):\n\n" + table(formats, "ms"),
        "Heatmap decoding (ms):\n\n" + table(decoding, "ms"),
    ])
    print(report)
    if args.out is not None:
        previous = args.out.read_text() if args.out.exists() else "# Loader benchmark\n\n## Raw runs\n"
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, previous.rstrip() + "\n\n" + report + "\n")


if __name__ == "__main__":
    main()
