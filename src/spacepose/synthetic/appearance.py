"""Domain randomisation: a look drawn per sequence, so a model learns the spacecraft, not the renderer.

``spacepose generate --appearance randomized`` draws, for every sequence, from ranges held in
``AppearanceRanges`` (each a ``(low, high)`` pair a user can narrow or widen, within the bounds in
``RANGE_BOUNDS``):

- materials: every part's albedo (a brightness gain and a hue rotation), specular strength,
  roughness (the Blinn-Phong exponent is divided by it), the MLI crinkle strength, and the solar
  cells' colour from a palette of real cell colours (blue, deep blue, black, violet, grey);
- lighting: the Sun's intensity and colour (a black-body-like tint), the ambient fill and the
  Earth-shine; with probability ``lab_probability`` a *lab* scene instead: one spot light at a
  finite distance with inverse-square falloff and a soft cone, in a dark room;
- background: black, stars, the Earth (as the default generator draws them) or, for lab scenes, a
  cluttered dark room (walls, a floor, dim panels and rails);
- camera (``CameraLook``, applied by ``camera_effects``): exposure, display gamma, shot and read
  noise, defocus, motion blur along the frame's motion (sub-frame renders over the exposure time),
  bloom and glare streaks around highlights, vignetting, a colour cast and JPEG quality;
- surfaces (``Surface``, off unless its probabilities are set): flat shading (each triangle lit by
  its own plane, as an STL export or a flat-shading renderer draws it) and a value-noise texture
  over every part's albedo (Tobin et al. 2017's random textures, so that no one renderer's surface
  detail becomes a cue).

Every draw comes from ``SeedSequence([seed, sequence, APPEARANCE_SALT])``, a stream of its own: the
default look draws nothing from it, so default datasets keep their bytes, and a randomised dataset
is the same bytes for the same seed whatever the number of workers. The surfaces draw from a stream
of their own (``SURFACE_SALT``), so turning them on leaves every other draw of a sequence as it
was. ``Appearance.info()`` is what ``dataset.json`` records per sequence.

``--appearance mixed`` draws the randomised look for the odd-numbered sequences and keeps the
default look for the even ones: each sequence is byte for byte the one of the same seed's default
or randomized dataset, so a model trained on it learns the varied looks without losing the
default look's precision (benchmarks/results/domain_shift.md's mixed arms).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from spacepose.config import ConfigError
from spacepose.synthetic.spacecraft import PATTERN_CELLS, Material, Part

AppearanceName = Literal["default", "randomized", "mixed"]
APPEARANCES: tuple[str, ...] = ("default", "randomized", "mixed")
APPEARANCE_SALT = 0xA99E  # the appearance's own random stream (see the module docstring)
SURFACE_SALT = 0x5F1A  # the surfaces' stream, apart so that their keys move no other draw
BACKGROUND_KINDS = ("black", "stars", "earth", "lab")

# Solar cell colours (linear RGB albedo): blue and deep-blue silicon, black PERC-like, violet
# GaAs triple junction, grey degraded/back-contact.
CELL_PALETTE = (
    (0.025, 0.04, 0.13),
    (0.01, 0.02, 0.08),
    (0.012, 0.012, 0.016),
    (0.05, 0.025, 0.1),
    (0.09, 0.09, 0.1),
)


@dataclass(frozen=True)
class AppearanceRanges:
    """The randomised look's ranges, each ``(low, high)`` with low <= high; units in the comments.

    Probabilities are single floats in [0, 1]. ``spacepose generate --appearance-range
    KEY=LOW,HIGH`` sets a range; ``validate`` checks every value against ``RANGE_BOUNDS``.
    """

    albedo_gain: tuple[float, float] = (0.5, 1.6)  # multiplies every part's albedo
    hue_shift_deg: tuple[float, float] = (-25.0, 25.0)  # rotation of the albedo about the grey axis
    specular_gain: tuple[float, float] = (0.2, 3.0)  # multiplies every part's specular colour
    roughness: tuple[float, float] = (0.4, 3.0)  # divides the Blinn-Phong exponent
    mli_strength: tuple[float, float] = (0.0, 2.0)  # crinkle amplitude, 1 = the default foil
    sun_intensity: tuple[float, float] = (0.5, 1.8)
    sun_temperature: tuple[float, float] = (-1.0, 1.0)  # -1 warm (reddish), 0 white, +1 cool (bluish)
    ambient: tuple[float, float] = (0.0, 0.15)  # fill light, fraction of the Sun
    earthshine: tuple[float, float] = (0.0, 0.35)  # Earth-shine at a fully lit Earth (default 0.12)
    exposure: tuple[float, float] = (0.5, 2.2)  # linear gain before the display curve
    gamma: tuple[float, float] = (1.6, 2.8)  # display gamma (the default look: 2.2)
    read_noise: tuple[float, float] = (0.0, 0.01)  # std of linear values (gamma makes it ~5x larger in the dark)
    shot_noise: tuple[float, float] = (0.0, 0.004)  # variance per unit linear value
    defocus_px: tuple[float, float] = (0.5, 2.5)  # disc radius when defocused (full-image px)
    blur_exposure_s: tuple[float, float] = (0.02, 0.2)  # exposure time when motion-blurred
    bloom: tuple[float, float] = (0.1, 0.8)  # strength of the halo around highlights
    vignetting: tuple[float, float] = (0.0, 0.5)  # darkening at the image corners
    colour_cast: tuple[float, float] = (0.85, 1.15)  # per-channel gain of the white balance
    jpeg_quality: tuple[float, float] = (35.0, 95.0)
    lab_distance: tuple[float, float] = (1.0, 3.0)  # spot light to target, multiples of the camera range
    lab_cone_deg: tuple[float, float] = (12.0, 40.0)  # the spot's half angle
    lab_probability: float = 0.2
    background_earth: float = 0.35  # shares of the non-lab backgrounds (the rest: black and stars)
    background_black: float = 0.3
    defocus_probability: float = 0.3
    motion_blur_probability: float = 0.3
    bloom_probability: float = 0.5
    glare_probability: float = 0.3
    jpeg_probability: float = 0.5
    # Surfaces: off by default, so the randomised datasets made before them keep their bytes.
    flat_shading_probability: float = 0.0
    texture_probability: float = 0.0
    texture_contrast: tuple[float, float] = (0.3, 0.9)  # 0: no texture, 1: albedo from 0 to 2x
    texture_cell: tuple[float, float] = (0.02, 0.25)  # noise cell, fraction of the model's bounding radius

    def validate(self) -> None:
        """Raise ConfigError naming the first key out of its bounds."""
        for item in dataclasses.fields(self):
            value = getattr(self, item.name)
            low, high = RANGE_BOUNDS[item.name]
            key = f"appearance range {item.name}"
            if isinstance(value, tuple):
                if len(value) != 2 or not all(np.isfinite(v) for v in value) or value[0] > value[1]:
                    raise ConfigError(f"{key} = {value!r}; expected (low, high) with low <= high")
                if value[0] < low or value[1] > high:
                    raise ConfigError(f"{key} = {value!r}; expected values in [{low}, {high}]")
            elif not (np.isfinite(value) and low <= value <= high):
                raise ConfigError(f"{key} = {value!r}; expected a value in [{low}, {high}]")
        if self.background_earth + self.background_black > 1.0:
            raise ConfigError("appearance ranges background_earth + background_black exceed 1")

    def surfaces_on(self) -> bool:
        return self.flat_shading_probability > 0.0 or self.texture_probability > 0.0

    def to_json(self) -> dict:
        """JSON-ready; the surface keys only when a surface probability is set, so the records of
        randomised datasets made before surfaces existed keep their bytes."""
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
        if not self.surfaces_on():
            for key in SURFACE_KEYS:
                out.pop(key)
        return out


SURFACE_KEYS = ("flat_shading_probability", "texture_probability", "texture_contrast", "texture_cell")


# What each range may span: physical limits, or the span beyond which the image stops being a
# photograph of the target (a gamma of 5, an exposure gain of 20).
RANGE_BOUNDS: dict[str, tuple[float, float]] = {
    "albedo_gain": (0.05, 4.0), "hue_shift_deg": (-180.0, 180.0), "specular_gain": (0.0, 10.0),
    "roughness": (0.05, 20.0), "mli_strength": (0.0, 4.0), "sun_intensity": (0.05, 5.0),
    "sun_temperature": (-1.0, 1.0), "ambient": (0.0, 1.0), "earthshine": (0.0, 1.0),
    "exposure": (0.05, 10.0), "gamma": (1.0, 4.0), "read_noise": (0.0, 0.2), "shot_noise": (0.0, 0.1),
    "defocus_px": (0.0, 10.0), "blur_exposure_s": (0.0, 1.0), "bloom": (0.0, 3.0),
    "vignetting": (0.0, 0.95), "colour_cast": (0.5, 1.5), "jpeg_quality": (5.0, 100.0),
    "lab_distance": (0.5, 10.0), "lab_cone_deg": (2.0, 89.0),
    "texture_contrast": (0.0, 1.0), "texture_cell": (0.005, 2.0),
    **{name: (0.0, 1.0) for name in ("lab_probability", "background_earth", "background_black",
                                      "defocus_probability", "motion_blur_probability", "bloom_probability",
                                      "glare_probability", "jpeg_probability", "flat_shading_probability",
                                      "texture_probability")},
}


@dataclass(frozen=True)
class CameraLook:
    """The camera of one sequence (``camera_effects.apply_camera``). 0 switches an effect off.

    gamma: display gamma the image is re-encoded with (2.2 = the renderer's); read_noise (std) and
    shot_noise (variance per unit value) on linear values in [0, 1]; defocus_px: disc radius;
    bloom: halo strength over highlights (linear values above ``bloom_threshold``); glare: 1 adds
    four-/six-pointed streaks at the brightest highlights; vignetting: darkening at the corners;
    colour_gains (3,) RGB white balance; jpeg_quality: 0 = no JPEG round trip, else 5..100.
    """

    gamma: float = 2.2
    read_noise: float = 0.0
    shot_noise: float = 0.0
    defocus_px: float = 0.0
    bloom: float = 0.0
    bloom_threshold: float = 0.85
    glare: int = 0
    glare_rays: int = 4
    vignetting: float = 0.0
    colour_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    jpeg_quality: int = 0

    def is_identity(self) -> bool:
        return self == CameraLook()


@dataclass(frozen=True)
class Surface:
    """How one sequence's surfaces are shaded beyond their materials (the model pass's uniforms).

    flat: shade every triangle with its own plane's normal instead of the mesh's interpolated
    ones. texture_contrast in [0, 1]: a value-noise pattern n in [0, 1] per channel (mostly grey,
    a little colour) multiplies each part's albedo by 1 + contrast * (2 n - 1) (0: no texture);
    texture_cell_m: the noise's cell in body metres; texture_offset (3,): where in the noise the
    body sits (each part is offset further by its id, so parts differ). The default is the
    renderer without either.
    """

    flat: bool = False
    texture_contrast: float = 0.0
    texture_cell_m: float = 0.1
    texture_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def is_identity(self) -> bool:
        return not self.flat and self.texture_contrast == 0.0


@dataclass(frozen=True)
class SpotLight:
    """A lab lamp fixed in the camera frame: position (3,) m, unit direction (3,) it points along,
    cone half angle (deg, soft edge over its outer 20 %), and the distance (m) at which its
    irradiance equals ``Scene.sun_intensity`` (inverse-square falloff around it)."""

    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    cone_deg: float
    reference_distance: float


@dataclass(frozen=True)
class Appearance:
    """One sequence's look: materials by part id, lighting, background kind, exposure, camera."""

    materials: dict[int, Material]
    pattern_strength: float
    sun_intensity: float
    sun_colour: tuple[float, float, float]
    ambient: float
    earthshine: float
    exposure: float
    background: str  # one of BACKGROUND_KINDS
    spot: SpotLight | None
    blur_exposure_s: float  # 0: no motion blur
    camera: CameraLook = field(default_factory=CameraLook)
    surface: Surface = field(default_factory=Surface)

    def info(self) -> dict:
        """JSON-ready record for dataset.json."""

        def rounded(value):
            if isinstance(value, (tuple, list)):
                return [rounded(v) for v in value]
            return round(float(value), 5) if isinstance(value, float) else value

        surface = {} if self.surface.is_identity() else {
            "surface": {k: rounded(v) for k, v in dataclasses.asdict(self.surface).items()}}
        return {
            "background": self.background,
            "lighting": "lab" if self.spot is not None else "sun",
            "materials": {str(pid): {"albedo": rounded(m.albedo), "specular": rounded(m.specular),
                                     "shininess": rounded(m.shininess)} for pid, m in self.materials.items()},
            "mli_strength": rounded(self.pattern_strength),
            "sun_intensity": rounded(self.sun_intensity), "sun_colour": rounded(self.sun_colour),
            "ambient": rounded(self.ambient), "earthshine": rounded(self.earthshine),
            "exposure": rounded(self.exposure), "blur_exposure_s": rounded(self.blur_exposure_s),
            "spot": None if self.spot is None else {k: rounded(v) for k, v in dataclasses.asdict(self.spot).items()},
            "camera": {k: rounded(v) for k, v in dataclasses.asdict(self.camera).items()},
            **surface,
        }


def randomizes_sequence(appearance: str, sequence_index: int) -> bool:
    """Whether sequence ``sequence_index`` of a dataset of ``appearance`` gets a randomised look."""
    return appearance == "randomized" or (appearance == "mixed" and sequence_index % 2 == 1)


def appearance_rng(seed: int, sequence_index: int) -> np.random.Generator:
    """The appearance's own random stream for one sequence (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence([seed, sequence_index, APPEARANCE_SALT]))


def surface_rng(seed: int, sequence_index: int) -> np.random.Generator:
    """The surfaces' own random stream for one sequence (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence([seed, sequence_index, APPEARANCE_SALT, SURFACE_SALT]))


def sample_surface(rng: np.random.Generator, ranges: AppearanceRanges, bounding_radius_m: float) -> Surface:
    """One sequence's surfaces: flat shading and the texture each on with its probability; every
    value drawn either way (a fixed stream order). bounding_radius_m: the model's, which the
    texture's cell is a fraction of."""
    flat = rng.uniform() < ranges.flat_shading_probability
    textured = rng.uniform() < ranges.texture_probability
    contrast = _uniform(rng, ranges.texture_contrast)
    cell = _uniform(rng, ranges.texture_cell) * bounding_radius_m
    offset = tuple(float(x) for x in rng.uniform(0.0, 100.0, size=3))
    return Surface(bool(flat), contrast if textured else 0.0, cell, offset)  # type: ignore[arg-type]


def _uniform(rng: np.random.Generator, span: tuple[float, float]) -> float:
    return float(rng.uniform(span[0], span[1]))


def rotate_hue(rgb: np.ndarray, degrees: float) -> np.ndarray:
    """(..., 3) colours rotated by ``degrees`` about the grey axis (Rodrigues), clipped to [0, 1]."""
    axis = np.ones(3) / np.sqrt(3.0)
    a = np.radians(degrees)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = np.cos(a) * np.eye(3) + np.sin(a) * cross + (1.0 - np.cos(a)) * np.outer(axis, axis)
    return np.clip(np.asarray(rgb, dtype=np.float64) @ rotation.T, 0.0, 1.0)


def sun_colour(temperature: float) -> tuple[float, float, float]:
    """An RGB tint of mean 1: -1 warm (halogen-like), 0 white, +1 cool (overcast-sky-like)."""
    warm, cool = np.array([1.25, 0.98, 0.72]), np.array([0.85, 0.98, 1.2])
    tint = np.ones(3) + max(-temperature, 0.0) * (warm - 1.0) + max(temperature, 0.0) * (cool - 1.0)
    tint = tint / tint.mean()
    return tuple(float(x) for x in tint)  # type: ignore[return-value]


def sample_materials(rng: np.random.Generator, parts: dict[int, Part], ranges: AppearanceRanges) -> dict[int, Material]:
    """Every part's material varied (see the module docstring); solar cells from CELL_PALETTE."""
    gain = _uniform(rng, ranges.albedo_gain)
    hue = _uniform(rng, ranges.hue_shift_deg)
    specular_gain = _uniform(rng, ranges.specular_gain)
    roughness = _uniform(rng, ranges.roughness)
    cells = CELL_PALETTE[int(rng.integers(len(CELL_PALETTE)))]
    out = {}
    for pid, part in sorted(parts.items()):
        m = part.material
        albedo = cells if m.pattern == PATTERN_CELLS else m.albedo
        # Each part also gets a little of its own variation, as real parts age differently.
        albedo = rotate_hue(np.asarray(albedo) * gain * rng.uniform(0.85, 1.15), hue + rng.uniform(-5.0, 5.0))
        specular = np.clip(np.asarray(m.specular) * specular_gain * rng.uniform(0.8, 1.25), 0.0, 4.0)
        shininess = float(np.clip(m.shininess / roughness, 2.0, 2000.0))
        out[pid] = Material(tuple(float(x) for x in albedo), tuple(float(x) for x in specular), shininess, m.pattern)
    return out


def sample_camera_look(rng: np.random.Generator, ranges: AppearanceRanges) -> CameraLook:
    """The sequence's camera: each effect on with its probability, its strength from its range."""

    def maybe(probability: float, span: tuple[float, float]) -> float:
        on = rng.uniform() < probability
        value = _uniform(rng, span)  # drawn either way: the stream's order does not depend on ``on``
        return value if on else 0.0

    gamma = _uniform(rng, ranges.gamma)
    read_noise = _uniform(rng, ranges.read_noise)
    shot_noise = _uniform(rng, ranges.shot_noise)
    defocus = maybe(ranges.defocus_probability, ranges.defocus_px)
    bloom = maybe(ranges.bloom_probability, ranges.bloom)
    threshold = float(rng.uniform(0.7, 0.95))
    glare = int(rng.uniform() < ranges.glare_probability)
    rays = int(rng.choice([4, 6]))
    vignetting = _uniform(rng, ranges.vignetting)
    gains = tuple(float(rng.uniform(*ranges.colour_cast)) for _ in range(3))
    jpeg = maybe(ranges.jpeg_probability, ranges.jpeg_quality)
    return CameraLook(gamma, read_noise, shot_noise, defocus, bloom, threshold, glare, rays, vignetting,
                      gains, int(round(jpeg)))  # type: ignore[arg-type]


def sample_spot(rng: np.random.Generator, target: np.ndarray, ranges: AppearanceRanges) -> SpotLight:
    """A lamp aimed at ``target`` (3,) (the trajectory's median position, camera frame), from a
    direction 20..120 deg off the camera's back axis, ``lab_distance`` camera ranges away."""
    distance = np.linalg.norm(target) * _uniform(rng, ranges.lab_distance)
    angle = np.radians(rng.uniform(20.0, 120.0))
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    # Direction from the target towards the lamp: about the camera's back axis (0, 0, -1).
    towards_lamp = np.array([np.sin(angle) * np.cos(azimuth), np.sin(angle) * np.sin(azimuth), -np.cos(angle)])
    position = np.asarray(target, dtype=np.float64) + distance * towards_lamp
    cone = _uniform(rng, ranges.lab_cone_deg)
    return SpotLight(tuple(float(x) for x in position), tuple(float(-x) for x in towards_lamp), cone, float(distance))


def sample_appearance(
    rng: np.random.Generator, parts: dict[int, Part], target: np.ndarray, ranges: AppearanceRanges
) -> Appearance:
    """One sequence's randomised look. target: (3,) camera-frame median position of the body (m)."""
    materials = sample_materials(rng, parts, ranges)
    pattern_strength = _uniform(rng, ranges.mli_strength)
    lab = rng.uniform() < ranges.lab_probability
    background_draw = rng.uniform()
    if lab:
        background = "lab" if background_draw < 0.75 else "black"
    elif background_draw < ranges.background_earth:
        background = "earth"
    elif background_draw < ranges.background_earth + ranges.background_black:
        background = "black"
    else:
        background = "stars"
    spot = sample_spot(rng, target, ranges)  # drawn either way (a fixed stream order)
    blur = _uniform(rng, ranges.blur_exposure_s) if rng.uniform() < ranges.motion_blur_probability else 0.0
    return Appearance(
        materials=materials,
        pattern_strength=pattern_strength,
        sun_intensity=_uniform(rng, ranges.sun_intensity),
        sun_colour=sun_colour(_uniform(rng, ranges.sun_temperature)),
        ambient=_uniform(rng, ranges.ambient) if not lab else 0.2 * _uniform(rng, ranges.ambient),
        earthshine=_uniform(rng, ranges.earthshine) if background == "earth" else 0.0,
        exposure=_uniform(rng, ranges.exposure),
        background=background,
        spot=spot if lab else None,
        blur_exposure_s=blur,
        camera=sample_camera_look(rng, ranges),
    )
