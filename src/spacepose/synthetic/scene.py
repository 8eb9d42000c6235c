"""Scenes around the spacecraft: lighting presets, star fields, the Earth, sensor effects.

Geometry of a scene is expressed in the camera frame (OpenCV axes) and held fixed over a sequence:
the Sun direction, the stars and the Earth (a sphere at 500..800 km altitude, rendered per pixel
by ray casting and lit by the same Sun as the spacecraft, plus a faint earthshine fill light on the
spacecraft). The background is therefore rendered once per sequence and reused for every frame; the
orbital drift of the ground (about 1 px per frame at nadir for a 1280 px, 55 deg camera) is not
modelled, which keeps Earth frames as cheap as black-space frames on a CPU.

Lighting presets (the angle is between the Sun direction and the camera's backward axis -z, so
0 deg is the Sun right behind the camera):

- "easy": Sun within 0..55 deg of the camera's back, ambient fill, moderate specular.
- "hard": Sun at 65..150 deg (side and back light, grazing incidence), almost no fill, strong
  specular: dark sides and hard shadows.

Sensor effects: Gaussian noise on the display image with variance read_noise^2 + shot_noise * value
(values in [0, 1]; the renderer draws it from a per-pixel integer hash, so it is reproducible);
motion blur averages sub-frame renders over the exposure (see ``renderer.Renderer.render``).

The textures are made here once per master seed: an equirectangular Earth "base" map (continents,
cloud cover, climate, ice), a small periodic 3D noise volume sampled at several scales for the
Earth's detail (coastlines, cloud structure) and a periodic 2D noise for the MLI foil's crinkles.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from spacepose import geometry
from spacepose.synthetic.appearance import SpotLight

EARTH_RADIUS_KM = 6371.0


@dataclass(frozen=True)
class LightingPreset:
    """Ranges a scene's lighting is drawn from. Angles in degrees (see module docstring)."""

    name: str
    sun_angle_deg: tuple[float, float]
    ambient: tuple[float, float]  # fill light, fraction of the Sun
    specular_scale: tuple[float, float]
    exposure: tuple[float, float]  # linear gain before display gamma


EASY = LightingPreset("easy", (0.0, 55.0), (0.04, 0.08), (0.6, 1.0), (1.0, 1.5))
HARD = LightingPreset("hard", (65.0, 150.0), (0.0, 0.01), (1.5, 2.5), (0.9, 1.6))
LIGHTING_PRESETS = {"easy": EASY, "hard": HARD}
BACKGROUNDS = ("earth", "space")


@dataclass(frozen=True)
class EarthView:
    """The Earth seen from the camera, fixed over a sequence.

    centre_dir: (3,) unit vector camera -> Earth centre; altitude_km: camera altitude; q: (4,) xyzw
    rotation taking camera-frame directions to the Earth-fixed frame of the surface textures.
    """

    centre_dir: np.ndarray
    altitude_km: float
    q: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """(3,) Earth centre in the camera frame, in Earth radii."""
        return self.centre_dir * (1.0 + self.altitude_km / EARTH_RADIUS_KM)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) camera frame -> Earth-fixed frame."""
        return geometry.quat_to_matrix(self.q)


@dataclass(frozen=True)
class Scene:
    """Everything but the spacecraft pose that a frame of a sequence needs.

    sun_dir: (3,) unit camera-frame direction towards the Sun; sun_intensity, ambient: linear
    radiance scales; specular_scale multiplies every material's specular; exposure: linear gain;
    earth: the Earth or None (black space); star_dirs: (M, 3) unit camera-frame directions and
    star_flux: (M,) linear brightness; read_noise (std) and shot_noise (variance per unit value),
    both on display values in [0, 1], are used when ``noise`` is True.
    """

    background: str
    lighting: str
    sun_dir: np.ndarray
    sun_intensity: float
    ambient: float
    specular_scale: float
    exposure: float
    earth: EarthView | None
    star_dirs: np.ndarray
    star_flux: np.ndarray
    noise: bool = False
    read_noise: float = 0.01
    shot_noise: float = 0.001
    # Domain randomisation (``appearance``); the defaults are the default look.
    sun_colour: tuple[float, float, float] = (1.0, 1.0, 1.0)  # RGB tint of the Sun (or the lamp)
    earthshine: float = 0.12  # fill from a fully lit Earth, fraction of the Sun
    spot: SpotLight | None = None  # a lab lamp instead of the Sun
    background_image: np.ndarray | None = None  # (H, W, 3) float32 linear radiance, replaces Earth and stars

    def info(self) -> dict:
        """JSON-ready summary for dataset.json."""
        out = {
            "background": self.background,
            "lighting": self.lighting,
            "sun_dir_camera": [round(float(x), 6) for x in self.sun_dir],
            "sun_angle_deg": round(float(np.degrees(np.arccos(np.clip(-self.sun_dir[2], -1, 1)))), 3),
            "exposure": round(self.exposure, 6),
        }
        if self.spot is not None:
            out["lighting"] = "lab"
        if self.earth is not None:
            out["earth_centre_dir_camera"] = [round(float(x), 6) for x in self.earth.centre_dir]
            out["altitude_km"] = round(self.earth.altitude_km, 3)
        return out


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _direction_at_angle(rng: np.random.Generator, axis: np.ndarray, angle: float) -> np.ndarray:
    """A unit vector at ``angle`` rad from ``axis`` with a uniform random azimuth."""
    helper = _random_unit(rng)
    perp = np.cross(axis, helper)
    perp /= np.linalg.norm(perp)
    return np.cos(angle) * axis + np.sin(angle) * perp


def sample_stars(rng: np.random.Generator, count: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Star directions uniform on the sphere with a steep brightness distribution (most faint)."""
    dirs = rng.normal(size=(count, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    flux = 0.03 + 0.6 * rng.uniform(size=count) ** 6
    return dirs.astype(np.float32), flux.astype(np.float32)


def sample_earth(rng: np.random.Generator, half_fov: float) -> EarthView:
    """An Earth in the background, from views filled with ground to a limb across the image.

    half_fov: half the smaller field of view of the camera (rad); the limb's nearest point stays
    within 0.7 of it from the optical axis, so some of the Earth is always in view.
    """
    altitude = rng.uniform(500.0, 800.0)
    angular_radius = np.arcsin(1.0 / (1.0 + altitude / EARTH_RADIUS_KM))
    angle = rng.uniform(0.0, angular_radius + 0.7 * half_fov)  # optical axis to Earth centre
    centre_dir = _direction_at_angle(rng, np.array([0.0, 0.0, 1.0]), angle)
    return EarthView(centre_dir, float(altitude), geometry.quat_normalize(rng.normal(size=4)))


def sample_scene(
    rng: np.random.Generator, background: str, lighting: str, half_fov: float, noise: bool = False
) -> Scene:
    """Draw a scene. background: "earth" or "space"; lighting: "easy" or "hard"; half_fov: half
    the smaller field of view (rad)."""
    if background not in BACKGROUNDS:
        raise ValueError(f"background {background!r}; expected one of {BACKGROUNDS}")
    if lighting not in LIGHTING_PRESETS:
        raise ValueError(f"lighting {lighting!r}; expected one of {tuple(LIGHTING_PRESETS)}")
    preset = LIGHTING_PRESETS[lighting]
    # Uniform over the spherical zone between the two angles (uniform in cos).
    cos_lo, cos_hi = np.cos(np.radians(preset.sun_angle_deg))
    angle = np.arccos(rng.uniform(min(cos_lo, cos_hi), max(cos_lo, cos_hi)))
    sun_dir = _direction_at_angle(rng, np.array([0.0, 0.0, -1.0]), angle)
    earth = sample_earth(rng, half_fov) if background == "earth" else None
    star_dirs, star_flux = sample_stars(rng)
    return Scene(
        background=background,
        lighting=lighting,
        sun_dir=sun_dir,
        sun_intensity=1.0,
        ambient=float(rng.uniform(*preset.ambient)),
        specular_scale=float(rng.uniform(*preset.specular_scale)),
        exposure=float(rng.uniform(*preset.exposure)),
        earth=earth,
        star_dirs=star_dirs,
        star_flux=star_flux,
        noise=noise,
    )


def periodic_noise(rng: np.random.Generator, shape: tuple[int, ...], channels: int, wavelength: float) -> np.ndarray:
    """(*shape, channels) float32 noise in [0, 1], periodic along every axis (it tiles).

    Gaussian white noise low-passed in the Fourier domain (so it wraps seamlessly) with a cut-off at
    ``wavelength`` samples, then mapped through its empirical CDF to a uniform distribution.
    """
    grids = np.meshgrid(*[np.fft.fftfreq(n) for n in shape], indexing="ij")
    radius = np.sqrt(sum(g**2 for g in grids)) * wavelength
    spectrum = np.exp(-0.5 * radius**2)
    out = np.empty(tuple(shape) + (channels,), dtype=np.float32)
    for c in range(channels):
        field = np.fft.ifftn(np.fft.fftn(rng.normal(size=shape)) * spectrum).real.ravel()
        ranks = np.empty(field.size)
        ranks[np.argsort(field)] = np.arange(field.size)
        out[..., c] = ((ranks + 0.5) / field.size).reshape(shape)
    return out


def _sample_volume(volume: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Trilinear, wrapping lookup of a (S, S, S) volume at (P, 3) points in tile units (one tile =
    S voxels; voxel i's value sits at coordinate i / S)."""
    size = volume.shape[0]
    coords = (points * size).astype(np.float32)
    base = np.floor(coords)
    frac = coords - base
    lo = base.astype(np.int64) % size
    hi = (lo + 1) % size
    flat = volume.ravel()
    out = np.zeros(points.shape[0], dtype=np.float32)
    for ix, wx in ((lo[:, 0], 1.0 - frac[:, 0]), (hi[:, 0], frac[:, 0])):
        for iy, wy in ((lo[:, 1], 1.0 - frac[:, 1]), (hi[:, 1], frac[:, 1])):
            row = (ix * size + iy) * size
            wxy = wx * wy
            out += wxy * ((1.0 - frac[:, 2]) * flat[row + lo[:, 2]] + frac[:, 2] * flat[row + hi[:, 2]])
    return out


@dataclass(frozen=True)
class SceneTextures:
    """base: (256, 512, 4) uint8 equirectangular Earth map (row 0 = latitude -90, column 0 =
    longitude -180) with channels land (0.5 = coast), cloud cover, dryness, ice; detail:
    (S, S, S, 4) uint8 periodic 3D noise for the Earth's fine structure; crinkle: (C, C, 4) uint8
    periodic 2D noise for MLI foil (normal jitter in xyz, brightness in w)."""

    base: np.ndarray
    detail: np.ndarray
    crinkle: np.ndarray


@functools.lru_cache(maxsize=2)
def make_textures(seed: int, base_size: tuple[int, int] = (512, 256), detail_size: int = 64) -> SceneTextures:
    """Procedural textures, a pure function of ``seed`` (about 0.6 s; memoised, arrays read-only)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xEA27]))
    width, height = base_size
    lon = (np.arange(width) + 0.5) / width * 2 * np.pi - np.pi
    lat = (np.arange(height) + 0.5) / height * np.pi - 0.5 * np.pi
    lon_g, lat_g = np.meshgrid(lon, lat)
    points = np.stack([np.cos(lat_g) * np.cos(lon_g), np.cos(lat_g) * np.sin(lon_g), np.sin(lat_g)], axis=-1)
    points = points.reshape(-1, 3)
    coarse = periodic_noise(rng, (32, 32, 32), 4, wavelength=3.0)

    def fbm(channel: int, scales: tuple[float, ...]) -> np.ndarray:
        total = np.zeros(points.shape[0], dtype=np.float32)
        for k, scale in enumerate(scales):
            offset = rng.uniform(0, 1, size=3)
            total += 0.5**k * _sample_volume(coarse[..., channel], points * scale + offset)
        return total

    abs_lat = np.abs(lat_g.ravel())
    land_field = fbm(0, (0.35, 0.8, 1.7, 3.5))
    land = np.clip(0.5 + 3.0 * (land_field - np.quantile(land_field, 0.7)), 0, 1)  # ~30 % land
    # Cloud cover: the ITCZ and the mid-latitude storm belts are cloudier than the subtropics.
    belts = 0.55 + 0.25 * np.cos(6.0 * lat_g.ravel()) * np.exp(-abs_lat)
    cloud = np.clip(belts + 0.9 * (fbm(1, (0.5, 1.2, 2.6)) - 0.875), 0, 1)
    # Dry subtropics (deserts) around 25 deg, green near the equator and at mid latitudes.
    dryness = np.clip(np.exp(-(((abs_lat - 0.42) / 0.18) ** 2)) + 0.8 * (fbm(2, (0.7, 1.6)) - 0.75), 0, 1)
    ice = np.clip((abs_lat - 1.12) / 0.15 + 0.6 * (fbm(3, (1.0, 2.2)) - 0.75), 0, 1)
    base = np.stack([land, cloud, dryness, ice], axis=-1).reshape(height, width, 4)
    detail = periodic_noise(rng, (detail_size,) * 3, 4, wavelength=2.5)
    crinkle = periodic_noise(rng, (256, 256), 4, wavelength=8.0)
    def to_u8(x: np.ndarray) -> np.ndarray:
        out = np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)
        out.setflags(write=False)  # shared by every caller of the memoised function
        return out

    return SceneTextures(base=to_u8(base), detail=to_u8(detail), crinkle=to_u8(crinkle))


def lab_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of a dark lab room behind a mock-up: a back wall and a
    floor meeting at a random horizon with soft gradients, and a few dim rectangles of clutter
    (panels, racks, rails) in greys and muted colours. Dim on purpose (most values < 0.08): the
    lamp lights the target, not the room."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    horizon = rng.uniform(0.45, 0.9) * height
    wall = rng.uniform(0.005, 0.04) * rng.uniform(0.8, 1.2, size=3)
    floor = rng.uniform(0.01, 0.06) * rng.uniform(0.8, 1.2, size=3)
    tilt = rng.uniform(-0.3, 0.3) * (x - 0.5 * width) / width * height
    below = (y > horizon + tilt)[..., None]
    gradient = (1.0 - 0.6 * np.abs(x - rng.uniform(0.2, 0.8) * width) / width)[..., None]
    image = np.where(below, floor, wall) * gradient
    for _ in range(int(rng.integers(3, 9))):
        w, h = rng.uniform(0.05, 0.4) * width, rng.uniform(0.03, 0.35) * height
        x0, y0 = rng.uniform(-0.1, 1.0) * width, rng.uniform(-0.1, 1.0) * height
        inside = (x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)
        colour = rng.uniform(0.01, 0.12) * rng.uniform(0.6, 1.4, size=3)
        image = np.where(inside[..., None], colour, image)
    for _ in range(int(rng.integers(0, 4))):  # rails: long thin bright-ish lines
        row = rng.uniform(0, height)
        thick = rng.uniform(1.0, 0.02 * height + 1.0)
        image = np.where((np.abs(y - row - 0.1 * (x - 0.5 * width) * rng.uniform(-1, 1)) < thick)[..., None],
                         rng.uniform(0.05, 0.2), image)
    return image.astype(np.float32)
