"""Domain randomisation: the randomized look, its camera effects, its ranges and its refusals."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from spacepose.cli import generate as cli
from spacepose.config import ConfigError
from spacepose.synthetic import appearance
from spacepose.synthetic.appearance import (
    AppearanceRanges,
    CameraLook,
    sample_appearance,
)
from spacepose.synthetic.camera_effects import apply_camera, disc_kernel
from spacepose.synthetic.spacecraft import proba2_model
from spacepose.synthetic.writer import GeneratorOptions, generate_dataset


def _tiny(**changes) -> GeneratorOptions:
    return GeneratorOptions(**{"sequences": 3, "frames": 3, "width": 96, "height": 72, "seed": 11, "workers": 1,
                               "splits": (1.0, 1.0, 1.0), **changes})


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def looks(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("looks")
    return {name: generate_dataset(root / name, _tiny(appearance=name), progress=False)
            for name in ("default", "randomized", "mixed")}


def test_randomized_keeps_the_poses_and_labels_and_changes_the_images(looks):
    default, randomized = _files(looks["default"]), _files(looks["randomized"])
    assert default.keys() == randomized.keys()
    for name in ("train.csv", "val.csv", "test.csv", "camera.json", "points.json"):
        assert default[name] == randomized[name], name  # same trajectories, same exact labels
    images = [k for k in default if k.startswith("images/")]
    assert images and all(default[k] != randomized[k] for k in images)


def test_dataset_json_records_each_sequence_look(looks):
    info = json.loads((looks["randomized"] / "dataset.json").read_text())
    options = info["generator"]["options"]
    assert options["appearance"] == "randomized" and options["appearance_ranges"]["exposure"] == [0.5, 2.2]
    for entry in info["sequences"].values():
        look = entry["appearance"]
        assert look["background"] in appearance.BACKGROUND_KINDS
        assert set(look["camera"]) >= {"gamma", "read_noise", "defocus_px", "bloom", "vignetting", "jpeg_quality"}
        assert len(look["materials"]) == len(proba2_model().parts)
    default_info = json.loads((looks["default"] / "dataset.json").read_text())
    assert "appearance" not in default_info["generator"]["options"]  # the default's record is as before


def test_mixed_takes_each_sequence_from_the_default_or_the_randomized_dataset(looks):
    default, randomized, mixed = (_files(looks[name]) for name in ("default", "randomized", "mixed"))
    assert mixed.keys() == default.keys()
    for name in ("train.csv", "val.csv", "test.csv", "camera.json", "points.json"):
        assert mixed[name] == default[name], name
    sequences = json.loads((looks["mixed"] / "dataset.json").read_text())["sequences"]
    for index, name in enumerate(sorted(sequences)):
        source = randomized if index % 2 == 1 else default
        images = [k for k in mixed if k.startswith(f"images/{name}/")]
        assert images and all(mixed[k] == source[k] for k in images), name
        assert ("appearance" in sequences[name]) == (index % 2 == 1), name


def test_randomized_same_seed_same_bytes_whatever_the_workers(tmp_path, looks):
    two = _files(generate_dataset(tmp_path / "two", _tiny(appearance="randomized", workers=2), progress=False))
    assert two == _files(looks["randomized"])


def test_the_draws_cover_every_kind_within_their_ranges():
    ranges = AppearanceRanges()
    parts = proba2_model().parts
    draws = [sample_appearance(appearance.appearance_rng(0, i), parts, np.array([0.0, 0.0, 8.0]), ranges)
             for i in range(300)]
    kinds = [d.background for d in draws]
    assert set(kinds) == set(appearance.BACKGROUND_KINDS)
    lab = np.mean([d.spot is not None for d in draws])
    assert abs(lab - ranges.lab_probability) < 0.07
    assert all(ranges.exposure[0] <= d.exposure <= ranges.exposure[1] for d in draws)
    assert all(ranges.gamma[0] <= d.camera.gamma <= ranges.gamma[1] for d in draws)
    assert all(0 <= c <= 1 for d in draws for m in d.materials.values() for c in m.albedo)
    # Aimed at the target: the lamp's axis passes through it.
    for d in draws:
        if d.spot is not None:
            to_target = np.array([0.0, 0.0, 8.0]) - np.array(d.spot.position)
            assert np.dot(to_target / np.linalg.norm(to_target), d.spot.direction) > 0.999


def test_ranges_refuse_values_out_of_bounds_naming_the_key():
    with pytest.raises(ConfigError, match="exposure.*low <= high"):
        AppearanceRanges(exposure=(2.0, 1.0)).validate()
    with pytest.raises(ConfigError, match=r"gamma.*\[1.0, 4.0\]"):
        AppearanceRanges(gamma=(0.5, 2.0)).validate()
    with pytest.raises(ConfigError, match="lab_probability"):
        AppearanceRanges(lab_probability=1.5).validate()
    with pytest.raises(ConfigError, match=r"texture_contrast.*\[0.0, 1.0\]"):
        AppearanceRanges(texture_contrast=(0.5, 1.5)).validate()
    with pytest.raises(ConfigError, match="flat_shading_probability"):
        AppearanceRanges(flat_shading_probability=-0.1).validate()
    with pytest.raises(ConfigError, match="appearance.*default or randomized"):
        GeneratorOptions(appearance="cartoon").validate()
    with pytest.raises(ConfigError, match="jpeg_quality"):
        GeneratorOptions(appearance="randomized", appearance_ranges=AppearanceRanges(jpeg_quality=(1.0, 50.0))).validate()


def test_cli_parses_and_refuses_ranges():
    assert cli.parse_appearance_range("exposure=0.5,2") == ("exposure", (0.5, 2.0))
    assert cli.parse_appearance_range("lab_probability=0.3") == ("lab_probability", 0.3)
    with pytest.raises(argparse.ArgumentTypeError, match="expected one of .*exposure"):
        cli.parse_appearance_range("exposur=0.5,2")
    with pytest.raises(argparse.ArgumentTypeError, match="exposure=LOW,HIGH"):
        cli.parse_appearance_range("exposure=0.5")
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["--out", "x", "--appearance", "randomized", "--appearance-range", "gamma=2,2.5"])
    options = cli.options_from_args(args)
    assert options.appearance == "randomized" and options.appearance_ranges.gamma == (2.0, 2.5)
    assert cli.run(parser.parse_args(["--out", "x", "--appearance-range", "gamma=2,2.5"])) == 2  # needs a varied look
    mixed = cli.options_from_args(parser.parse_args(["--out", "x", "--appearance", "mixed", "--appearance-range",
                                                     "gamma=2,2.5"]))
    assert mixed.appearance == "mixed" and mixed.appearance_ranges.gamma == (2.0, 2.5)


def _test_image() -> np.ndarray:
    rng = np.random.default_rng(0)
    image = np.zeros((48, 64, 3), dtype=np.uint8)
    image[10:30, 20:40] = 140
    image[18:22, 28:32] = 255  # a highlight
    return image + rng.integers(0, 10, size=image.shape, dtype=np.uint8)


def test_camera_effects_identity_and_each_effect():
    image = _test_image()
    assert apply_camera(image, CameraLook(), np.random.default_rng(0)) is image
    effects = {"gamma": 1.6, "read_noise": 0.01, "defocus_px": 1.5, "bloom": 0.5, "glare": 1, "vignetting": 0.5,
               "colour_gains": (1.1, 1.0, 0.9), "jpeg_quality": 40}
    for key, value in effects.items():
        look = dataclasses.replace(CameraLook(), **{key: value})
        out = apply_camera(image, look, np.random.default_rng(0))
        assert out.shape == image.shape and out.dtype == np.uint8 and not np.array_equal(out, image), key
        again = apply_camera(image, look, np.random.default_rng(0))
        assert np.array_equal(out, again), key  # a pure function of the look and the stream
    corners = apply_camera(image, dataclasses.replace(CameraLook(), vignetting=0.5), np.random.default_rng(0))
    assert corners[0, 0].mean() < image[0, 0].mean() + 1e-9 and corners[24, 32].mean() >= image[24, 32].mean() - 1
    bloom = apply_camera(image, dataclasses.replace(CameraLook(), bloom=1.0, bloom_threshold=0.7), np.random.default_rng(0))
    assert bloom[16, 30].mean() > image[16, 30].mean()  # light spills out of the highlight


def test_disc_kernel_is_a_normalised_disc():
    kernel = disc_kernel(2.0)
    assert kernel.shape == (5, 5) and abs(kernel.sum() - 1.0) < 1e-6
    assert kernel[2, 2] == kernel.max() and kernel[0, 0] == 0.0


def _plate_scene(**changes):
    from spacepose.synthetic import scene as scenes

    base = scenes.Scene(background="space", lighting="easy", sun_dir=np.array([0.0, 0.0, -1.0]), sun_intensity=1.0,
                        ambient=0.0, specular_scale=0.0, exposure=1.0, earth=None,
                        star_dirs=np.zeros((0, 3), np.float32), star_flux=np.zeros(0, np.float32))
    return dataclasses.replace(base, **changes)


def _render_plate(scene, materials=None, surface=None, fanned_normals=False):
    """A 1 m grey plate facing the camera at 3 m; ``fanned_normals``: its vertex normals tilted
    more the larger their x (a smooth-shaded curve drawn on a flat plate)."""
    from spacepose.data.records import Camera
    from spacepose.synthetic.renderer import Renderer
    from spacepose.synthetic.scene import make_textures
    from spacepose.synthetic.spacecraft import Material, Part, SpacecraftModel, box

    mesh = box((0.0, 0.0, 0.0), (1.0, 1.0, 0.05), 1)
    if fanned_normals:
        zeros = np.zeros(len(mesh.normals))
        tilted = mesh.normals + np.stack([1.5 * (mesh.positions[:, 0] + 0.5), zeros, zeros], axis=1)
        mesh = dataclasses.replace(mesh, normals=(tilted / np.linalg.norm(tilted, axis=1, keepdims=True))
                                   .astype(np.float32))
    model = SpacecraftModel("plate", mesh, {1: Part(1, "plate", Material((0.6, 0.6, 0.6), (0.0, 0.0, 0.0), 10.0))},
                            np.zeros((4, 3)), list("abcd"))
    K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
    with Renderer(model, Camera(K, np.zeros(5), 64, 48), textures=make_textures(0, (64, 32), 16)) as renderer:
        renderer.set_scene(scene)
        renderer.set_materials(materials, surface=surface)
        return renderer.render(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 3.0])).rgb.astype(float)


def test_flat_shading_lights_each_triangle_by_its_own_plane():
    from spacepose.synthetic.appearance import Surface

    inner = (slice(16, 31), slice(24, 40))  # inside the plate (20 px across)
    true = _render_plate(_plate_scene())
    smooth = _render_plate(_plate_scene(), fanned_normals=True)
    flat = _render_plate(_plate_scene(), surface=Surface(flat=True), fanned_normals=True)
    assert np.ptp(smooth[inner].mean(axis=(0, 2))) > 20  # the fanned normals shade a gradient across x
    assert np.abs(flat[inner] - true[inner]).max() <= 1  # flat: the plate's own normal, as if it were true
    assert np.array_equal(_render_plate(_plate_scene(), surface=Surface(flat=True)), true)  # a box is flat already


def test_the_texture_mottles_the_albedo_with_the_body_and_leaves_the_silhouette():
    from spacepose.synthetic.appearance import Surface

    inner = (slice(16, 31), slice(24, 40))  # inside the plate (20 px across)
    plain = _render_plate(_plate_scene())
    assert np.array_equal(_render_plate(_plate_scene(), surface=Surface()), plain)
    textured = _render_plate(_plate_scene(), surface=Surface(texture_contrast=0.9, texture_cell_m=0.15))
    assert plain[inner].std() < 1 and textured[inner].std() > 8  # a pattern where the plate was uniform
    assert abs(textured[inner].mean() - plain[inner].mean()) < 0.25 * plain[inner].mean()  # about the albedo
    assert np.array_equal(textured.sum(axis=2) > 0, plain.sum(axis=2) > 0)
    moved = _render_plate(_plate_scene(), surface=Surface(texture_contrast=0.9, texture_cell_m=0.15,
                                                          texture_offset=(3.0, 0.0, 0.0)))
    assert not np.array_equal(moved[inner], textured[inner])  # another place in the noise, another pattern


def test_surfaces_move_no_other_draw_and_are_recorded(tmp_path, looks):
    ranges = AppearanceRanges(flat_shading_probability=1.0, texture_probability=1.0)
    root = generate_dataset(tmp_path / "surfaces", _tiny(appearance="randomized", appearance_ranges=ranges),
                            progress=False)
    before, after = _files(looks["randomized"]), _files(root)
    for name in ("train.csv", "val.csv", "test.csv", "camera.json", "points.json"):
        assert before[name] == after[name], name
    assert any(before[k] != after[k] for k in before if k.startswith("images/"))
    old, new = (json.loads((r / "dataset.json").read_text()) for r in (looks["randomized"], root))
    for name, entry in new["sequences"].items():
        surface = entry["appearance"].pop("surface")
        assert surface["flat"] is True and 0.3 <= surface["texture_contrast"] <= 0.9, name
        assert entry["appearance"] == old["sequences"][name]["appearance"], name  # every other draw as before
    assert new["generator"]["options"]["appearance_ranges"]["texture_probability"] == 1.0
    assert "texture_probability" not in old["generator"]["options"]["appearance_ranges"]  # off: as before


def test_renderer_spot_light_colour_materials_and_background_image():
    from spacepose.synthetic.appearance import SpotLight
    from spacepose.synthetic.spacecraft import Material

    sun = _render_plate(_plate_scene())
    centre = (slice(20, 28), slice(28, 36))
    aimed = SpotLight((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 30.0, 3.0)  # at the camera, pointing at the plate
    away = SpotLight((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 10.0, 3.0)
    lit, dark = _render_plate(_plate_scene(spot=aimed)), _render_plate(_plate_scene(spot=away))
    assert abs(lit[centre].mean() - sun[centre].mean()) < 8  # at the reference distance: the Sun's irradiance
    assert dark[centre].mean() < 5
    far = _render_plate(_plate_scene(spot=dataclasses.replace(aimed, reference_distance=1.5)))
    assert far[centre].mean() < 0.75 * lit[centre].mean()  # inverse-square: a quarter of the irradiance
    warm = _render_plate(_plate_scene(sun_colour=(1.3, 1.0, 0.7)))
    assert warm[centre][..., 0].mean() > warm[centre][..., 2].mean() + 20
    red = _render_plate(_plate_scene(), {1: Material((0.8, 0.1, 0.1), (0.0, 0.0, 0.0), 10.0)})
    assert red[centre][..., 0].mean() > 2 * red[centre][..., 1].mean()  # display values: gamma 2.2
    wall = np.full((48, 64, 3), 0.2, dtype=np.float32)
    backed = _render_plate(_plate_scene(background_image=wall))
    assert abs(backed[0:4, 0:4].mean() - 255 * 0.2 ** (1 / 2.2)) < 2 and sun[0:4, 0:4].max() == 0
    assert np.array_equal(backed[centre], sun[centre])
