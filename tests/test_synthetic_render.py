"""The moderngl renderer against a NumPy rasteriser oracle, and its lighting, AA, blur and noise."""

from __future__ import annotations

import numpy as np
import pytest

from spacepose import geometry
from spacepose.data.records import Camera
from spacepose.synthetic import renderer as rendering
from spacepose.synthetic import scene as scenes
from spacepose.synthetic.renderer import Pose, Renderer, RenderingUnavailable
from spacepose.synthetic.spacecraft import (
    Material,
    Part,
    SpacecraftModel,
    box,
    concatenate,
)


@pytest.fixture(scope="module")
def textures():
    return scenes.make_textures(0, base_size=(64, 32), detail_size=16)


def _model(meshes, names=("plate", "blocker")) -> SpacecraftModel:
    mesh = concatenate(meshes)
    parts = {
        i + 1: Part(i + 1, name, Material((0.6, 0.6, 0.6), (0.0, 0.0, 0.0), 10.0)) for i, name in enumerate(names)
    }
    return SpacecraftModel("test", mesh, parts, np.zeros((4, 3)), ["a", "b", "c", "d"])


def _scene(sun_dir, ambient: float = 0.0, earth=None, noise: bool = False) -> scenes.Scene:
    sun = np.asarray(sun_dir, dtype=np.float64)
    return scenes.Scene(
        background="space" if earth is None else "earth",
        lighting="easy",
        sun_dir=sun / np.linalg.norm(sun),
        sun_intensity=1.0,
        ambient=ambient,
        specular_scale=0.0,
        exposure=1.0,
        earth=earth,
        star_dirs=np.zeros((0, 3), np.float32),
        star_flux=np.zeros(0, np.float32),
        noise=noise,
    )


def oracle_raster(triangles_cam: np.ndarray, K: np.ndarray, width: int, height: int):
    """Exact coverage of pixel centres (u, v) = (i, j) by camera-frame triangles (T, 3, 3).

    Returns depth (H, W) (z of the nearest covering triangle, 0 = none) and ambiguous (H, W):
    pixel centres within 1e-3 px of an edge, where rasterisers may legitimately disagree.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T  # z = 1
    depth = np.full((height, width), np.inf)
    ambiguous = np.zeros((height, width), dtype=bool)
    for tri in triangles_cam:
        uv = geometry.project_camera_points(tri, K)
        edge_values = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            d = uv[b] - uv[a]
            edge_values.append((d[0] * (v - uv[a, 1]) - d[1] * (u - uv[a, 0])) / np.hypot(*d))
        e = np.stack(edge_values)
        inside = np.all(e > 0, axis=0) | np.all(e < 0, axis=0)
        near_edge = (np.abs(e).min(axis=0) < 1e-3) & (np.all(e > -1e-3, axis=0) | np.all(e < 1e-3, axis=0))
        ambiguous |= near_edge
        normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        z = (normal @ tri[0]) / (rays @ normal)  # ray (x, y, 1) * z meets the triangle's plane
        depth = np.where(inside & (z < depth), z, depth)
    return np.where(np.isfinite(depth), depth, 0.0), ambiguous


def test_rendered_pixels_match_the_numpy_rasteriser(textures):
    # Off-centre principal point, unequal focal lengths and skew: the projection must follow K.
    K = np.array([[70.0, 1.5, 41.3], [0.0, 76.0, 27.8], [0.0, 0.0, 1.0]])
    width, height = 88, 64
    model = _model([box((0.05, -0.02, 0.0), (0.9, 0.6, 0.5), 1)], names=("box",))
    q = geometry.quat_from_axis_angle(np.array([0.4, 1.0, -0.3]), 0.7)
    t = np.array([0.12, -0.07, 2.2])
    with Renderer(model, Camera(K, np.zeros(5), width, height), textures=textures) as r:
        out = r.render(q, t)
    tris = geometry.transform_points(q, t, model.mesh.triangles().reshape(-1, 3)).reshape(-1, 3, 3)
    depth, ambiguous = oracle_raster(tris, K, width, height)
    covered, rendered = depth > 0, out.part_id > 0
    assert covered.sum() > 500
    assert not np.any((covered != rendered) & ~ambiguous)  # a half-pixel shift fails this on every edge
    both = covered & rendered & ~ambiguous
    np.testing.assert_allclose(out.depth[both], depth[both], rtol=1e-5)
    assert np.all(out.depth[~rendered] == 0)


def test_projection_matrix_maps_projected_points_to_pixel_centres():
    K = np.array([[500.0, 2.0, 300.2], [0.0, 520.0, 210.7], [0.0, 0.0, 1.0]])
    P = rendering.projection_matrix(K, 640, 480)
    points = np.array([[0.3, -0.2, 4.0], [-1.0, 0.5, 9.0], [0.0, 0.0, 2.0]])
    clip = np.concatenate([points, np.ones((3, 1))], axis=1) @ P.T
    window = (clip[:, :2] / clip[:, 3:] + 1.0) * 0.5 * np.array([640, 480])
    np.testing.assert_allclose(window - 0.5, geometry.project_camera_points(points, K), atol=1e-9)


def _plate_and_blocker():
    plate = box((0.0, 0.0, 0.0), (1.6, 1.2, 0.02), 1)
    blocker = box((0.25, 0.0, -0.35), (0.2, 0.2, 0.2), 2)
    return _model([plate, blocker])


def test_shadows_darken_what_the_sun_cannot_see(textures):
    K = np.array([[120.0, 0.0, 39.5], [0.0, 120.0, 29.5], [0.0, 0.0, 1.0]])
    cam = Camera(K, np.zeros(5), 80, 60)
    model = _plate_and_blocker()
    q, t = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 4.0])
    sun = (0.6, 0.0, -1.0)  # towards the camera and +x: the blocker's shadow falls to its -x side
    images = {}
    for shadows in (True, False):
        with Renderer(model, cam, shadows=shadows, textures=textures) as r:
            r.set_scene(_scene(sun, ambient=0.02))
            out = r.render(q, t)
            images[shadows] = out.rgb[..., 0].astype(int)
            plate = out.part_id == 1
    darker = plate & (images[True] < images[False] - 60)
    assert darker.sum() > 20  # a hard shadow: direct light gone, ambient left
    # The shadow lies on the plate between x = -0.12 and 0.2 m (columns 35.9 to 45.5), towards -x.
    assert np.all((np.nonzero(darker)[1] >= 35) & (np.nonzero(darker)[1] <= 46))
    far = plate.copy()
    far[:, 33:] = False  # the plate's -x part (x < -0.22 m) sees the sun in both renders
    np.testing.assert_array_equal(images[True][far], images[False][far])


def test_antialiasing_smooths_edges_and_keeps_ground_truth(textures):
    K = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 29.5], [0.0, 0.0, 1.0]])
    cam = Camera(K, np.zeros(5), 80, 60)
    model = _model([box((0.0, 0.0, 0.0), (2.0, 1.6, 0.02), 1)], names=("plate",))
    q = geometry.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.3)
    t = np.array([0.0, 0.0, 4.0])
    outs = {}
    for aa in (False, True):
        with Renderer(model, cam, antialias=aa, textures=textures) as r:
            r.set_scene(_scene((0.0, 0.0, -1.0)))
            outs[aa] = r.render(q, t)
    np.testing.assert_array_equal(outs[True].depth, outs[False].depth)
    np.testing.assert_array_equal(outs[True].part_id, outs[False].part_id)
    plain, smooth = outs[False].rgb[..., 0].astype(int), outs[True].rgb[..., 0].astype(int)
    lit = int(np.median(plain[outs[False].part_id > 0]))
    partial = lambda img: int(((img > 10) & (img < lit - 10)).sum())  # noqa: E731
    assert partial(plain) == 0 and partial(smooth) > 40
    interior = outs[False].part_id > 0
    for axis in (0, 1):
        interior &= np.roll(interior, 1, axis) & np.roll(interior, -1, axis)
    assert np.abs(smooth - plain)[interior].max() <= 1


def test_motion_blur_averages_subframes(textures):
    K = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 29.5], [0.0, 0.0, 1.0]])
    cam = Camera(K, np.zeros(5), 80, 60)
    model = _model([box((0.0, 0.0, 0.0), (0.8, 0.8, 0.02), 1)], names=("plate",))
    q, t = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 4.0])
    with Renderer(model, cam, textures=textures) as r:
        r.set_scene(_scene((0.0, 0.0, -1.0)))
        sharp = r.render(q, t)
        still = r.render(q, t, blur_poses=[Pose(q, t)] * 4)
        moving = r.render(q, t, blur_poses=[Pose(q, t + [dx, 0.0, 0.0]) for dx in np.linspace(-0.2, 0.2, 5)])
    np.testing.assert_array_equal(moving.part_id, sharp.part_id)  # labels stay at the frame's pose
    assert np.abs(still.rgb.astype(int) - sharp.rgb.astype(int)).max() <= 1
    mask = sharp.part_id > 0
    assert (moving.rgb[..., 0][~mask] > 20).sum() > 30  # smeared beyond the sharp silhouette
    assert (moving.rgb[..., 0][mask] < sharp.rgb[..., 0][mask].min() - 20).sum() >= 20  # and thinned inside


def test_noise_is_reproducible_and_has_the_configured_strength(textures):
    K = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 29.5], [0.0, 0.0, 1.0]])
    cam = Camera(K, np.zeros(5), 80, 60)
    model = _model([box((0.0, 0.0, 0.0), (1.0, 0.8, 0.02), 1)], names=("plate",))
    q, t = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 4.0])
    with Renderer(model, cam, textures=textures) as r:
        r.set_scene(_scene((0.0, 0.0, -1.0)))
        clean = r.render(q, t).rgb.astype(float)
        r.set_scene(_scene((0.0, 0.0, -1.0), noise=True))
        a, b, c = (r.render(q, t, noise_seed=s).rgb.astype(float) for s in (5, 5, 6))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 1.0
    plate = clean[..., 0] > 100
    value = clean[plate] / 255.0
    expected = 255.0 * np.sqrt(0.01**2 + 0.001 * value)  # Scene defaults: read 0.01, shot 0.001
    measured = (a[plate] - clean[plate]).std()
    assert 0.7 * expected.mean() < measured < 1.3 * expected.mean()


def test_earth_is_consistent_with_the_camera(textures):
    K = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 29.5], [0.0, 0.0, 1.0]])
    width, height = 80, 60
    cam = Camera(K, np.zeros(5), width, height)
    model = _model([box((0.0, 0.0, 0.0), (0.3, 0.3, 0.3), 1)], names=("cube",))
    altitude = 700.0
    ratio = 1.0 + altitude / scenes.EARTH_RADIUS_KM
    # Limb through the image: Earth centre at its angular radius from the optical axis, towards +x.
    angle = np.arcsin(1.0 / ratio)
    centre_dir = np.array([np.sin(angle), 0.0, np.cos(angle)])
    earth = scenes.EarthView(centre_dir, altitude, np.array([0.0, 0.0, 0.0, 1.0]))
    with Renderer(model, cam, textures=textures) as r:
        r.set_scene(_scene(-centre_dir + np.array([0.0, 0.0, -0.5]), earth=earth))  # day side faces us
        first = r.render(np.array([0.0, 0.0, 0.0, 1.0]), np.array([-0.5, 0.0, 6.0]))
        second = r.render(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.5, 0.0, 6.0]))
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c = earth.centre
    b = rays @ c
    altitude_of_ray = np.sqrt(np.maximum(c @ c - b * b, 0.0)) - 1.0  # closest approach, Earth radii
    background = (first.part_id == 0) & (second.part_id == 0)
    ground = background & (altitude_of_ray < -0.002)
    space = background & (altitude_of_ray > 0.03)
    assert ground.sum() > 200 and space.sum() > 200
    brightness = first.rgb.astype(float).mean(axis=-1)
    assert brightness[ground].mean() > 40 and brightness[space].max() < 8
    assert np.all(first.depth[first.part_id == 0] == 0)
    # The background is fixed within a sequence: only the spacecraft moves between frames.
    np.testing.assert_array_equal(first.rgb[background], second.rgb[background])


def test_missing_egl_raises_an_install_hint(monkeypatch):
    import moderngl

    def broken(**kwargs):
        raise Exception("libEGL.so.1: cannot open shared object file")

    monkeypatch.setattr(moderngl, "create_standalone_context", broken)
    with pytest.raises(RenderingUnavailable, match="libegl1 libgl1-mesa-dri") as info:
        rendering.create_context()
    assert "libEGL.so.1" in str(info.value) and "NVIDIA" in str(info.value)


def test_distorted_camera_is_refused(textures):
    model = _model([box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1)], names=("cube",))
    cam = Camera(np.array([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]]), np.array([0.1, 0, 0, 0, 0]), 40, 30)
    with pytest.raises(ValueError, match="distortion"):
        Renderer(model, cam, textures=textures)
