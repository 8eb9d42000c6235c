"""The user's own spacecraft: a mesh file in, a dataset out, trained and evaluated on.

The mesh is built with trimesh from primitives (a gold box bus, two blue panels of different
lengths, a white cylinder antenna off-centre, thick enough to be drawn at 96 x 72: no symmetry) and saved as GLB and OBJ (+MTL).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from spacepose import geometry  # noqa: E402
from spacepose.config import ConfigError  # noqa: E402
from spacepose.data import load_dataset  # noqa: E402
from spacepose.data.records import DataError, extras_path  # noqa: E402
from spacepose.data.table import read_points_json  # noqa: E402
from spacepose.data.validate import validate_dataset
from spacepose.synthetic import mesh_model  # noqa: E402
from spacepose.synthetic.appearance import AppearanceRanges, sample_materials  # noqa: E402
from spacepose.synthetic.mesh_model import (  # noqa: E402
    KEYPOINT_SEPARATION,
    Y_UP_TO_Z_UP,
    corner_strength,
    exposure,
    fibonacci_directions,
    load_spacecraft,
)
from spacepose.synthetic.writer import (  # noqa: E402
    GeneratorOptions,
    generate_dataset,
    resolve_target,
)

# The cpu preset cut down to a test's size (as tests/test_train.py does).
TINY = [
    "data.input_size=[32,32]", "data.gap=2", "data.workers=0",
    "model.encoder.patch_size=8", "model.head.num_deconv=1", "model.encoder.embed_dim=32",
    "model.encoder.depth=1", "model.encoder.num_heads=2", "model.fusion.num_heads=2",
    "model.head.deconv_channels=16", "model.head.fusion_channels=8", "model.head.dilations=[1,2]",
    "train.batch_size=4", "train.warmup_steps=1", "train.threads=1", "train.log_every=1",
    "eval.batch_size=8", "train.warm_start=0", "eval.test_rotations=1", "train.steps=2",
]


def _pbr(mesh, rgba, metallic: float, roughness: float, name: str):
    from trimesh.visual.material import PBRMaterial

    mesh.visual = trimesh.visual.TextureVisuals(
        material=PBRMaterial(name=name, baseColorFactor=rgba, metallicFactor=metallic, roughnessFactor=roughness))
    return mesh


def spacecraft_scene(scale: float = 1.0):
    """The test spacecraft (file units: metres x ``scale``), Z up, about 2.1 m tall."""
    move = trimesh.transformations.translation_matrix
    box, cylinder = trimesh.creation.box, trimesh.creation.cylinder
    s = scale
    parts = {
        "bus": _pbr(box(np.array([0.6, 0.7, 0.8]) * s), [0.6, 0.45, 0.1, 1.0], 0.8, 0.4, "gold"),
        "panel_long": _pbr(box(np.array([0.03, 0.7, 0.6]) * s, move(np.array([0, 0.8, 0]) * s)),
                           [0.05, 0.05, 0.2, 1.0], 0.1, 0.2, "cells"),
        "panel_short": _pbr(box(np.array([0.03, 0.5, 0.6]) * s, move(np.array([0, -0.7, 0.05]) * s)),
                            [0.05, 0.05, 0.2, 1.0], 0.1, 0.2, "cells"),
        "antenna": _pbr(cylinder(0.1 * s, 0.4 * s, transform=move(np.array([0.15, 0.2, 0.6]) * s)),
                        [0.8, 0.8, 0.8, 1.0], 0.0, 0.6, "white"),
    }
    scene = trimesh.Scene()
    for name, mesh in parts.items():
        scene.add_geometry(mesh, geom_name=name, node_name=name)
    return scene


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("meshes")
    scene = spacecraft_scene()
    scene.export(root / "craft.glb")
    (root / "obj").mkdir()
    scene.export(root / "obj" / "craft.obj")  # writes obj/material.mtl beside it
    (root / "cm").mkdir()
    spacecraft_scene(scale=100.0).export(root / "cm" / "craft.glb")
    return {"glb": root / "craft.glb", "obj": root / "obj" / "craft.obj", "glb_cm": root / "cm" / "craft.glb"}


@pytest.fixture(scope="module")
def dataset_root(meshes, tmp_path_factory) -> Path:
    options = GeneratorOptions(sequences=3, frames=6, width=96, height=72, seed=4, splits=(1.0, 1.0, 1.0),
                               workers=1, extras=("mask", "depth"), model=str(meshes["glb"]))
    return generate_dataset(tmp_path_factory.mktemp("mesh-data") / "data", options, progress=False)


# ------------------------------------------------------------------------------------------ loading


def test_glb_and_obj_give_the_same_body_with_their_materials(meshes):
    glb = load_spacecraft(meshes["glb"])  # up "y", the glTF default: +Y up turned to +Z
    obj = load_spacecraft(meshes["obj"], up="y")
    assert glb.record["up"] == "y" and "default" in glb.record["up_from"]
    np.testing.assert_allclose(np.asarray(glb.record["mesh_to_body"])[:3, :3], Y_UP_TO_Z_UP)
    np.testing.assert_allclose(glb.record["bounds_m"], obj.record["bounds_m"], atol=1e-6)
    as_file = load_spacecraft(meshes["obj"])  # up "z" by default: the file's axes
    assert as_file.record["up"] == "z"
    np.testing.assert_allclose(np.asarray(as_file.record["mesh_to_body"]), np.eye(4))
    np.testing.assert_allclose(as_file.record["bounds_m"], [[-0.3, -0.95, -0.4], [0.3, 1.15, 0.8]], atol=1e-6)
    # One part per geometry: the GLB's four primitives; the OBJ's three materials (two panels share one).
    assert [p.name for p in glb.parts.values()] == ["bus", "panel_long", "panel_short", "antenna"]
    assert sorted(p.name for p in obj.parts.values()) == ["cells", "gold", "white"]
    gold = glb.record["parts"]["1"]
    assert gold["material_source"] == "gltf-pbr" and not gold["two_sided"]
    # metallic 0.8, roughness 0.4: exponent 2 / 0.16^2 - 2 (trimesh writes the same as the MTL's Ns).
    assert glb.parts[1].material.shininess == pytest.approx(76.125, abs=0.5)
    obj_gold = next(p for p in obj.parts.values() if p.name == "gold").material
    assert obj_gold.shininess == pytest.approx(76.125, abs=1e-3)
    np.testing.assert_allclose(obj_gold.albedo, [0.6, 0.45, 0.1], atol=3e-3)  # Kd
    assert all(np.isclose(np.linalg.norm(glb.mesh.normals, axis=1), 1.0, atol=1e-5))


def test_units_scale_the_body_to_metres_and_the_scene_with_it(meshes):
    in_m = load_spacecraft(meshes["glb"])
    in_cm = load_spacecraft(meshes["glb_cm"], units="cm")
    np.testing.assert_allclose(in_cm.keypoints, in_m.keypoints, atol=1e-6)
    assert in_cm.record["mesh_to_body"][0][0] == pytest.approx(0.01)
    _, options = resolve_target(GeneratorOptions(model=str(meshes["glb"]), units="m"))
    ratio = in_m.bounding_radius / mesh_model.reference_radius()
    assert options.scene_scale == pytest.approx(ratio)
    assert options.range_m == pytest.approx((3.5 * ratio, 12.0 * ratio))
    assert options.distance_thresholds_m == pytest.approx((6.0 * ratio, 9.0 * ratio))
    assert resolve_target(options)[1] == options  # resolving twice changes nothing


def test_the_origin_stays_unless_recentred_and_a_far_origin_warns(tmp_path):
    box = trimesh.creation.box((1.0, 1.2, 1.4))
    box.apply_translation([3.0, 0.0, 0.0])
    box.export(tmp_path / "off.stl")
    as_is = load_spacecraft(tmp_path / "off.stl", keypoints="auto:8")
    np.testing.assert_allclose(as_is.record["bounds_m"], [[2.5, -0.6, -0.7], [3.5, 0.6, 0.7]], atol=1e-9)
    assert "--recentre" in as_is.record["warnings"][-1]
    moved = load_spacecraft(tmp_path / "off.stl", keypoints="auto:8", recentre=True)
    assert moved.record["recentred"] and np.asarray(moved.record["mesh_to_body"])[0, 3] == pytest.approx(-3.0)
    np.testing.assert_allclose(moved.keypoints, as_is.keypoints - [3.0, 0.0, 0.0], atol=1e-6)
    assert not any("origin" in w for w in moved.record["warnings"])


def test_watertight_parts_are_turned_outward_and_open_ones_drawn_both_sides(tmp_path):
    inward = trimesh.creation.box((1.0, 1.2, 1.4))
    inward.faces = inward.faces[:, ::-1]
    inward.export(tmp_path / "inward.stl")
    model = load_spacecraft(tmp_path / "inward.stl", keypoints="auto:8")
    assert model.record["parts"]["1"]["faces_flipped"] == 12 and not model.record["parts"]["1"]["two_sided"]
    centres = model.mesh.triangles().mean(axis=1)
    normals = model.mesh.normals.reshape(-1, 3, 3)[:, 0]
    assert np.all(np.einsum("ij,ij->i", normals, centres) > 0)  # outward, about the origin
    cross = np.cross(*(model.mesh.triangles()[:, k] - model.mesh.triangles()[:, 0] for k in (1, 2)))
    assert np.all(np.einsum("ij,ij->i", cross, normals) > 0)  # counter-clockwise seen from outside

    open_box = trimesh.creation.box((1.0, 1.2, 1.4))
    open_box.faces = open_box.faces[2:]
    open_box.export(tmp_path / "open.ply")
    model = load_spacecraft(tmp_path / "open.ply", keypoints="auto:8")
    part = model.record["parts"]["1"]
    assert part["two_sided"] and part["triangles"] == 2 * 10
    normals = model.mesh.normals.reshape(-1, 3, 3)[:, 0]
    np.testing.assert_allclose(normals[:10], -normals[10:], atol=1e-6)


def test_face_colours_make_parts_and_many_parts_merge_by_material(tmp_path):
    box = trimesh.creation.box((1.0, 1.2, 1.4))
    colours = np.tile([200, 150, 40, 255], (12, 1)).astype(np.uint8)
    colours[:4] = [20, 20, 90, 255]
    box.visual.face_colors = colours
    box.export(tmp_path / "coloured.ply")
    model = load_spacecraft(tmp_path / "coloured.ply", keypoints="auto:8")
    assert len(model.parts) == 2 and {r["material_source"] for r in model.record["parts"].values()} == {"face-colours"}

    scene = trimesh.Scene()
    for k in range(20):  # 20 geometries of two materials, more than the renderer's 15 part ids
        cube = _pbr(trimesh.creation.box((0.1, 0.1, 0.1), trimesh.transformations.translation_matrix([0.2 * k, 0.05 * k**1.3, 0])),
                    [0.9, 0.1, 0.1, 1.0] if k % 2 else [0.1, 0.9, 0.1, 1.0], 0.0, 0.5, f"m{k % 2}")
        scene.add_geometry(cube, geom_name=f"cube{k:02d}", node_name=f"cube{k:02d}")
    scene.export(tmp_path / "many.glb")
    model = load_spacecraft(tmp_path / "many.glb", up="z")
    assert sorted(p.name for p in model.parts.values()) == ["m0", "m1"]
    assert any("merged by material" in note for note in model.record["notes"])


def test_auto_keypoints_are_spread_salient_named_and_warn_on_symmetry(meshes, tmp_path):
    model = load_spacecraft(meshes["obj"], keypoints="auto:11")
    points = model.keypoints
    assert points.shape == (11, 3) and len(model.keypoint_names) == 11
    assert all(name.startswith(f"kp{i:02d}_") for i, name in enumerate(model.keypoint_names))
    # Every keypoint is a vertex of the mesh, and they are spread out.
    vertices = model.mesh.positions.astype(np.float64)
    assert all(np.min(np.linalg.norm(vertices - p, axis=1)) < 1e-9 for p in points)
    spacing = np.linalg.norm(points[:, None] - points[None], axis=2) + np.eye(11) * 9
    assert spacing.min() > 0.1
    # Both panels' outer corners are among them; the antenna, a cylinder, has no corner (which of
    # its rim's vertices is which depends on the faceting), so none is on it.
    assert points[:, 1].max() == pytest.approx(1.15) and points[:, 1].min() == pytest.approx(-0.95)
    assert not any(name.endswith("_white") for name in model.keypoint_names)
    assert model.record["warnings"] == [] and model.record["lookalikes"] == []

    trimesh.creation.box((1.0, 1.0, 1.0)).export(tmp_path / "cube.stl")
    cube = load_spacecraft(tmp_path / "cube.stl", keypoints="auto:8")
    assert cube.record["lookalikes"] and "nearly symmetric" in cube.record["warnings"][0]


def test_corner_strength_and_exposure_known_answers():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    points, strength = corner_strength(box.triangles, 0.05)
    assert len(points) == 8 and np.allclose(strength, 1.0 / 3.0)
    # A cylinder's rim is an edge: weak against a box corner; a cone's apex is a corner, sin^2 of
    # its half-angle (the normals' component along the axis).
    cylinder = trimesh.creation.cylinder(0.5, 1.0, sections=32)
    assert corner_strength(cylinder.triangles, 0.05)[1].max() < 0.05
    cone = trimesh.creation.cone(0.3, 1.0, sections=32)
    points, strength = corner_strength(cone.triangles, 0.05)
    assert strength[np.argmax(points[:, 2])] == pytest.approx(np.sin(np.arctan(0.3)) ** 2, rel=0.02)
    # Seen from 7/8 of the sphere at a box's corner (to the sampling), from none inside another box.
    directions = fibonacci_directions(400)
    inner = np.array([[0.1, 0.1, 0.1]])
    seen = exposure(np.vstack([[0.5, 0.5, 0.5], inner]), box.triangles, directions, 1e-6)
    assert seen[0] == pytest.approx(7 / 8, abs=0.03) and seen[1] == 0.0



def test_a_dense_mesh_keeps_the_exact_corners_in_bounded_memory(monkeypatch):
    # A finely tessellated box with a dish: the dense path (a coarse pass, then exact sums for the
    # screened vertices, in slices of pairs) finds the strengths one exact pass finds.
    body = trimesh.creation.box((1.0, 0.6, 0.4)).subdivide().subdivide()
    dish = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    dish.apply_translation((0.0, 0.0, 0.5))
    triangles = trimesh.util.concatenate([body, dish]).triangles
    points, exact = corner_strength(triangles, 0.05)
    monkeypatch.setattr(mesh_model, "MAX_EXACT_POINTS", 50)
    monkeypatch.setattr(mesh_model, "MAX_NEIGHBOUR_PAIRS", 64)
    points_dense, screened = corner_strength(triangles, 0.05)
    assert len(points) > 50 and np.array_equal(points, points_dense)
    strong = exact >= 0.1 * exact.max()  # the candidates auto keypoints may take
    assert strong.sum() >= 8 and np.allclose(screened[strong], exact[strong])
    assert np.all(screened[~strong] < 0.1 * exact.max())

def test_auto_keypoints_are_apart_and_fewer_when_the_object_lacks_corners(tmp_path):
    # A box with a small lens on one face: the lens's sharp rim gives at most one keypoint.
    move = trimesh.transformations.translation_matrix
    body = trimesh.creation.box((0.4, 0.6, 1.0))
    lens = trimesh.creation.box((0.05, 0.05, 0.04), move([0.0, 0.0, 0.52]))
    trimesh.util.concatenate([body, lens]).export(tmp_path / "lens.stl")
    model = load_spacecraft(tmp_path / "lens.stl", keypoints="auto:11")
    points = model.keypoints
    diagonal = np.linalg.norm([0.4, 0.6, 1.04])
    spacing = np.linalg.norm(points[:, None] - points[None], axis=2) + np.eye(len(points)) * 9
    assert spacing.min() >= KEYPOINT_SEPARATION * diagonal - 1e-9
    assert (points[:, 2] > 0.5).sum() <= 1
    # 8 body corners and the lens: fewer than asked, said in the record's notes.
    assert len(points) == 9 and "9 keypoints" in model.record["notes"][-1]


def test_user_keypoints_are_read_in_the_body_frame_and_checked(meshes, tmp_path):
    points = [[0.3, 0.35, 0.4], [-0.3, -0.35, 0.4], [0.3, -0.35, -0.4], [0.18, 0.23, 0.8], [0.0, 1.15, 0.3]]
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"keypoints": points, "names": list("abcde")}))
    model = load_spacecraft(meshes["obj"], keypoints=str(path))
    np.testing.assert_allclose(model.keypoints, points)
    assert model.keypoint_names == list("abcde")
    # The same points in millimetres are outside the body's bounds; the message names the file.
    in_mm = tmp_path / "mm.json"
    in_mm.write_text(json.dumps({"keypoints": (np.asarray(points) * 1000).tolist()}))
    with pytest.raises(DataError, match="mm.json.*outside the bounds of craft.obj"):
        load_spacecraft(meshes["obj"], keypoints=str(in_mm))


def _bad(tmp_path: Path, name: str) -> tuple[Path, dict]:
    """A bad input by name: (mesh path, load_spacecraft keywords)."""
    good = tmp_path / "good.stl"
    trimesh.creation.box((1.0, 1.2, 1.4)).export(good)
    if name == "unreadable":
        (tmp_path / "bad.glb").write_bytes(b"not a glb file at all")
        return tmp_path / "bad.glb", {}
    if name == "empty":
        (tmp_path / "empty.obj").write_text("")
        return tmp_path / "empty.obj", {}
    if name == "no faces":
        trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(tmp_path / "cloud.ply")
        return tmp_path / "cloud.ply", {}
    if name == "non-finite":
        (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
        return tmp_path / "nan.obj", {}
    if name == "too small":
        return good, {"units": "mm"}
    if name == "too large":
        trimesh.creation.box((300.0, 120.0, 140.0)).export(tmp_path / "huge.stl")
        return tmp_path / "huge.stl", {}
    if name == "missing":
        return tmp_path / "missing.obj", {}
    if name == "format":
        (tmp_path / "craft.dae").write_text("<COLLADA/>")
        return tmp_path / "craft.dae", {}
    points = {"few keypoints": [[0.5, 0.6, 0.7], [-0.5, 0.6, 0.7], [0.5, -0.6, 0.7]],
              "outside": [[0.5, 0.6, 0.7], [-0.5, 0.6, 0.7], [0.5, -0.6, 0.7], [5.0, 0.0, 0.0]]}[name]
    (tmp_path / "points.json").write_text(json.dumps({"keypoints": points}))
    return good, {"keypoints": str(tmp_path / "points.json")}


@pytest.mark.parametrize("name, names_file, expected", [
    ("unreadable", "bad.glb", "cannot read the mesh"),
    ("empty", "empty.obj", "no faces"),
    ("no faces", "cloud.ply", "no faces"),
    ("non-finite", "nan.obj", "non-finite"),
    ("too small", "good.stl", "largest extent is 0.0014 m; expected 0.01 m to 100 m; with --units m"),
    ("too large", "huge.stl", "largest extent is 300 m; expected 0.01 m to 100 m"),
    ("missing", "missing.obj", "not found"),
    ("format", "craft.dae", "expected one of .obj, .stl, .ply, .gltf, .glb"),
    ("few keypoints", "points.json", "3 distinct keypoints; expected at least 4"),
    ("outside", "points.json", "outside the bounds of good.stl"),
])
def test_bad_inputs_are_one_line_errors_naming_the_file(tmp_path, name, names_file, expected):
    path, keywords = _bad(tmp_path, name)
    with pytest.raises(DataError) as error:
        load_spacecraft(path, **keywords)
    message = str(error.value)
    assert names_file in message and expected in message and "\n" not in message


def test_bad_options_are_config_errors_and_the_cli_prints_one_line(meshes, tmp_path, capsys):
    from spacepose.cli import main

    for keywords, expected in (({"keypoints": "auto:2"}, "auto:N with 4 <= N"), ({"units": "km"}, "--units 'km'"),
                               ({"up": "x"}, "--up 'x'")):
        with pytest.raises(ConfigError, match=expected):
            load_spacecraft(meshes["glb"], **keywords)
    (tmp_path / "bad.glb").write_bytes(b"nonsense")
    out = tmp_path / "out"
    assert main(["generate", "--out", str(out), "--model", str(tmp_path / "bad.glb"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.glb: cannot read the mesh" in err and not out.exists()
    assert main(["generate", "--out", str(out), "--units", "cm", "--no-progress"]) == 2
    assert "--units" in capsys.readouterr().err and not out.exists()


def test_the_built_in_model_keeps_its_record():
    options = GeneratorOptions()
    assert not {"model", "units", "up", "keypoints", "recentre", "scene_scale"} & set(options.to_json())
    model, resolved = resolve_target(options)
    assert resolved is options and model.name == "proba2-like"
    with pytest.raises(ConfigError, match="model"):
        GeneratorOptions(units="cm").validate()


def test_randomized_looks_draw_every_mesh_part(meshes):
    model = load_spacecraft(meshes["glb"])
    drawn = sample_materials(np.random.default_rng(0), model.parts, AppearanceRanges())
    assert sorted(drawn) == sorted(model.parts)
    assert any(drawn[k] != model.parts[k].material for k in drawn)


# ------------------------------------------------------------------------------------------ dataset


def test_dataset_labels_record_and_points_round_trip(dataset_root, meshes):
    dataset = load_dataset(dataset_root)
    report = validate_dataset(dataset)
    assert report.ok, report.problems
    info = json.loads((dataset_root / "dataset.json").read_text())
    mesh = info["generator"]["mesh"]
    assert info["generator"]["model"] == "mesh:craft.glb" and info["num_keypoints"] == 11
    assert mesh["up"] == "y" and mesh["units"] == "m" and len(mesh["parts"]) == 4
    assert set(mesh["keypoint_visible_share"]) == set(dataset.keypoint_names)
    assert all(0.0 <= v <= 1.0 for v in mesh["keypoint_visible_share"].values())
    assert info["generator"]["options"]["scene_scale"] == pytest.approx(mesh["scene_scale"])
    # points.json holds the model's keypoints and reads back as the same model's keypoints.
    points, names = read_points_json(dataset_root / "points.json")
    model = load_spacecraft(meshes["glb"], keypoints=str(dataset_root / "points.json"))
    np.testing.assert_array_equal(model.keypoints, points)
    assert model.keypoint_names == names == dataset.keypoint_names
    # Labels: exact projections; every visible keypoint falls on the rendered mask (within 2 pixels:
    # corners sit on its edge), as tests/test_synthetic_dataset.py holds for the built-in model.
    seen = 0
    for split in dataset.splits.values():
        for sequence in split:
            for frame in sequence.frames:
                expected = geometry.project_points(frame.q, frame.t, dataset.keypoints_3d, dataset.camera.K)
                np.testing.assert_allclose(frame.keypoints_2d, expected, atol=1e-3)
                mask = cv2.imread(str(extras_path(dataset.extras_root, frame, "mask")), cv2.IMREAD_UNCHANGED) > 0
                for (u, v), visible in zip(frame.keypoints_2d, frame.visibility):
                    if visible:
                        col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
                        assert mask[max(row - 2, 0): row + 3, max(col - 2, 0): col + 3].any()
                        seen += 1
    assert seen > 0


def test_restyle_refuses_the_polygon_looks_of_another_model(dataset_root, tmp_path):
    from spacepose.synthetic.restyle import restyle_dataset

    with pytest.raises(ConfigError, match="expected --look camera"):
        restyle_dataset(dataset_root, tmp_path / "restyled", "polygons", workers=1, progress=False)
    assert not (tmp_path / "restyled").exists()


def test_a_mesh_in_other_units_gives_the_same_images(meshes, tmp_path):
    """All lengths scale together (range, clip planes, tolerances): centimetres render as metres."""
    common = dict(sequences=1, frames=3, width=96, height=72, seed=2, splits=(1.0, 0.0, 0.0), workers=1,
                  extras=("mask",))
    a = generate_dataset(tmp_path / "m", GeneratorOptions(model=str(meshes["glb"]), **common), progress=False)
    b = generate_dataset(tmp_path / "cm", GeneratorOptions(model=str(meshes["glb_cm"]), units="cm", **common),
                         progress=False)
    da, db = load_dataset(a), load_dataset(b)
    for fa, fb in zip(da.splits["train"][0].frames, db.splits["train"][0].frames):
        np.testing.assert_allclose(fa.t, fb.t, rtol=1e-6)
        np.testing.assert_allclose(fa.keypoints_2d, fb.keypoints_2d, atol=1e-3)
        assert np.array_equal(fa.visibility, fb.visibility)
        ma = cv2.imread(str(extras_path(da.extras_root, fa, "mask")), cv2.IMREAD_UNCHANGED) > 0
        mb = cv2.imread(str(extras_path(db.extras_root, fb, "mask")), cv2.IMREAD_UNCHANGED) > 0
        assert (ma & mb).sum() / (ma | mb).sum() > 0.97


def test_generate_train_evaluate_track_export_on_the_mesh(dataset_root, tmp_path, capsys, caplog):
    """The README's path for a new target: train from the mesh start's encoder, then evaluate,
    track and export (the cpu preset's own architecture, so that the zoo encoder fits)."""
    from spacepose.cli import main
    from spacepose.pipeline.demo import MESH_START
    from spacepose.weights.checkpoint import load_checkpoint

    caplog.set_level(logging.INFO, logger="spacepose")
    run, report = tmp_path / "run", tmp_path / "eval"
    cpu_architecture = [o for o in TINY if not o.startswith(("model.", "data.input_size"))]
    assert main(["train", "--config", "cpu", "--data", str(dataset_root), "--out", str(run), "--no-progress",
                 f"model.encoder.weights={MESH_START}", *cpu_architecture]) == 0  # the mesh's 11 keypoints
    assert (run / "best.pt").is_file()
    assert "note: num_keypoints = 11, the dataset's" in capsys.readouterr().out
    assert load_checkpoint(run / "best.pt")["config"]["model"]["encoder"]["weights"] == MESH_START
    loads = [r for r in caplog.records if r.getMessage().startswith("encoder weights from")]
    assert loads and all(r.levelname == "INFO" for r in loads)  # every encoder tensor matched
    assert main(["evaluate", "--checkpoint", str(run / "best.pt"), "--data", str(dataset_root), "--split", "test",
                 "--out", str(report), "--device", "cpu", "--overlays", "1"]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["evaluation"]["frames"] == 6 and "pck10_pred" in metrics["metrics"]
    assert main(["track", "--checkpoint", str(run / "best.pt"), "--data", str(dataset_root), "--split", "test",
                 "--out", str(tmp_path / "track"), "--device", "cpu"]) == 0
    assert (tmp_path / "track" / "poses.csv").is_file()
    try:
        import onnx  # noqa: F401  (the test and export extras)
        import onnxruntime  # noqa: F401
    except ImportError:
        return
    assert main(["export", "--checkpoint", str(run / "best.pt"), "--out", str(tmp_path / "craft.onnx")]) == 0
    assert (tmp_path / "craft.onnx").stat().st_size > 0


def test_cli_generate_prints_the_mesh_summary(meshes, tmp_path, capsys):
    from spacepose.cli import main

    out = tmp_path / "cli"
    assert main(["generate", "--out", str(out), "--model", str(meshes["obj"]), "--sequences", "1", "--frames", "2",
                 "--size", "96x72", "--workers", "1", "--keypoints", "auto:6", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "axes as in the file" in printed and "keypoint visible in" in printed and "kp05_" in printed
    assert len(read_points_json(out / "points.json")[0]) == 6


def test_the_demo_plan_carries_the_mesh(meshes, tmp_path, monkeypatch):
    from spacepose.cli import demo as demo_cli
    from spacepose.pipeline import demo
    from spacepose.synthetic import writer

    captured = []
    monkeypatch.setattr(writer, "generate_dataset", lambda out, options, progress: captured.append(options) or out)
    plan = demo.DemoPlan(sequences=4, val_sequences=1, test_sequences=1, model=str(meshes["glb"]), units="m",
                         keypoints="auto:9", shifted_looks=("camera",))
    demo.generate_demo_data(tmp_path, plan, progress=False)
    demo.generate_long_data(tmp_path, plan, progress=False)
    assert [(o.model, o.units, o.keypoints) for o in captured] == [(str(meshes["glb"]), "m", "auto:9")] * 2
    assert plan.start == demo.ZOO_START
    arms = demo.plan_for_dataset(plan, argparse.Namespace(num_keypoints=9))
    assert all(demo.stage_config(arms, stage).num_keypoints == 9 for stage in demo.demo_stages(arms, tmp_path))
    with pytest.raises(ConfigError, match="polygon looks"):
        demo.DemoPlan(model=str(meshes["glb"]))

    plans = []
    monkeypatch.setattr(demo, "run_demo", lambda out, plan, progress, minutes: plans.append(plan))
    parser = argparse.ArgumentParser()
    demo_cli.add_arguments(parser)
    demo_cli.run(parser.parse_args(["--model", str(meshes["glb"]), "--units", "cm", "--keypoints", "auto:7"]))
    assert (plans[0].model, plans[0].units, plans[0].keypoints, plans[0].shifted_looks, plans[0].start) == (
        str(meshes["glb"]), "cm", "auto:7", ("camera",), demo.CROP_80_START)
    demo_cli.run(parser.parse_args([]))
    demo_cli.run(parser.parse_args(["--model", str(meshes["glb"]), "--start", "zoo:cpu-single-frame"]))
    assert [p.start for p in plans[1:]] == [demo.ZOO_START, "zoo:cpu-single-frame"]  # Proba-2 keeps its start
    # A mesh's arms read 80-px crops from the start trained on them; the built-in model keeps the preset's.
    assert [p.crop_size for p in plans] == [demo.MESH_CROP_SIZE, None, demo.MESH_CROP_SIZE]
    # A mesh's plan draws more scenes; the built-in model's keeps its 600 (and its record).
    assert [p.sequences for p in plans] == [demo.MESH_SEQUENCES, 600, demo.MESH_SEQUENCES]
    # A mesh's arms fine-tune at the preset's whole rate, the built-in model's at half (unchanged).
    assert [p.lr_ratio for p in plans] == [demo.MESH_LR_RATIO, demo.LR_RATIO, demo.MESH_LR_RATIO]
    demo_cli.run(parser.parse_args(["--model", str(meshes["glb"]), "--lr-ratio", "0.5"]))
    assert plans[-1].lr_ratio == 0.5
    # ...and with narrower heatmaps; the built-in model keeps the preset's.
    assert [p.heatmap_sigma for p in plans] == [demo.MESH_HEATMAP_SIGMA, None, demo.MESH_HEATMAP_SIGMA, demo.MESH_HEATMAP_SIGMA]
    configs = [demo.stage_config(p, demo.demo_stages(p, tmp_path)[0]) for p in plans[:2]]
    assert [c.data.heatmap.sigma for c in configs] == [demo.MESH_HEATMAP_SIGMA, 2.0]
    # other heatmaps, another confidence scale: the tracker reads its thresholds on the model's own
    assert [c.track.confidence_scale for c in configs] == ["validation", "absolute"]
    assert [tuple(c.data.input_size) for c in configs] == [(demo.MESH_CROP_SIZE,) * 2, (64, 64)]
    demo_cli.run(parser.parse_args(["--heatmap-sigma", "1.5"]))
    assert plans[-1].heatmap_sigma == 1.5
    demo_cli.run(parser.parse_args(["--model", str(meshes["glb"]), "--crop-size", "64"]))  # the plan before
    assert (plans[-1].crop_size, plans[-1].start) == (64, demo.MESH_START)
    with pytest.raises(ConfigError, match="--heatmap-sigma"):
        demo.DemoPlan(heatmap_sigma=0.1)
    with pytest.raises(ConfigError, match="--model"):
        demo_cli.run(parser.parse_args(["--units", "cm"]))
