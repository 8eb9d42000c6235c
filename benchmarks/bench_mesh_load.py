"""A user's mesh at CAD density: time and peak memory of loading it, and the generator's rate on it.

    python benchmarks/bench_mesh_load.py --out runs/mesh-load [--levels 3 5 6 7] [--sequences 40]

For each ``--levels`` value L it builds one mesh with trimesh and saves it as PLY: a 1 x 0.6 x 0.4 m
box, a dish (an icosphere of L subdivisions, 20 x 4^L faces, radius 0.3 m) and a rod (a cylinder
of 2,000 sections), so that the triangle count grows with L while the object's corners stay the
box's. Then, each in a fresh process: ``load_spacecraft`` (parts, keypoints ``auto:11``, the
look-alike search) with its wall time and the process's peak resident memory, and ``spacepose
generate --model`` of ``--sequences`` x 16 frames at 256 x 192 (its frames per second from the
writer's own count). Printed as the Markdown table of benchmarks/results/generator.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

LOAD = """
import json, resource, sys, time
from spacepose.synthetic.mesh_model import load_spacecraft
start = time.perf_counter()
model = load_spacecraft(sys.argv[1])
print(json.dumps({"seconds": time.perf_counter() - start, "triangles": int(model.mesh.num_triangles),
                  "keypoints": len(model.keypoints),
                  "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}))
"""


def build_mesh(level: int, path: Path) -> int:
    """Writes the mesh of subdivision ``level`` to ``path``; returns its face count."""
    import trimesh

    dish = trimesh.creation.icosphere(subdivisions=level, radius=0.3)
    dish.apply_translation((0.0, 0.0, 0.5))
    rod = trimesh.creation.cylinder(radius=0.05, height=1.2, sections=2000)
    rod.apply_translation((0.6, 0.0, 0.0))
    mesh = trimesh.util.concatenate([trimesh.creation.box((1.0, 0.6, 0.4)), dish, rod])
    mesh.export(path)
    return len(mesh.faces)


def generate_rate(mesh: Path, out: Path, sequences: int) -> float:
    """Frames per second of ``spacepose generate --model`` over ``sequences`` x 16 frames."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "spacepose", "generate", "--model", str(mesh), "--out", str(out),
                    "--sequences", str(sequences), "--frames", "16", "--no-progress", "--overwrite"],
                   check=True, stdout=subprocess.DEVNULL)
    return sequences * 16 / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--levels", type=int, nargs="+", default=[3, 5, 6, 7])
    parser.add_argument("--sequences", type=int, default=40)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    print("| faces in the file | triangles drawn | load s | load peak GB | keypoints | generate frames/s (with start-up) |")
    print("|---|---|---|---|---|---|")
    for level in args.levels:
        mesh = args.out / f"dense-{level}.ply"
        faces = build_mesh(level, mesh)
        loaded = json.loads(subprocess.run([sys.executable, "-c", LOAD, str(mesh)], check=True,
                                           capture_output=True, text=True).stdout.strip().splitlines()[-1])
        rate = generate_rate(mesh, args.out / f"data-{level}", args.sequences)
        print(f"| {faces:,} | {loaded['triangles']:,} | {loaded['seconds']:.1f} | {loaded['peak_gb']:.2f} | "
              f"{loaded['keypoints']} | {rate:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
