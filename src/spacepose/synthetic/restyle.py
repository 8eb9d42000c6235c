"""``spacepose restyle``: the same scenes drawn in a look the generator never draws (domain shift).

Contract
--------
Input ``data``: a neutral dataset (``spacepose-seq/1``, ``spacepose.data.neutral``). Output ``out``
(a new or empty folder): a copy of it in which every image of the chosen splits (default: test) is
replaced by its restyled version under the same name, at the same size (W x H pixels, 8-bit RGB;
``.png`` names through ``spacepose.data.png.encode_png``, any other suffix in that format by OpenCV).

Copied unchanged, byte for byte: the label tables ``{split}.csv``, ``camera.json``, ``points.json``,
``splits/``, ``extras/``, the images of the other splits and every other file; so every label
(poses, keypoints, visibility, boxes, timestamps) is identical. ``dataset.json`` keeps its content
plus a ``"restyle"`` entry (look, seed, splits and, per restyled sequence, its index and draws; a
``"previous"`` entry keeps the source's own ``"restyle"``). It is written last: a folder without it
is an unfinished run.

Looks (``Look``; fractions are of the full 8-bit range, angles in degrees, lengths in pixels)
--------------------------------------------------------------------------------------------
``polygons``: an independent software renderer that shares no code with the GL renderer. The
Proba-2-like mesh (``spacecraft.proba2_model``, whatever points.json holds) posed by each frame's
label (p_cam = R(q) p_body + t, metres, q xyzw), projected with camera.json's K and distortion;
back faces culled; painter's algorithm, far to near: the mesh's connected pieces (boxes and
cylinders, each convex) by the distance of their centres to the camera, then their triangles by the
distance of their centroids; each triangle filled flat with ``cv2.fillConvexPoly`` (LINE_AA, 1/16 px
vertices, grown 0.5 px about its centroid so that neighbours' smooth edges overlap without seams).
Shading: linear albedo x part tint x (ambient + gain * max(0, n . l)), shown with gamma 1/2.2.
Soft light: l uniform over the hemisphere facing the camera (0-90 deg from the camera's back axis,
-z), ambient 0.25-0.4, gain 0.7-0.9. Part colours tinted per sequence (hue +-0.03 turn, saturation
and brightness x 0.8-1.2). Background per sequence: a dark grey linear gradient (levels 0.02-0.18)
or black with 3-25 dim dots. Then a Gaussian blur (sigma 0.5-1 px) and Gaussian noise (sigma 1-3 %).

``polygons-hard``: the same renderer with one hard light 60-150 deg from the camera's back axis
(from the side or behind the target), ambient 0-0.05, gain 1.3-1.8 (no specular), and a dark
room behind: wall and floor gradients split by a tilted horizon, and 3-7 dim clutter rectangles.

``camera``: the dataset's own images through another camera, in this order: defocus (a disk kernel
of radius 0.5-2 px), bloom (the excess over a threshold of 0.75-0.85 blurred with sigma 1-3 % of
the image diagonal and added back x 0.5-1.5), vignetting (x (1 - v r^2), r = 1 at the corners, v up
to 0.4), colour cast (per-channel gains 0.8-1.2), sensor noise (shot: variance x / N with N 300-3000
electrons at full range; read: sigma 0.2-1 %), gamma (x^g, g 0.7-1.4), 8 bits, then JPEG at quality
40-80 (encoded and decoded by OpenCV). The camera is fixed over a sequence; only noise changes.
``effects`` (``CAMERA_EFFECTS``: defocus, bloom, vignetting, colour-cast, noise, gamma, jpeg; all by
default) keeps some of them and makes the others neutral (``only_effects``: a defocus radius,
bloom strength, vignetting and JPEG quality of 0, unit gains and gamma, no shot or read noise), to
measure what each costs a model; the draws are the same either way.

Randomness: sequence i (its position among the sorted names of every sequence of the dataset)
draws from ``default_rng(SeedSequence([seed, i, LOOK_SALT[look]]))``; the k-th frame of the sequence
(position in frame order) draws its noise from that SeedSequence's k-th child (spawn_key (k,)). So
the bytes depend on neither the number of workers, nor their order, nor the other ``splits``.
"""

from __future__ import annotations

import colorsys
import dataclasses
import multiprocessing
import os
import shutil
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal, get_args

import cv2
import numpy as np

from spacepose.atomic import atomic_write_bytes
from spacepose.config import ConfigError
from spacepose.data.jpeg import jpeg_round_trip
from spacepose.data.records import Camera, DataError, Dataset, Frame

Look = Literal["polygons", "polygons-hard", "camera"]
LOOKS: tuple[str, ...] = get_args(Look)
LOOK_SALT = {"polygons": 0x504F4C59, "polygons-hard": 0x48415244, "camera": 0x43414D45}
DEFAULT_SPLITS = ("test",)
FRAMES_PER_JOB = 8  # frames of one sequence a worker restyles per task
NEAR_M = 0.05  # triangles with a vertex closer than this (camera z, metres) are dropped
SUBPIXEL_BITS = 4  # fillConvexPoly's shift: vertices at 1/16 px
GROW_PX = 0.5  # each triangle grows this much about its centroid (seamless LINE_AA neighbours)
DISPLAY_GAMMA = 2.2
CameraEffect = Literal["defocus", "bloom", "vignetting", "colour-cast", "noise", "gamma", "jpeg"]
CAMERA_EFFECTS: tuple[str, ...] = get_args(CameraEffect)


def check_look(look: str) -> Look:
    """``look`` if it is one of LOOKS, else ConfigError naming the flag and the allowed values."""
    if look not in LOOKS:
        raise ConfigError(f"--look {look!r}: unknown look; expected one of {', '.join(LOOKS)}")
    return look  # type: ignore[return-value]


def check_effects(effects: str | list[str] | tuple[str, ...] | None, look: Look) -> tuple[str, ...]:
    """The camera look's effects to keep, in ``CAMERA_EFFECTS`` order (None: all); ConfigError
    naming --effects for an unknown name, an empty list or a look other than camera."""
    if effects is None:
        return CAMERA_EFFECTS
    names = [e.strip() for e in (effects.split(",") if isinstance(effects, str) else effects) if e.strip()]
    unknown = [e for e in names if e not in CAMERA_EFFECTS]
    if unknown or not names:
        raise ConfigError(f"--effects {','.join(names) or repr('')}: expected one or more of {', '.join(CAMERA_EFFECTS)}")
    if look != "camera":
        raise ConfigError(f"--effects: only the camera look has effects to choose; --look is {look}")
    return tuple(e for e in CAMERA_EFFECTS if e in names)


def sequence_seed(seed: int, index: int, look: Look) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), int(index), LOOK_SALT[look]])


def frame_rng(seed: int, index: int, look: Look, position: int) -> np.random.Generator:
    """Frame ``position``'s stream: the k-th child of the sequence's SeedSequence."""
    parent = sequence_seed(seed, index, look)
    return np.random.default_rng(np.random.SeedSequence(parent.entropy, spawn_key=(int(position),)))


# ------------------------------------------------------------------------------------------ draws


@dataclass(frozen=True)
class PolygonDraws:
    """One sequence's polygon look. light: unit vector towards the light, camera frame;
    light_angle_deg from the camera's back axis (-z); tints: part name -> (hue shift in turns,
    saturation factor, brightness factor); background: see ``draw_background``; sigmas in pixels
    (blur) and fractions of full range (noise)."""

    light: tuple[float, float, float]
    light_angle_deg: float
    ambient: float
    gain: float
    tints: dict[str, tuple[float, float, float]]
    background: dict
    blur_sigma_px: float
    noise_sigma: float


@dataclass(frozen=True)
class CameraDraws:
    """One sequence's camera (module docstring): units are pixels and fractions of full range; a
    defocus radius, full well or JPEG quality of 0 means no defocus, no shot noise, no JPEG."""

    defocus_radius_px: float
    bloom_threshold: float
    bloom_sigma_frac: float
    bloom_strength: float
    vignetting: float
    gains: tuple[float, float, float]
    full_well: float
    read_sigma: float
    gamma: float
    jpeg_quality: int


def _light_direction(rng: np.random.Generator, hard: bool) -> tuple[tuple[float, float, float], float]:
    if hard:
        theta = np.radians(rng.uniform(60.0, 150.0))
    else:
        theta = np.arccos(rng.uniform(0.0, 1.0))  # uniform over the hemisphere facing the camera
    phi = rng.uniform(0.0, 2.0 * np.pi)
    light = (np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta))
    return tuple(float(v) for v in light), float(np.degrees(theta))


def _gradient_background(rng: np.random.Generator) -> dict:
    levels = rng.uniform(0.02, 0.18, size=2)
    return {"kind": "gradient", "angle_deg": float(rng.uniform(0.0, 360.0)), "levels": levels.tolist()}


def _dots_background(rng: np.random.Generator) -> dict:
    count = int(rng.integers(3, 26))
    dots = np.column_stack([rng.uniform(0, 1, count), rng.uniform(0, 1, count),
                            rng.uniform(0.1, 0.35, count), rng.integers(0, 2, count)])
    return {"kind": "dots", "dots": dots.tolist()}  # x, y (fractions of W, H), level, radius px


def _room_background(rng: np.random.Generator) -> dict:
    count = int(rng.integers(3, 8))
    rects = np.column_stack([rng.uniform(0, 1, (count, 2)), rng.uniform(0.05, 0.3, (count, 2)),
                             rng.uniform(0.04, 0.2, count)])
    return {
        "kind": "room",
        "horizon": float(rng.uniform(0.45, 0.8)),  # fraction of H at the centre
        "tilt_deg": float(rng.uniform(-6.0, 6.0)),
        "wall": rng.uniform(0.03, 0.14, size=2).tolist(),  # top, horizon
        "floor": rng.uniform(0.02, 0.2, size=2).tolist(),  # horizon, bottom
        "tint": rng.uniform(0.9, 1.1, size=3).tolist(),
        "clutter": rects.tolist(),  # centre x, y, width, height (fractions of W, H), level
    }


def draw_polygon_look(rng: np.random.Generator, hard: bool, part_names: list[str]) -> PolygonDraws:
    """A sequence's light, tints, background, blur and noise (ranges in the module docstring)."""
    light, angle = _light_direction(rng, hard)
    ambient = rng.uniform(0.0, 0.05) if hard else rng.uniform(0.25, 0.4)
    gain = rng.uniform(1.3, 1.8) if hard else rng.uniform(0.7, 0.9)
    tints = {}
    for name in part_names:
        hue, sat, value = rng.uniform(-0.03, 0.03), rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2)
        tints[name] = (float(hue), float(sat), float(value))
    if hard:
        background = _room_background(rng)
    else:
        background = _gradient_background(rng) if rng.uniform() < 0.5 else _dots_background(rng)
    return PolygonDraws(light, angle, float(ambient), float(gain), tints, background,
                        float(rng.uniform(0.5, 1.0)), float(rng.uniform(0.01, 0.03)))


def draw_camera_look(rng: np.random.Generator) -> CameraDraws:
    """A sequence's camera (ranges in the module docstring)."""
    return CameraDraws(
        defocus_radius_px=float(rng.uniform(0.5, 2.0)),
        bloom_threshold=float(rng.uniform(0.75, 0.85)),
        bloom_sigma_frac=float(rng.uniform(0.01, 0.03)),
        bloom_strength=float(rng.uniform(0.5, 1.5)),
        vignetting=float(rng.uniform(0.0, 0.4)),
        gains=tuple(float(g) for g in rng.uniform(0.8, 1.2, size=3)),
        full_well=float(rng.uniform(300.0, 3000.0)),
        read_sigma=float(rng.uniform(0.002, 0.01)),
        gamma=float(rng.uniform(0.7, 1.4)),
        jpeg_quality=int(rng.integers(40, 81)),
    )


def only_effects(draws: CameraDraws, effects: tuple[str, ...]) -> CameraDraws:
    """``draws`` with every effect not in ``effects`` made neutral (module docstring)."""
    neutral = {"defocus": dict(defocus_radius_px=0.0), "bloom": dict(bloom_strength=0.0),
               "vignetting": dict(vignetting=0.0), "colour-cast": dict(gains=(1.0, 1.0, 1.0)),
               "noise": dict(full_well=0.0, read_sigma=0.0), "gamma": dict(gamma=1.0), "jpeg": dict(jpeg_quality=0)}
    changes = {key: value for effect, fields in neutral.items() if effect not in effects for key, value in fields.items()}
    return dataclasses.replace(draws, **changes)


def sequence_draws(seed: int, index: int, look: Look) -> PolygonDraws | CameraDraws:
    """Sequence ``index``'s draws for ``look``: a pure function of its arguments."""
    rng = np.random.default_rng(sequence_seed(seed, index, look))
    if look == "camera":
        return draw_camera_look(rng)
    parts = polygon_model().part_names
    return draw_polygon_look(rng, look == "polygons-hard", parts)


# ------------------------------------------------------------------------------- polygon renderer


@dataclass(frozen=True)
class PolygonModel:
    """The mesh as the polygon renderer needs it: triangles (T, 3, 3) body frame, metres; part
    (T,) index into ``albedo`` (P, 3) linear RGB and ``part_names``; piece (T,) connected piece;
    piece_centres (C, 3) body frame."""

    triangles: np.ndarray
    part: np.ndarray
    albedo: np.ndarray
    part_names: list[str]
    piece: np.ndarray
    piece_centres: np.ndarray


def mesh_pieces(triangles: np.ndarray) -> np.ndarray:
    """(T,) label of each triangle's connected piece (triangles sharing a vertex position)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    keys = np.round(triangles.reshape(-1, 3) * 1e5).astype(np.int64)  # 10 um: the same corner
    _, vertex = np.unique(keys, axis=0, return_inverse=True)
    vertex = vertex.reshape(-1, 3)
    a = np.concatenate([vertex[:, 0], vertex[:, 1]])
    b = np.concatenate([vertex[:, 1], vertex[:, 2]])
    n = int(vertex.max()) + 1
    graph = coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels[vertex[:, 0]]


@lru_cache(maxsize=1)
def polygon_model() -> PolygonModel:
    """The Proba-2-like model, prepared once per process."""
    from spacepose.synthetic.spacecraft import proba2_model

    model = proba2_model()
    triangles = model.mesh.triangles()
    ids = sorted(model.parts)
    part = np.searchsorted(ids, model.mesh.part_ids[::3].astype(np.int64))
    albedo = np.array([model.parts[i].material.albedo for i in ids], dtype=np.float64)
    piece = mesh_pieces(triangles)
    centres = np.array([triangles[piece == p].reshape(-1, 3).mean(axis=0) for p in range(piece.max() + 1)])
    return PolygonModel(triangles, part, albedo, [model.parts[i].name for i in ids], piece, centres)


def tinted_albedo(model: PolygonModel, tints: dict[str, tuple[float, float, float]]) -> np.ndarray:
    """(P, 3) part colours after each part's hue / saturation / brightness tint."""
    out = np.empty_like(model.albedo)
    for k, name in enumerate(model.part_names):
        hue, sat, value = tints[name]
        h, s, v = colorsys.rgb_to_hsv(*model.albedo[k])
        out[k] = colorsys.hsv_to_rgb((h + hue) % 1.0, min(1.0, s * sat), v * value)
    return np.clip(out, 0.0, 1.0)


def visible_triangles(model: PolygonModel, q: np.ndarray, t: np.ndarray, camera: Camera) -> tuple:
    """Posed, culled and painter-ordered triangles: (pixels (n, 3, 2), unit normals (n, 3), part (n,))."""
    from spacepose.geometry import project_camera_points, quat_to_matrix

    R = quat_to_matrix(np.asarray(q, dtype=np.float64))
    t = np.asarray(t, dtype=np.float64).reshape(3)
    cam = model.triangles @ R.T + t  # (T, 3, 3)
    normal = np.cross(cam[:, 1] - cam[:, 0], cam[:, 2] - cam[:, 0])
    keep = (np.einsum("ij,ij->i", normal, cam[:, 0]) < 0) & (cam[:, :, 2].min(axis=1) > NEAR_M)
    cam, normal, part, piece = cam[keep], normal[keep], model.part[keep], model.piece[keep]
    uv = project_camera_points(cam, camera.K, camera.dist)  # (n, 3, 2)
    inside = ((uv[:, :, 0].max(1) >= -1) & (uv[:, :, 0].min(1) <= camera.width)
              & (uv[:, :, 1].max(1) >= -1) & (uv[:, :, 1].min(1) <= camera.height))
    cam, normal, part, piece, uv = cam[inside], normal[inside], part[inside], piece[inside], uv[inside]
    piece_distance = np.linalg.norm(model.piece_centres @ R.T + t, axis=1)[piece]
    triangle_distance = np.linalg.norm(cam.mean(axis=1), axis=1)
    order = np.lexsort((-triangle_distance, -piece_distance))  # far to near; last key is primary
    normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    return uv[order], normal[order], part[order]


def shade(normal: np.ndarray, part: np.ndarray, albedo: np.ndarray, draws: PolygonDraws) -> np.ndarray:
    """(n, 3) display colours, 0..255 floats: flat Lambert plus ambient, gamma 1/2.2."""
    lambert = np.maximum(normal @ np.asarray(draws.light), 0.0)
    linear = albedo[part] * (draws.ambient + draws.gain * lambert)[:, None]
    return 255.0 * np.clip(linear, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA)


def fill_triangles(image: np.ndarray, uv: np.ndarray, colours: np.ndarray) -> None:
    """Paint the triangles in order onto uint8 ``image`` (anti-aliased, 1/16 px vertices)."""
    centre = uv.mean(axis=1, keepdims=True)
    away = uv - centre
    grown = uv + GROW_PX * away / np.maximum(np.linalg.norm(away, axis=2, keepdims=True), 1e-9)
    fixed = np.rint(grown * (1 << SUBPIXEL_BITS)).astype(np.int32)
    for points, colour in zip(fixed, colours.tolist()):
        cv2.fillConvexPoly(image, points, colour, cv2.LINE_AA, SUBPIXEL_BITS)


def render_polygons(frame: Frame, camera: Camera, draws: PolygonDraws, background: np.ndarray,
                    albedo: np.ndarray) -> np.ndarray:
    """The spacecraft at ``frame``'s pose over ``background``: uint8 (H, W, 3) RGB, before blur and noise."""
    uv, normal, part = visible_triangles(polygon_model(), frame.q, frame.t, camera)
    image = background.copy()
    fill_triangles(image, uv, shade(normal, part, albedo, draws))
    return image


def _linear_ramp(width: int, height: int, direction: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) values from ``lo`` to ``hi`` along ``direction`` over the image."""
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, width), np.linspace(-0.5, 0.5, height))
    s = x * direction[0] + y * direction[1]
    s = (s - s.min()) / max(float(np.ptp(s)), 1e-12)
    return lo + (hi - lo) * s


def _room(params: dict, width: int, height: int) -> np.ndarray:
    x, y = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    horizon = params["horizon"] * height + (x - 0.5 * width) * np.tan(np.radians(params["tilt_deg"]))
    wall_top, wall_low = params["wall"]
    floor_high, floor_low = params["floor"]
    above = wall_top + (wall_low - wall_top) * np.clip(y / np.maximum(horizon, 1.0), 0, 1)
    below = floor_high + (floor_low - floor_high) * np.clip((y - horizon) / np.maximum(height - horizon, 1.0), 0, 1)
    grey = np.where(y < horizon, above, below)
    image = grey[:, :, None] * np.asarray(params["tint"])[None, None, :]
    for cx, cy, w, h, level in params["clutter"]:
        x0, y0 = int((cx - w / 2) * width), int((cy - h / 2) * height)
        x1, y1 = int((cx + w / 2) * width), int((cy + h / 2) * height)
        cv2.rectangle(image, (x0, y0), (x1, y1), (level, level, level), -1, cv2.LINE_AA)
    return image


def draw_background(params: dict, width: int, height: int) -> np.ndarray:
    """A sequence's background: uint8 (H, W, 3) RGB from ``params`` ("gradient", "dots" or "room")."""
    kind = params["kind"]
    if kind == "gradient":
        angle = np.radians(params["angle_deg"])
        grey = _linear_ramp(width, height, np.array([np.cos(angle), np.sin(angle)]), *params["levels"])
        image = np.repeat(grey[:, :, None], 3, axis=2)
    elif kind == "dots":
        image = np.zeros((height, width, 3))
        for x, y, level, radius in params["dots"]:
            centre = (int(round(x * (width - 1))), int(round(y * (height - 1))))
            cv2.circle(image, centre, int(radius), (level, level, level), -1, cv2.LINE_AA)
    elif kind == "room":
        image = _room(params, width, height)
    else:
        raise ValueError(f"unknown background kind {kind!r}")
    return np.clip(np.rint(255.0 * image), 0, 255).astype(np.uint8)


def finish_polygons(image: np.ndarray, draws: PolygonDraws, rng: np.random.Generator) -> np.ndarray:
    """Slight Gaussian blur, then Gaussian sensor noise; uint8 in and out."""
    x = cv2.GaussianBlur(image.astype(np.float32), (0, 0), draws.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    x += rng.standard_normal(x.shape, dtype=np.float32) * np.float32(255.0 * draws.noise_sigma)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------- camera look


def disk_kernel(radius: float) -> np.ndarray:
    """A normalised disk of ``radius`` px (edge pixels weighted by their 8x8-supersampled coverage)."""
    half = int(np.ceil(radius))
    offsets = (np.arange(8) + 0.5) / 8 - 0.5
    grid = np.arange(-half, half + 1, dtype=np.float64)
    fine = (grid[:, None] + offsets[None, :]).ravel()
    fx, fy = np.meshgrid(fine, fine)
    inside = (fx * fx + fy * fy <= radius * radius).astype(np.float64)
    size = 2 * half + 1
    kernel = inside.reshape(size, 8, size, 8).mean(axis=(1, 3))
    return (kernel / kernel.sum()).astype(np.float32)


def vignette(width: int, height: int, strength: float) -> np.ndarray:
    """(H, W) float32 gain 1 - strength r^2, r the distance from the centre, 1 at the corners."""
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, width), np.linspace(-1.0, 1.0, height))
    return (1.0 - strength * 0.5 * (x * x + y * y)).astype(np.float32)


def wide_blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur of ``sigma`` px, done at a lower resolution (sigma 4 px there) when wide."""
    height, width = x.shape[:2]
    factor = max(1, int(sigma // 4))
    if factor == 1:
        return cv2.GaussianBlur(x, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    small = cv2.resize(x, (max(1, width // factor), max(1, height // factor)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / factor, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)


def camera_optics(x: np.ndarray, draws: CameraDraws) -> np.ndarray:
    """Defocus, bloom, vignetting and colour cast on float32 (H, W, 3) values in [0, 1]."""
    if draws.defocus_radius_px > 0:
        x = cv2.filter2D(x, -1, disk_kernel(draws.defocus_radius_px), borderType=cv2.BORDER_REFLECT)
    height, width = x.shape[:2]
    excess = np.maximum(x - np.float32(draws.bloom_threshold), 0.0)
    bloom = wide_blur(excess, draws.bloom_sigma_frac * float(np.hypot(width, height)))
    x = x + np.float32(draws.bloom_strength) * bloom
    x *= vignette(width, height, draws.vignetting)[:, :, None]
    x *= np.asarray(draws.gains, dtype=np.float32)[None, None, :]
    return x


def camera_look(rgb: np.ndarray, draws: CameraDraws, rng: np.random.Generator) -> np.ndarray:
    """uint8 (H, W, 3) RGB -> the same scene through the sequence's camera, uint8 RGB."""
    x = camera_optics(rgb.astype(np.float32) / np.float32(255.0), draws)
    x = np.clip(x, 0.0, None)
    shot = x / np.float32(draws.full_well) if draws.full_well > 0 else np.zeros_like(x)
    x += rng.standard_normal(x.shape, dtype=np.float32) * np.sqrt(shot + np.float32(draws.read_sigma**2))
    x = np.clip(x, 0.0, 1.0) ** np.float32(draws.gamma)
    quantised = np.clip(np.rint(255.0 * x), 0, 255).astype(np.uint8)
    if draws.jpeg_quality <= 0:
        return quantised
    bgr = jpeg_round_trip(cv2.cvtColor(quantised, cv2.COLOR_RGB2BGR), draws.jpeg_quality)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------------------- the jobs


@dataclass(frozen=True)
class SequenceJob:
    """Some frames of one sequence to restyle: ``index`` is the sequence's seed index,
    ``positions`` the frames' places in its frame order, ``targets`` the output image paths."""

    look: str
    seed: int
    index: int
    name: str
    camera: Camera
    frames: tuple[Frame, ...]
    positions: tuple[int, ...]
    targets: tuple[str, ...]
    effects: tuple[str, ...] = CAMERA_EFFECTS  # the camera look's effects kept (``only_effects``)


def read_rgb(path: Path) -> np.ndarray:
    """An image file as uint8 (H, W, 3) RGB; DataError naming the file if OpenCV cannot read it."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: cannot read the image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def encode_image(rgb: np.ndarray, name: str) -> bytes:
    """File bytes for ``name``: PNG by spacepose.data.png, another suffix (e.g. .jpg) by OpenCV."""
    from spacepose.data.png import encode_png

    suffix = Path(name).suffix.lower()
    if suffix == ".png":
        return encode_png(rgb, 1, rgb=True)
    ok, data = cv2.imencode(suffix, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise DataError(f"{name}: OpenCV cannot write images with suffix {suffix!r}")
    return data.tobytes()


def job_draws(seed: int, index: int, look: Look, effects: tuple[str, ...]) -> PolygonDraws | CameraDraws:
    """``sequence_draws`` with the camera look's effects outside ``effects`` made neutral."""
    draws = sequence_draws(seed, index, look)
    return only_effects(draws, effects) if isinstance(draws, CameraDraws) else draws


def restyle_job(job: SequenceJob) -> int:
    """Restyle and write the job's frames; returns how many. A pure function of the job."""
    draws = job_draws(job.seed, job.index, job.look, job.effects)
    cam = job.camera
    background = albedo = None
    if isinstance(draws, PolygonDraws):
        background = draw_background(draws.background, cam.width, cam.height)
        albedo = tinted_albedo(polygon_model(), draws.tints)
    for frame, position, target in zip(job.frames, job.positions, job.targets):
        rng = frame_rng(job.seed, job.index, job.look, position)
        if isinstance(draws, PolygonDraws):
            rgb = finish_polygons(render_polygons(frame, cam, draws, background, albedo), draws, rng)
        else:
            rgb = camera_look(read_rgb(frame.image_path), draws, rng)
        atomic_write_bytes(target, encode_image(rgb, target), durable=False)
    return len(job.frames)


def _worker_init() -> None:
    cv2.setNumThreads(1)  # the pool runs one process per core


def plan_jobs(dataset: Dataset, splits: list[str], out: Path, look: Look, seed: int,
              effects: tuple[str, ...] = CAMERA_EFFECTS) -> list[SequenceJob]:
    """The restyle work of ``splits``: one job per ``FRAMES_PER_JOB`` frames of a sequence."""
    names = sorted({s.name for sequences in dataset.splits.values() for s in sequences})
    index_of = {name: i for i, name in enumerate(names)}
    jobs = []
    for split in splits:
        for sequence in dataset.split(split):
            if look != "camera":
                _require_poses(dataset, split, sequence.frames)
            for start in range(0, len(sequence.frames), FRAMES_PER_JOB):
                frames = tuple(sequence.frames[start:start + FRAMES_PER_JOB])
                targets = tuple(str(out / image_relpath(f)) for f in frames)
                positions = tuple(range(start, start + len(frames)))
                jobs.append(SequenceJob(look, seed, index_of[sequence.name], sequence.name, dataset.camera,
                                        frames, positions, targets, effects))
    return jobs


def _require_poses(dataset: Dataset, split: str, frames: list[Frame]) -> None:
    missing = [f for f in frames if not f.has_pose]
    if missing:
        raise DataError(
            f"{dataset.root / f'{split}.csv'}: the polygon looks need a pose for every frame, "
            f"{missing[0].sequence}/{missing[0].filename} has none (restyle split '{split}' with --look camera, "
            "or leave it out of --split)"
        )


def run_jobs(jobs: list[SequenceJob], workers: int, progress: bool) -> None:
    """Run ``jobs`` in this process (``workers`` 1) or a spawn pool (0: one process per usable core)."""
    from spacepose.progress import progress_bar
    from spacepose.resources import usable_cores

    count = max(1, min(workers or usable_cores(), len(jobs)))
    total = sum(len(j.frames) for j in jobs)
    with progress_bar(total=total, unit="frame", desc="restyle", enabled=progress) as bar:
        if count == 1:
            for job in jobs:
                bar.update(restyle_job(job))
            return
        with multiprocessing.get_context("spawn").Pool(count, initializer=_worker_init) as pool:
            for done in pool.imap_unordered(restyle_job, jobs):
                bar.update(done)


# ------------------------------------------------------------------------------------- the folder


def image_relpath(frame: Frame) -> Path:
    """Where a frame's image lies inside a neutral dataset."""
    return Path("images") / frame.sequence / frame.filename


def read_source(data: Path) -> tuple[Dataset, dict]:
    """The dataset at ``data`` and its dataset.json; DataError naming --data and the file."""
    from spacepose.data import neutral

    data = Path(data)
    if not data.is_dir():
        raise DataError(f"--data {data}: not a folder")
    from spacepose.data.table import require_images

    try:
        dataset = neutral.read_neutral(data)
        require_images([f for split in dataset.splits for s in dataset.split(split) for f in s.frames])
        return dataset, neutral.read_dataset_json(data)
    except DataError as exc:
        raise DataError(f"--data {data}: not a usable neutral dataset: {exc}") from None


def prepare_out(data: Path, out: Path) -> None:
    """Create ``out``: it must be new or empty and neither inside ``data`` nor hold it."""
    src, dst = Path(data).resolve(), Path(out).resolve()
    if dst == src or src in dst.parents or dst in src.parents:
        raise DataError(f"--out {out}: must be a folder outside --data {data} (and not holding it)")
    if dst.exists() and not dst.is_dir():
        raise DataError(f"--out {out}: exists and is not a folder")
    if dst.is_dir() and any(dst.iterdir()):
        raise DataError(f"--out {out}: folder is not empty; choose a new or empty folder")
    dst.mkdir(parents=True, exist_ok=True)


def copy_unchanged(data: Path, out: Path, skip: set[Path]) -> int:
    """Copy every file of ``data`` but dataset.json and the ``skip`` paths (relative); returns the count."""
    data, out = Path(data), Path(out)
    copied = 0
    for folder, _, files in os.walk(data):
        for name in files:
            rel = (Path(folder) / name).relative_to(data)
            if rel == Path("dataset.json") or rel in skip:
                continue
            target = out / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(folder) / name, target)
            copied += 1
    return copied


def parse_splits(text: str | list[str] | tuple[str, ...], dataset: Dataset) -> list[str]:
    """A comma list (or a list) of split names, each a split of ``dataset``; DataError naming --split."""
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text) if s.strip()]
    available = ", ".join(dataset.splits) or "none"
    if not names:
        raise DataError(f"--split: no split named; the dataset has {available}")
    unknown = [s for s in names if s not in dataset.splits]
    if unknown:
        raise DataError(f"--split: no split {', '.join(map(repr, unknown))} in {dataset.root}; it has {available}")
    return list(dict.fromkeys(names))


def restyle_info(look: Look, seed: int, splits: list[str], dataset: Dataset, jobs: list[SequenceJob],
                 previous: dict | None, effects: tuple[str, ...] = CAMERA_EFFECTS) -> dict:
    """dataset.json's "restyle" entry."""
    from spacepose import __version__

    split_of = {s.name: split for split in splits for s in dataset.split(split)}
    sequences = {}
    for job in jobs:
        if job.name not in sequences:
            draws = dataclasses.asdict(job_draws(seed, job.index, look, effects))
            sequences[job.name] = {"split": split_of[job.name], "index": job.index, **draws}
    info = {
        "look": look, "seed": int(seed), "splits": splits, "version": __version__,
        "module": "spacepose.synthetic.restyle", "salt": LOOK_SALT[look],
        "unchanged": "labels, camera.json, points.json, splits/, extras/ and the other splits' images",
        "sequences": sequences,
    }
    if look == "camera":
        info["effects"] = list(effects)
    else:
        info["model"] = "proba2-like"
        info["points_match_model"] = points_match_model(dataset)
    if previous is not None:
        info["previous"] = previous
    return info


def points_match_model(dataset: Dataset) -> bool:
    """Whether points.json holds the Proba-2-like model's keypoints (the mesh the polygon looks draw)."""
    from spacepose.synthetic.spacecraft import proba2_model

    expected = proba2_model().keypoints
    return dataset.keypoints_3d.shape == expected.shape and bool(np.allclose(dataset.keypoints_3d, expected, atol=1e-6))


def restyle_dataset(data: Path, out: Path, look: str, seed: int = 0,
                    splits: str | list[str] | tuple[str, ...] = DEFAULT_SPLITS, workers: int = 0,
                    progress: bool = True, effects: str | list[str] | tuple[str, ...] | None = None) -> Path:
    """Write ``data`` restyled in ``look`` into ``out`` (module docstring) and return ``out``;
    ``effects``: the camera look's effects to keep (None: all, ``check_effects``).

    Raises ConfigError for a bad look, seed or worker count and DataError for unusable folders.
    With several workers they are spawned processes: a calling script needs the
    ``if __name__ == "__main__":`` guard.
    """
    from spacepose.data.neutral import write_dataset_json

    look = check_look(look)
    kept = check_effects(effects, look)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed {seed!r}: expected an integer >= 0")
    if workers < 0:
        raise ConfigError(f"--workers {workers}: expected >= 0 (0 = one per usable core)")
    dataset, info = read_source(data)
    mesh = info.get("generator", {}).get("mesh") if isinstance(info.get("generator"), dict) else None
    if mesh and look != "camera":  # the polygon renderer draws the built-in model's mesh only
        raise ConfigError(f"--look {look}: {data} was generated from the mesh {mesh.get('file')}, and the polygon looks "
                          "draw the built-in Proba-2-like model; expected --look camera for it")
    chosen = parse_splits(splits, dataset)
    out = Path(out)
    jobs = plan_jobs(dataset, chosen, out, look, seed, kept)  # refuses unlabelled frames before writing
    prepare_out(data, out)
    skip = {image_relpath(f) for job in jobs for f in job.frames}
    copy_unchanged(Path(data), out, skip)
    run_jobs(jobs, workers, progress)
    entry = restyle_info(look, seed, chosen, dataset, jobs, info.get("restyle"), kept)
    write_dataset_json(out / "dataset.json", {**info, "restyle": entry})
    return out


# -------------------------------------------------------------------------------------------- CLI


