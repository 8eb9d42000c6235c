"""How right the pseudo-labels' visibility is: the known mesh's self-occlusion against the network's confidence.

    python benchmarks/pseudo_visibility.py --checkpoint RUN/ma/best.pt --data FOOTAGE --synthetic DATA \
        [--split train] [--sequences 80] [KEY=VALUE ...]

``spacepose adapt`` turns each tracked pose into keypoint pseudo-labels; a keypoint counts as
visible where the mesh does not hide it at that pose when the synthetic set names the mesh
(``pipeline.adapt.known_mesh``), else where the network's confidence reaches 0.3. This script
tracks the split's first ``--sequences`` sequences as ``adapt``'s first round does (``KEY=VALUE``:
the tracking overrides, e.g. track.confidence_scale=validation), makes the pseudo-labels both ways
and scores their visibility against the footage's own labels (never used otherwise): the share of
keypoints called right, of the truly hidden ones called visible, of the truly visible ones called
hidden. It also checks the mesh rule itself: at the labelled poses, the share of frames whose
visibility it gives exactly as the footage's labels have it (the generator's rendered depth test);
and times it on a CAD-sized mesh (``dense_cost``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from spacepose.data import load_dataset
from spacepose.inference import check_keypoint_count
from spacepose.inference.options import model_for_inference
from spacepose.inference.track import track_split
from spacepose.pipeline.adapt import KnownMesh, known_mesh, pseudo_sequences
from spacepose.synthetic.labels import mesh_visibility


def scored(called: np.ndarray, truth: np.ndarray) -> str:
    """A table row's cells: keypoints, called right, hidden called visible, visible called hidden."""
    hidden = ~truth
    return (f"{truth.size} | {(called == truth).mean():.1%} | {(called & hidden).sum() / max(hidden.sum(), 1):.1%} "
            f"of {hidden.sum()} | {(~called & truth).sum() / max(truth.sum(), 1):.1%} of {truth.sum()}")


def at_true_poses(footage, mesh: KnownMesh) -> float:
    """The share of labelled frames whose visibility the mesh rule gives exactly as labelled."""
    cam = footage.camera
    frames = [f for s in footage.split("test") for f in s.frames if f.q is not None and f.visibility is not None]
    same = [np.array_equal(mesh_visibility(f.q, f.t, footage.keypoints_3d, mesh.triangles, cam.K, cam.dist,
                                           (cam.width, cam.height), mesh.length_scale), f.visibility) for f in frames]
    return float(np.mean(same)) if same else float("nan")


def dense_cost(frames: int = 10) -> tuple[int, float]:
    """(triangles, ms a frame) of the mesh rule on a CAD-sized mesh: a unit icosphere of 327,680
    triangles 8 m away, 8 keypoints on it, random attitudes."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=7, radius=1.0)
    triangles = np.asarray(sphere.vertices)[np.asarray(sphere.faces)]
    rng = np.random.default_rng(0)
    points = np.asarray(sphere.vertices)[rng.choice(len(sphere.vertices), 8, replace=False)]
    K = np.array([[300.0, 0.0, 127.5], [0.0, 300.0, 95.5], [0.0, 0.0, 1.0]])
    attitudes = rng.normal(size=(frames, 4))
    start = time.perf_counter()
    for q in attitudes / np.linalg.norm(attitudes, axis=1, keepdims=True):
        mesh_visibility(q, np.array([0.0, 0.0, 8.0]), points, triangles, K, None, (256, 192))
    return len(triangles), 1000 * (time.perf_counter() - start) / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="the footage (a labelled neutral dataset)")
    parser.add_argument("--synthetic", type=Path, required=True, help="the labelled synthetic set adapt mixes in")
    parser.add_argument("--split", default="test")
    parser.add_argument("--sequences", type=int, default=None, help="only the split's first N sequences")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="tracking overrides (eval.*, infer.*, track.*)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    model, cfg, _ = model_for_inference(args.checkpoint, "cpu", args.overrides)
    data = load_dataset(args.data)
    check_keypoint_count(data, cfg, args.checkpoint)
    sequences = list(data.split(args.split))[: args.sequences]
    footage = dataclasses.replace(data, splits={"test": sequences}).with_mockup_scale(cfg.data.mockup_scale)
    mesh, note = known_mesh(load_dataset(args.synthetic), footage.keypoints_3d)
    if mesh is None:
        raise SystemExit(f"no mesh is known: {note}")
    run = track_split(model, cfg, footage, "test", torch.device("cpu"), smooth=True, progress=False)
    truth = {f.image_path: f.visibility for s in footage.split("test") for f in s.frames}
    print(f"{len(truth)} frames of {args.data} / {args.split}; mesh: {note}")
    print("| pseudo-label visibility | keypoints | called right | hidden called visible | visible called hidden |")
    print("|---|---|---|---|---|")
    for name, source in (("the mesh's self-occlusion", mesh), ("the network's confidence >= 0.3", None)):
        t0 = time.perf_counter()
        frames = [f for s in pseudo_sequences(run, footage, "test", 0.3, source) for f in s.frames]
        seconds = time.perf_counter() - t0
        called = np.array([f.visibility for f in frames])
        labels = np.array([truth[f.image_path] for f in frames])
        print(f"| {name} ({len(frames)} frames, {1000 * seconds / max(len(frames), 1):.1f} ms each) | "
              f"{scored(called, labels)} |")
    print(f"at the labelled poses, frames whose visibility the mesh rule gives as labelled: {at_true_poses(footage, mesh):.2%}")
    triangles, cost = dense_cost()
    print(f"the mesh rule on {triangles} triangles (an icosphere): {cost:.0f} ms a frame")


if __name__ == "__main__":
    main()
