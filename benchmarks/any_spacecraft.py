"""Any spacecraft: the demo's plan on targets no zoo entry has seen, from each zoo start.

    python benchmarks/any_spacecraft.py --out runs/any [--starts zoo:cpu-single-frame ...] \
        [--targets rocket-body cubesat servicer relay] [--steps 800] [--meshes DIR] [--whole-start] [--lr-ratio R] \
        [--heatmap-sigma S] [--crop-size PX]
    python benchmarks/any_spacecraft.py --table runs/any [OUT ...]

Four targets are built here from primitives with trimesh and saved as mesh files, as a user would
bring them (none is Proba-2, none is drawn by the fleet generator behind ``zoo:cpu-generic``):

- ``rocket-body``: a spent upper stage (glTF binary, metres, +Y up as glTF fixes it): a 3.2 m
  white tank, a dark engine bell, a grey payload-adapter ring, two cable raceways and a small
  antenna box at unequal angles, so that only they break the tank's rotational symmetry;
- ``cubesat``: a 6U CubeSat (OBJ with its MTL, millimetres, +Z up): a 100 x 226 x 340 mm aluminium
  body, two deployed wings of two panels each, unequal in length, a whip antenna and a camera lens;
- ``servicer``: a box satellite (PLY with face colours and no materials, centimetres, +Z up): an
  80 x 56 x 32 cm gold bus, a solar panel of its footprint above it, three whips of unequal length
  and a camera box (``servicer_mesh``);
- ``relay``: a communications relay (STL, metres, +Z up: one geometry, no colours or materials,
  so one neutral part, the barest file a user brings): a hexagonal bus, a dish (a spherical cap)
  off one side face, two solar wings of unequal length on yokes off the faces beside it and a
  magnetometer boom (``relay_mesh``): a dish where the others have boxes, panels and cylinders.

For each target and start it runs ``spacepose demo --model FILE --start START`` (generation shared
between the starts: same plan, same bytes), which trains MA and N-MA for ``--steps`` optimiser
steps each from the start's encoder and evaluates both in-domain and on the demo's shifted looks.
Each run's summary.json and comparison.md are kept as ``OUT/<target>/<start>-summary.json`` and
``-comparison.md``; ``--table OUT [OUT ...]`` prints the record's table of them
(benchmarks/results/any_spacecraft.md). Work is fixed by steps and seeds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TARGETS = ("rocket-body", "cubesat", "servicer", "relay")
# The record's crop side, as its steps and turns below: the cpu preset's 64 px, which the demo's
# mesh plan ran before it moved to 80 (``pipeline.demo.MESH_CROP_SIZE``).
RECORD_CROP_SIZE = 64


def _coloured(mesh, rgba: tuple[float, float, float, float], metallic: float, roughness: float, name: str):
    import trimesh
    from trimesh.visual.material import PBRMaterial

    mesh.visual = trimesh.visual.TextureVisuals(
        material=PBRMaterial(name=name, baseColorFactor=list(rgba), metallicFactor=metallic, roughnessFactor=roughness))
    return mesh


def rocket_body_scene():
    """The upper stage in glTF's frame: +Y along the tank's axis (the engine at -Y), metres."""
    import trimesh

    move, turn = trimesh.transformations.translation_matrix, trimesh.transformations.rotation_matrix
    along_y = turn(-np.pi / 2, [1, 0, 0])  # trimesh's primitives stand along +Z
    tank = trimesh.creation.cylinder(0.9, 3.2, sections=32, transform=along_y)
    bell = trimesh.creation.cone(0.55, 0.8, sections=24, transform=move([0, -1.6, 0]) @ turn(np.pi / 2, [1, 0, 0]))
    ring = trimesh.creation.cylinder(0.6, 0.18, sections=32, transform=move([0, 1.69, 0]) @ along_y)
    raceway_a = trimesh.creation.box((0.12, 2.8, 0.1), move([0.93, 0.0, 0.0]))
    angle = np.radians(115.0)
    raceway_b = trimesh.creation.box((0.1, 1.6, 0.1), move([0.93 * np.cos(angle), 0.5, 0.93 * np.sin(angle)]))
    antenna = trimesh.creation.box((0.25, 0.3, 0.2), move([-0.2, 1.3, -0.95]))
    parts = {
        "tank": _coloured(tank, (0.85, 0.85, 0.82, 1.0), 0.0, 0.5, "white_paint"),
        "engine_bell": _coloured(bell, (0.12, 0.1, 0.09, 1.0), 0.9, 0.35, "niobium"),
        "adapter_ring": _coloured(ring, (0.5, 0.5, 0.52, 1.0), 0.9, 0.3, "aluminium"),
        "raceway_a": _coloured(raceway_a, (0.3, 0.3, 0.3, 1.0), 0.2, 0.6, "raceway"),
        "raceway_b": _coloured(raceway_b, (0.3, 0.3, 0.3, 1.0), 0.2, 0.6, "raceway"),
        "antenna_box": _coloured(antenna, (0.6, 0.45, 0.1, 1.0), 0.8, 0.4, "gold_foil"),
    }
    return _scene(parts)


def cubesat_scene():
    """The 6U CubeSat in millimetres, +Z up: body along z, wings along +-y from its top edge."""
    import trimesh

    move = trimesh.transformations.translation_matrix
    body = trimesh.creation.box((100.0, 226.0, 340.0))
    parts = {"body": _coloured(body, (0.55, 0.55, 0.57, 1.0), 0.9, 0.35, "aluminium")}
    for side, panels in ((1.0, 2), (-1.0, 1)):  # unequal wings: no mirror symmetry
        for k in range(panels):
            y = side * (113.0 + 10.0 + 170.0 * (2 * k + 1) / 2 + 5.0 * k)
            panel = trimesh.creation.box((3.0, 170.0, 226.0), move([-48.0, y, 57.0]))
            parts[f"wing_{'p' if side > 0 else 'm'}{k}"] = _coloured(panel, (0.03, 0.04, 0.15, 1.0), 0.2, 0.2, "cells")
    whip = trimesh.creation.cylinder(2.0, 420.0, sections=8, transform=move([40.0, -60.0, 170.0 + 210.0]))
    lens = trimesh.creation.cylinder(30.0, 45.0, sections=20, transform=move([0.0, 50.0, -170.0 - 22.5]))
    parts["whip"] = _coloured(whip, (0.8, 0.8, 0.78, 1.0), 0.6, 0.4, "steel")
    parts["lens"] = _coloured(lens, (0.03, 0.03, 0.035, 1.0), 0.1, 0.1, "black_anodised")
    return _scene(parts)


def servicer_mesh():
    """A box satellite in centimetres, +Z up, one mesh with face colours (no materials, as a PLY
    from a CAD tool has): an 80 x 56 x 32 cm gold bus, a solar panel of its footprint 4 cm above
    its top face, three whip antennas of unequal length (two on the -x face, one on the +x face)
    and a camera box on the +y face."""
    import trimesh

    move, turn = trimesh.transformations.translation_matrix, trimesh.transformations.rotation_matrix

    def painted(mesh, rgb):
        mesh.visual.face_colors = [*rgb, 255]
        return mesh

    pieces = [painted(trimesh.creation.box((80.0, 56.0, 32.0)), (200, 150, 40)),
              painted(trimesh.creation.box((80.0, 56.0, 1.5), move([0.0, 0.0, 20.75])), (20, 30, 90)),
              painted(trimesh.creation.box((6.0, 6.0, 4.0), move([0.0, 0.0, 18.0])), (150, 150, 150)),
              painted(trimesh.creation.box((10.0, 8.0, 8.0), move([15.0, 32.0, -4.0])), (30, 30, 30))]
    for x, y, length, tilt in ((-40.0, -20.0, 30.0, 0.5), (-40.0, 18.0, 18.0, -0.4), (40.0, 10.0, 25.0, 0.3)):
        whip = trimesh.creation.cylinder(0.6, length, sections=8)
        whip.apply_transform(move([x + np.sign(x) * length / 2 * np.sin(abs(tilt)), y, -8.0 - length / 2 * np.cos(tilt)])
                             @ turn(np.sign(x) * -abs(tilt), [0, 1, 0]))
        pieces.append(painted(whip, (210, 210, 205)))
    return trimesh.util.concatenate(pieces)


def spherical_cap(radius: float, depth: float, rings: int = 6, sectors: int = 32):
    """An open spherical cap about +z (its pole at z = radius), ``depth`` deep, as a trimesh:
    ``rings`` bands of ``sectors`` quads from the pole to the rim, the pole a fan."""
    import trimesh

    polar = np.arccos((radius - depth) / radius) * np.arange(1, rings + 1) / rings
    azimuth = 2 * np.pi * np.arange(sectors) / sectors
    ring_points = radius * np.stack([np.sin(polar)[:, None] * np.cos(azimuth), np.sin(polar)[:, None] * np.sin(azimuth),
                                     np.cos(polar)[:, None] * np.ones(sectors)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, radius], ring_points])
    nxt = (np.arange(sectors) + 1) % sectors
    faces = [np.stack([np.zeros(sectors, int), 1 + np.arange(sectors), 1 + nxt], axis=1)]
    for ring in range(rings - 1):
        a, b = 1 + ring * sectors, 1 + (ring + 1) * sectors
        faces += [np.stack([a + np.arange(sectors), b + np.arange(sectors), b + nxt], axis=1),
                  np.stack([a + np.arange(sectors), b + nxt, a + nxt], axis=1)]
    return trimesh.Trimesh(vertices, np.vstack(faces), process=False)


def relay_mesh():
    """The relay in metres, +Z up, one triangle soup: a hexagonal bus 1.2 m across and 1.6 m tall,
    a 1.8 m dish (a spherical cap, open) facing +x and tilted 20 deg up, off the +x face beyond a
    strut that stops 0.25 m short of it (as first built and measured), two solar wings 1.0 m wide
    on 0.4 m yokes, 2.0 m long off the -y face and 1.4 m off the +y face, and a 2.0 m
    magnetometer boom from the top face leaning towards +y."""
    import trimesh

    move, turn = trimesh.transformations.translation_matrix, trimesh.transformations.rotation_matrix
    bus = trimesh.creation.cylinder(0.6, 1.6, sections=6)
    cap_radius, depth = 1.6, 0.27  # a cap 1.8 m across (chord of a 1.6 m sphere at 0.27 m depth)
    dish = spherical_cap(cap_radius, depth)
    # The cap's rim towards +x: turn its +z pole to -x (the concave side faces +x), tilt, place.
    dish.apply_transform(move([1.55 + cap_radius, 0.0, 0.45]) @ turn(np.radians(-20.0), [0, 1, 0])
                         @ turn(-np.pi / 2, [0, 1, 0]))
    strut = trimesh.creation.box((0.9, 0.08, 0.08), move([0.95, 0.0, 0.2]))
    wings = []
    for side, length in ((-1.0, 2.0), (1.0, 1.4)):  # unequal: no mirror symmetry across the bus
        wings.append(trimesh.creation.box((0.06, 0.4, 0.06), move([0.0, side * 0.72, 0.0])))
        wings.append(trimesh.creation.box((1.0, length, 0.03), move([0.0, side * (0.92 + length / 2), 0.0])))
    boom = trimesh.creation.cylinder(0.02, 2.0, sections=8)
    boom.apply_transform(move([0.0, 0.34, 0.8 + 0.94]) @ turn(np.radians(-20.0), [1, 0, 0]))
    return trimesh.util.concatenate([bus, dish, strut, *wings, boom])


def _scene(parts: dict):
    import trimesh

    scene = trimesh.Scene()
    for name, mesh in parts.items():
        scene.add_geometry(mesh, geom_name=name, node_name=name)
    return scene


def write_target(name: str, folder: Path) -> tuple[Path, list[str]]:
    """Save target ``name`` under ``folder``; returns its file and the demo flags it needs."""
    folder.mkdir(parents=True, exist_ok=True)
    # Written once: the demo reuses its data only while the mesh file's checksum is the same.
    if name == "rocket-body":
        path = folder / "rocket-body.glb"
        if not path.exists():
            rocket_body_scene().export(path)
        return path, []  # glTF: y up by its format, metres
    if name == "cubesat":
        path = folder / "cubesat.obj"
        if not path.exists():
            cubesat_scene().export(path)
        return path, ["--units", "mm"]
    if name == "servicer":
        path = folder / "servicer.ply"
        if not path.exists():
            servicer_mesh().export(path)
        return path, ["--units", "cm"]
    if name == "relay":
        path = folder / "relay.stl"
        if not path.exists():
            relay_mesh().export(path)
        return path, []  # STL: no units in the format; these are metres
    raise SystemExit(f"unknown target {name!r}; expected one of {', '.join(TARGETS)}")


def start_label(start: str, whole: bool) -> str:
    return start.replace("zoo:", "").replace("/", "_") + ("-whole" if whole else "")


def run_target(name: str, starts: list[str], out: Path, steps: int, meshes: Path, whole: bool,
               lr_ratio: float | None, heatmap_sigma: float | None = None, crop_size: int = RECORD_CROP_SIZE,
               test_rotations: int = 4) -> None:
    folder = out / name
    mesh, flags = write_target(name, meshes / name / "mesh")
    if whole:
        flags = [*flags, "--whole-start"]
    if lr_ratio is not None:
        flags = [*flags, "--lr-ratio", str(lr_ratio)]
    if heatmap_sigma is not None:
        flags = [*flags, "--heatmap-sigma", str(heatmap_sigma)]
    flags = [*flags, "--crop-size", str(crop_size)]  # always: the demo's default for a mesh has changed
    for start in starts:
        label = start_label(start, whole) + (f"-crop{crop_size}" if crop_size != RECORD_CROP_SIZE else "")
        if (folder / f"{label}-summary.json").exists():
            print(f"{name} / {label}: done before, kept")
            continue
        command = [sys.executable, "-m", "spacepose", "demo", "--model", str(mesh), *flags, "--start", start,
                   "--steps", str(steps), "--test-rotations", str(test_rotations), "--out", str(folder / "demo"),
                   "--no-progress"]
        print(" ".join(command), flush=True)
        began = time.time()
        subprocess.run(command, check=True)
        summary = json.loads((folder / "demo" / "summary.json").read_text())
        summary["benchmark_minutes"] = round((time.time() - began) / 60.0, 2)
        (folder / f"{label}-summary.json").write_text(json.dumps(summary, indent=2))
        shutil.copy(folder / "demo" / "comparison.md", folder / f"{label}-comparison.md")


def _input_size_override(plan: dict) -> int | None:
    """The crop side of a run that set it as a config override (before DemoPlan.crop_size)."""
    for override in plan.get("overrides", []):
        if override.startswith("data.input_size="):
            return int(override.split("=", 1)[1].strip("[]").split(",")[0])
    return None


def _row(target: str, summary: dict) -> str:
    res, cam = summary["results"], summary.get("shifted", {}).get("camera", {})
    whole = "" if summary["plan"].get("encoder_only", True) else " (whole model)"
    rate = f", lr x{summary['plan'].get('lr_ratio', 0.5)}"  # runs before the option fine-tuned at x0.5
    sigma = f", sigma {summary['plan'].get('heatmap_sigma') or 2.0:g}"  # runs before it: the preset's 2
    crop = summary["plan"].get("crop_size") or _input_size_override(summary["plan"]) or RECORD_CROP_SIZE
    cells = [target, f"`{summary['plan']['start']}`{whole}{rate}{sigma}, crop {crop}"]
    for label in ("MA", "N-MA"):
        m = res[label]
        cells.append(f"{m['pck10_pred']:.2f} / {m['pck5_pred']:.2f} / {m['e_q_deg']:.2f} / {m['e_q_deg_median']:.2f}")
    for label in ("MA", "N-MA"):
        m = cam.get(label)
        cells.append(f"{m['pck10_pred']:.2f} / {m['e_q_deg']:.2f}" if m else "-")
    smoothed = summary.get("tracking", {}).get("tracked (smoothed)")
    cells.append(f"{smoothed['e_q_deg']:.2f} / {smoothed['e_q_deg_median']:.2f}" if smoothed else "-")
    cells.append(f"{summary['timings']['total_min']:.1f}")
    return "| " + " | ".join(cells) + " |"


def table(outs: list[Path]) -> str:
    """The record's table from every ``<out>/<target>/*-summary.json``."""
    lines = ["| target | start | MA PCK@10 / PCK@5 / E_q mean / median | N-MA same | MA camera look PCK@10 / E_q | "
             "N-MA camera look | MA tracked (smoothed) E_q mean / median | demo minutes |", "|---|---|---|---|---|---|---|---|"]
    for out in outs:
        for summary_path in sorted(out.glob("*/*-summary.json")):
            lines.append(_row(summary_path.parent.name, json.loads(summary_path.read_text())))
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/any"))
    parser.add_argument("--starts", nargs="+",
                        default=["zoo:cpu-single-frame", "zoo:cpu-single-frame-dr", "zoo:cpu-generic",
                                 "zoo:cpu-single-frame-mixed"])
    parser.add_argument("--targets", nargs="+", default=list(TARGETS), choices=TARGETS)
    # The record's plan: the demo's steps and test-time turns when it was made (the demo now runs fewer).
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--test-rotations", type=int, choices=(1, 2, 4), default=4,
                        help="quarter turns the arms' evaluations average (spacepose demo --test-rotations; default 4)")
    parser.add_argument("--whole-start", action="store_true",
                        help="the arms take the start's whole model, not its encoder alone (spacepose demo --whole-start)")
    parser.add_argument("--lr-ratio", type=float, default=None,
                        help="the arms' rate over the cpu preset's train.lr (spacepose demo --lr-ratio; default the demo's)")
    parser.add_argument("--heatmap-sigma", type=float, default=None,
                        help="the arms' heatmap sigma (spacepose demo --heatmap-sigma; default the demo's)")
    parser.add_argument("--crop-size", type=int, default=RECORD_CROP_SIZE,
                        help="the arms' crop side in px (spacepose demo --crop-size; default the cpu preset's "
                             f"{RECORD_CROP_SIZE}, the record's; the demo's mesh plan now runs 80)")
    parser.add_argument("--meshes", type=Path, default=None,
                        help="where the target files are (default OUT); another run's OUT shares its meshes, and "
                             "so its generated data once copied into OUT/<target>/demo")
    parser.add_argument("--table", nargs="*", type=Path, default=None, metavar="OUT",
                        help="print the record's table of these runs' OUT folders (default --out) and stop")
    args = parser.parse_args()
    if args.table is not None:
        print(table(args.table or [args.out]), end="")
        return
    for name in args.targets:
        run_target(name, args.starts, args.out, args.steps, args.meshes or args.out, args.whole_start, args.lr_ratio,
                   args.heatmap_sigma, args.crop_size, args.test_rotations)


if __name__ == "__main__":
    main()
