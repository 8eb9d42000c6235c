"""``generate_dataset``: write synthetic sequences in the neutral format (docs/datasets.md), of the
built-in Proba-2-like model or of the user's mesh (``GeneratorOptions.model``,
``synthetic.mesh_model``).

Layout written under ``out``::

    camera.json  points.json           pinhole K (distCoeffs = 0: images are rendered without distortion)
    points/RT000.json ...              a fleet only: each sequence's own keypoints
    images/RT000/img000_RT000.png ...  8-bit RGB, sequences RT000, RT001, ...
    extras/RT000/{depth,mask,flow}/    optional, at the paths of records.extras_path
    {train,val,test}.csv               poses, timestamps (s), exact 2D keypoints with visibility, bbox
    splits/{train,val,test}.txt
    preview.png                        optional contact sheet
    dataset.json                       written last: a folder without it is an unfinished run

Determinism: sequence i draws everything from ``SeedSequence([seed, i])`` and the Earth and foil
textures from ``seed``, so the same seed gives byte-identical files whatever the number of workers
(one process per sequence at a time; each worker owns its GL context). Split membership follows the
sequence order: the first sequences train, then val, then test.

A mesh target: its scene is the built-in model's scaled by ``scene_scale`` (its bounding radius over
the built-in model's): ranges, distance bins, clip planes and the fixed parts of the occlusion
tolerances, so it spans the same share of the image. dataset.json's ``generator.mesh`` records how
the mesh was read (file, checksum, units, up axis, ``mesh_to_body``, parts, materials, winding), the
scale, the keypoints and each one's share of frames where it is visible, and the warnings (a nearly
symmetric keypoint set; a keypoint visible in under 10 % of the frames).

A fleet (``GeneratorOptions.fleet`` = N): sequence i renders procedural spacecraft i % N
(``synthetic.fleet.fleet_spacecraft(seed, i % N)``) and labels its extreme keypoints, written to
``points/<sequence>.json``, which readers give that sequence (``Sequence.keypoints_3d``).

Flow extras: for frame t, flow to t - g and t + g with g = ``gap``; at the ends of a sequence the
neighbour is clamped into the sequence and the file is named by the actual distance (as
``data.samples`` looks them up); a neighbour equal to t gets no file.
"""

from __future__ import annotations

import dataclasses
import io
import multiprocessing
import queue
import shutil
import traceback
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spacepose import __version__
from spacepose.atomic import atomic_write_bytes
from spacepose.config import ConfigError
from spacepose.data import neutral
from spacepose.data.png import encode_png
from spacepose.data.records import SPLITS, Camera, DataError, Frame, extras_path
from spacepose.resources import usable_cores
from spacepose.synthetic import gtflow, labels, scene, trajectories
from spacepose.synthetic.appearance import (
    APPEARANCES,
    Appearance,
    AppearanceRanges,
    appearance_rng,
    randomizes_sequence,
    sample_appearance,
    sample_surface,
    surface_rng,
)
from spacepose.synthetic.camera_effects import apply_camera
from spacepose.synthetic.mesh_model import DEFAULT_KEYPOINTS, Units, UpAxis
from spacepose.synthetic.renderer import (
    FAR_M,
    NEAR_M,
    Pose,
    Renderer,
    RenderingUnavailable,
    configure_llvmpipe_threads,
)
from spacepose.synthetic.fleet import fleet_spacecraft
from spacepose.synthetic.spacecraft import SpacecraftModel, proba2_model

EXTRAS = ("depth", "mask", "flow")
BACKGROUND_CHOICES = ("earth", "space", "mixed")
LIGHTING_CHOICES = ("easy", "hard", "mixed")
# What --overwrite removes (and nothing else): the entries this module writes.
GENERATED_ENTRIES = ("images", "extras", "splits", "points", "camera.json", "points.json", "preview.png") + tuple(
    f"{s}.csv" for s in SPLITS
)


@dataclass
class GeneratorOptions:
    """Everything ``generate_dataset`` can vary; the defaults are the CLI's.

    Sizes in pixels, angles in degrees, distances in metres, times in seconds. ``splits`` are
    relative shares of train / val / test (normalised; a zero share omits the split).
    """

    sequences: int = 20
    frames: int = 100
    width: int = 1280
    height: int = 720
    seed: int = 0
    splits: tuple[float, float, float] = (70.0, 15.0, 15.0)
    background: str = "mixed"  # "earth", "space" or "mixed" (per sequence, earth_fraction Earth)
    lighting: str = "mixed"  # "easy", "hard" or "mixed" (per sequence, hard_fraction hard)
    extras: tuple[str, ...] = ()  # any of "depth", "mask", "flow"
    gap: int = 7  # flow extras: t -> t - gap and t -> t + gap
    noise: bool = False
    motion_blur: bool = False
    antialias: bool = False  # 4-sample supersampling of the images (ground truth never is)
    preview: bool = False
    # 0: one spawned worker process per usable core (this process never holds a GL context); 1:
    # render in this process. Never changes the files written.
    workers: int = 0
    overwrite: bool = False
    fps: float = 10.0
    horizontal_fov_deg: float = 55.0
    range_m: tuple[float, float] = (3.5, 12.0)
    distance_thresholds_m: tuple[float, float] = trajectories.DISTANCE_THRESHOLDS_M
    helix_fraction: float = 0.2
    rotation_rate_deg_s: tuple[float, float] = (1.0, 6.0)
    in_view: float = 0.5  # the body origin stays within this fraction of the half field of view
    earth_fraction: float = 0.5
    hard_fraction: float = 0.5
    shadows: bool = True
    shadow_map_size: int = 0  # 0: next power of two of the longer image side
    exposure_s: float = 0.05  # motion blur: exposure centred on each frame time
    blur_subframes: int = 5
    # Deflate level 0..9 of the PNGs (spacepose.data.png: bands of SUB/UP-filtered rows with indexed
    # restart points, ISA-L at 1-3). 0 stores the pixels (no row filter either): fastest to write
    # and read, files of the raw size.
    png_compression: int = 1
    # "default": the generator's own look (above); "randomized": a look drawn per sequence within
    # ``appearance_ranges`` (synthetic.appearance), the same poses as "default" for the same seed;
    # "mixed": the randomised look on odd-numbered sequences, the default on even ones.
    appearance: str = "default"
    appearance_ranges: AppearanceRanges = field(default_factory=AppearanceRanges)
    # The target: None, the built-in Proba-2-like model; or the path of the user's mesh (OBJ, STL,
    # PLY, glTF/GLB; synthetic.mesh_model.load_spacecraft) with its units ("m", "cm", "mm"), up
    # axis ("y" or "z"; None: "y" for glTF/GLB, "z" otherwise), keypoints ("auto:N" or a
    # points.json in the body frame, metres) and whether to move its bounding-box centre to the
    # origin. Only with a mesh do these reach dataset.json.
    model: str | None = None
    units: Units = "m"
    up: UpAxis | None = None
    keypoints: str = DEFAULT_KEYPOINTS
    recentre: bool = False
    # A fleet of this many procedural spacecraft (``synthetic.fleet``; 0: none): sequence i shows
    # member i % fleet, drawn from (seed, member), with its own keypoints written to
    # points/<sequence>.json; points.json then holds the keypoint names and member 0's points. For
    # generic encoders; not with ``model``.
    fleet: int = 0
    # Lengths of the scene against the built-in model's: a mesh's bounding radius over the
    # built-in model's, set by ``resolve_target`` with range_m and distance_thresholds_m multiplied
    # by it (so the target spans the same share of the image); it scales the renderer's clip planes
    # and the fixed parts of the labels' and the flow's occlusion tolerances. 1 for the built-in model.
    scene_scale: float = 1.0

    def validate(self) -> None:
        """Raise ConfigError naming the first bad option."""

        def check(condition: bool, key: str, expected: str) -> None:
            if not condition:
                raise ConfigError(f"generator option {key} = {getattr(self, key)!r}; expected {expected}")

        check(self.sequences >= 1, "sequences", ">= 1")
        check(self.frames >= 1, "frames", ">= 1")
        check(16 <= self.width <= 8192, "width", "16..8192 pixels")
        check(16 <= self.height <= 8192, "height", "16..8192 pixels")
        check(len(self.splits) == 3 and min(self.splits) >= 0 and sum(self.splits) > 0, "splits", "three non-negative shares")
        check(self.background in BACKGROUND_CHOICES, "background", " or ".join(BACKGROUND_CHOICES))
        check(self.lighting in LIGHTING_CHOICES, "lighting", " or ".join(LIGHTING_CHOICES))
        check(all(e in EXTRAS for e in self.extras), "extras", f"a subset of {', '.join(EXTRAS)}")
        check(self.gap >= 1, "gap", ">= 1")
        check(self.workers >= 0, "workers", ">= 0 (0 = one per core)")
        check(self.fps > 0, "fps", "> 0")
        check(1.0 <= self.horizontal_fov_deg <= 150.0, "horizontal_fov_deg", "in 1..150")
        check(self.scene_scale > 0, "scene_scale", "> 0")
        lo, hi = self.range_m
        check(self.scene_scale <= lo < hi, "range_m", f"(min, max) with {self.scene_scale:g} <= min < max")
        t0, t1 = self.distance_thresholds_m
        check(lo < t0 < t1 < hi, "distance_thresholds_m", f"two increasing values inside range_m {self.range_m}")
        check(0 <= self.helix_fraction <= 1, "helix_fraction", "in [0, 1]")
        check(0 <= self.rotation_rate_deg_s[0] <= self.rotation_rate_deg_s[1], "rotation_rate_deg_s", "(min, max), 0 <= min <= max")
        check(0 < self.in_view <= 1, "in_view", "in (0, 1]")
        check(0 <= self.earth_fraction <= 1, "earth_fraction", "in [0, 1]")
        check(0 <= self.hard_fraction <= 1, "hard_fraction", "in [0, 1]")
        check(self.shadow_map_size == 0 or 64 <= self.shadow_map_size <= 8192, "shadow_map_size", "0 (auto) or 64..8192")
        check(self.exposure_s >= 0, "exposure_s", ">= 0")
        check(self.blur_subframes >= 2, "blur_subframes", ">= 2")
        check(0 <= self.png_compression <= 9, "png_compression", "in 0..9")
        check(self.appearance in APPEARANCES, "appearance", " or ".join(APPEARANCES))
        if self.appearance != "default":
            self.appearance_ranges.validate()
        check(self.units in ("m", "cm", "mm"), "units", "m, cm or mm")
        check(self.up in (None, "y", "z"), "up", "y, z or None (the format's default)")
        mesh_set = (self.units, self.up, self.keypoints, self.recentre) != ("m", None, DEFAULT_KEYPOINTS, False)
        check(self.model is not None or not mesh_set, "model", "a mesh file when units, up, keypoints or recentre are set")
        check(not isinstance(self.fleet, bool) and self.fleet >= 0, "fleet", "a number of spacecraft >= 0 (0: no fleet)")
        check(not (self.fleet and self.model is not None), "fleet", "0 with a mesh (model): a fleet draws its own")

    def camera(self) -> Camera:
        """Square pixels, principal point at the image centre, no distortion."""
        fx = 0.5 * self.width / np.tan(0.5 * np.radians(self.horizontal_fov_deg))
        K = np.array([[fx, 0.0, 0.5 * (self.width - 1)], [0.0, fx, 0.5 * (self.height - 1)], [0.0, 0.0, 1.0]])
        return Camera(K=K, dist=np.zeros(5), width=self.width, height=self.height)

    def trajectory_limits(self) -> trajectories.TrajectoryLimits:
        K = self.camera().K
        return trajectories.TrajectoryLimits(
            range_m=tuple(self.range_m),
            thresholds_m=tuple(self.distance_thresholds_m),
            max_a=self.in_view * 0.5 * self.width / K[0, 0],
            max_b=self.in_view * 0.5 * self.height / K[1, 1],
            rotation_rate_deg_s=tuple(self.rotation_rate_deg_s),
            helix_fraction=self.helix_fraction,
        )

    def to_json(self) -> dict:
        """The options that shape the files (not workers / overwrite), JSON-ready."""
        out = dataclasses.asdict(self)
        for key in ("workers", "overwrite", "appearance_ranges"):
            out.pop(key)
        if self.model is None:  # the built-in model's record stays what it was before meshes existed
            for key in ("model", "units", "up", "keypoints", "recentre", "scene_scale"):
                out.pop(key)
        if not self.fleet:
            out.pop("fleet")
        if self.appearance == "default":
            out.pop("appearance")  # a default dataset's record stays what it was before looks existed
        else:
            out["appearance_ranges"] = self.appearance_ranges.to_json()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def sequence_name(index: int) -> str:
    return f"RT{index:03d}"


def frame_filename(sequence: str, index: int) -> str:
    return f"img{index:03d}_{sequence}.png"


def split_counts(total: int, shares: tuple[float, float, float]) -> list[int]:
    """Sequences per split: largest-remainder rounding of the shares, and at least one sequence for
    every split with a positive share whenever ``total`` allows it."""
    weights = np.asarray(shares, dtype=np.float64) / float(sum(shares))
    exact = weights * total
    counts = np.floor(exact).astype(int)
    for k in np.argsort(-(exact - counts), kind="stable")[: total - counts.sum()]:
        counts[k] += 1
    positive = np.flatnonzero(weights > 0)
    if total >= positive.size:
        for k in positive:
            if counts[k] == 0:
                counts[int(np.argmax(counts))] -= 1
                counts[k] = 1
    return counts.tolist()


def assign_splits(total: int, shares: tuple[float, float, float]) -> dict[str, list[str]]:
    """{split: sequence names}: the first sequences train, then val, then test; empty splits dropped."""
    out, start = {}, 0
    for split, count in zip(SPLITS, split_counts(total, shares)):
        if count:
            out[split] = [sequence_name(i) for i in range(start, start + count)]
        start += count
    return out


@dataclass(frozen=True)
class SequenceJob:
    index: int
    name: str


@dataclass
class SequenceResult:
    """What a worker sends back: the sequence's frames (labels) and its dataset.json entry."""

    index: int
    name: str
    frames: list[Frame]
    info: dict = field(default_factory=dict)


def _encode_npz(**arrays: np.ndarray) -> bytes:
    """A .npz archive (what np.load reads), deflated at level 1: np.savez_compressed's level 6 is
    ~2.5x slower on a 1024 x 1024 flow field. Members carry a fixed timestamp (``writestr`` with a
    plain name would stamp the current time), so the same arrays always give the same bytes.
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            archive.writestr(info, member.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
    return buffer.getvalue()


def frame_rng(seed: int, sequence_index: int, frame_index: int) -> np.random.Generator:
    """The random stream of one frame's camera effects (sensor noise)."""
    return np.random.default_rng(np.random.SeedSequence([seed, sequence_index, frame_index, 0xCA3E]))


def sample_sequence_plan(
    index: int, options: GeneratorOptions
) -> tuple[np.random.Generator, trajectories.Trajectory, scene.Scene, str]:
    """The random choices of sequence ``index``: its RNG (to continue drawing from), trajectory,
    scene and distance bin. A pure function of (options.seed, index)."""
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, index]))
    background = options.background
    if background == "mixed":
        background = "earth" if rng.uniform() < options.earth_fraction else "space"
    lighting = options.lighting
    if lighting == "mixed":
        lighting = "hard" if rng.uniform() < options.hard_fraction else "easy"
    bin_name = trajectories.DISTANCE_BINS[int(rng.integers(len(trajectories.DISTANCE_BINS)))]
    duration = max(options.frames - 1, 1) / options.fps
    trajectory = trajectories.sample_trajectory(rng, duration, bin_name, options.trajectory_limits())
    camera = options.camera()
    half_fov = np.arctan(0.5 * min(camera.width, camera.height) / camera.K[0, 0])
    sequence_scene = scene.sample_scene(rng, background, lighting, half_fov, noise=options.noise)
    return rng, trajectory, sequence_scene, bin_name


def sample_sequence_appearance(
    index: int, options: GeneratorOptions, trajectory: trajectories.Trajectory, sequence_scene: scene.Scene,
    model: SpacecraftModel,
) -> tuple[Appearance | None, scene.Scene]:
    """The randomised look of sequence ``index`` and its scene with that look's lighting and
    background, or (None, the scene unchanged) for the default look. Drawn from the appearance's
    own stream, so the trajectory and the default draws are those of the default look."""
    if not randomizes_sequence(options.appearance, index):
        return None, sequence_scene
    rng = appearance_rng(options.seed, index)
    times = np.arange(options.frames) / options.fps
    target = np.median(trajectory.pose_at(times)[1], axis=0)
    look = sample_appearance(rng, model.parts, target, options.appearance_ranges)
    if options.appearance_ranges.surfaces_on():
        surface = sample_surface(surface_rng(options.seed, index), options.appearance_ranges, model.bounding_radius)
        look = dataclasses.replace(look, surface=surface)
    camera = options.camera()
    half_fov = np.arctan(0.5 * min(camera.width, camera.height) / camera.K[0, 0])
    earth = scene.sample_earth(rng, half_fov) if look.background == "earth" else None
    no_stars = look.background in ("black", "lab")
    image = scene.lab_background(rng, options.width, options.height) if look.background == "lab" else None
    changed = dataclasses.replace(
        sequence_scene, background=look.background, sun_intensity=look.sun_intensity, ambient=look.ambient,
        exposure=look.exposure, earth=earth,
        star_dirs=sequence_scene.star_dirs[:0] if no_stars else sequence_scene.star_dirs,
        star_flux=sequence_scene.star_flux[:0] if no_stars else sequence_scene.star_flux,
        noise=False,  # the look's camera adds its own sensor noise (camera_effects)
        sun_colour=look.sun_colour, earthshine=look.earthshine, spot=look.spot, background_image=image,
    )
    return look, changed


def _blur_poses(trajectory: trajectories.Trajectory, time: float, exposure_s: float, subframes: int) -> list[Pose] | None:
    """Sub-frame poses over an exposure of ``exposure_s`` centred on ``time`` (None: no blur)."""
    if exposure_s <= 0:
        return None
    sub_q, sub_t = trajectory.pose_at(time + exposure_s * (np.linspace(0.0, 1.0, subframes) - 0.5))
    return [Pose(a, b) for a, b in zip(sub_q, sub_t)]


def _sequence_info(trajectory: trajectories.Trajectory, bin_name: str, ts: np.ndarray, frames: list[Frame],
                   sequence_scene: scene.Scene, look: Appearance | None) -> dict:
    """A sequence's dataset.json entry: trajectory, ranges, rates, visibility, scene and look."""
    ranges = np.linalg.norm(ts, axis=1)
    info = {
        "trajectory": trajectory.kind,
        "distance_bin": bin_name,
        "range_m": {"min": float(ranges.min()), "median": float(np.median(ranges)), "max": float(ranges.max())},
        "spin_rate_deg_s": float(np.degrees(trajectory.tumble.spin_rate)),
        "precession_rate_deg_s": float(np.degrees(trajectory.tumble.precession_rate)),
        "frames": len(frames),
        "keypoints_visible": float(np.mean([f.visibility.mean() for f in frames])),
        **sequence_scene.info(),
    }
    if look is not None:
        info["appearance"] = look.info()
    return info


class SequenceWriter:
    """Renders and writes whole sequences into ``root``; owns one Renderer (one GL context)."""

    def __init__(self, options: GeneratorOptions, root: Path, model: SpacecraftModel | None = None) -> None:
        """``model``: what ``resolve_target(options)`` gave (None: the built-in model)."""
        self.options = options
        self.root = Path(root)
        self.model = model or proba2_model()
        self.camera = options.camera()
        self.renderer = Renderer(
            self.model,
            self.camera,
            shadows=options.shadows,
            shadow_map_size=options.shadow_map_size,
            antialias=options.antialias,
            textures=scene.make_textures(options.seed),
            near_m=NEAR_M * options.scene_scale,
            far_m=FAR_M * options.scene_scale,
        )

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> SequenceWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _sequence_model(self, job: SequenceJob) -> SpacecraftModel:
        """The spacecraft of one sequence: the dataset's, or a fleet's own (drawn, set in the
        renderer and its keypoints written to points/<sequence>.json)."""
        if not self.options.fleet:
            return self.model
        model = fleet_spacecraft(self.options.seed, job.index % self.options.fleet)
        self.renderer.set_model(model)
        neutral.write_points_json(self.root / "points" / f"{job.name}.json", model.keypoints, model.keypoint_names)
        return model

    def write_sequence(self, job: SequenceJob, progress: Callable[[int], None] | None = None) -> SequenceResult:
        """Render, label and write every frame (and extras) of one sequence."""
        opts = self.options
        rng, trajectory, sequence_scene, bin_name = sample_sequence_plan(job.index, opts)
        noise_base = int(rng.integers(0, 2**30))
        model = self._sequence_model(job)
        look, sequence_scene = sample_sequence_appearance(job.index, opts, trajectory, sequence_scene, model)
        times = np.arange(opts.frames) / opts.fps
        qs, ts = trajectory.pose_at(times)
        self.renderer.set_scene(sequence_scene)
        if look is None:
            self.renderer.set_materials(None)
        else:
            self.renderer.set_materials(look.materials, look.pattern_strength, look.surface)
        exposure_s = opts.exposure_s if opts.motion_blur else 0.0
        if look is not None:
            exposure_s = look.blur_exposure_s
        K = self.camera.K
        flow_extras = "flow" in opts.extras and opts.frames > 1
        buffered: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # frame -> (depth, part id), for flow
        frames: list[Frame] = []
        next_flow = 0
        for k in range(opts.frames):
            blur = _blur_poses(trajectory, times[k], exposure_s, opts.blur_subframes)
            out = self.renderer.render(qs[k], ts[k], noise_seed=noise_base + k, blur_poses=blur)
            uv, visibility, box = labels.frame_labels(qs[k], ts[k], model.keypoints, K, out.depth, out.part_id,
                                                      opts.scene_scale)
            frame = Frame(
                image_path=self.root / "images" / job.name / frame_filename(job.name, k),
                sequence=job.name,
                index=k,
                timestamp=float(times[k]),
                q=qs[k],
                t=ts[k],
                keypoints_2d=uv,
                visibility=visibility,
                bbox=box,
            )
            rgb = cv2.cvtColor(out.rgba, cv2.COLOR_RGBA2RGB)
            if look is not None:
                rgb = apply_camera(rgb, look.camera, frame_rng(opts.seed, job.index, k))
            atomic_write_bytes(frame.image_path, encode_png(rgb, opts.png_compression, rgb=True), durable=False)
            self._write_extras(frame, out.depth, out.part_id)
            frames.append(frame)
            if flow_extras:
                buffered[k] = (out.depth, out.part_id)
                # Frame j's flow needs frames up to min(j + g, n - 1).
                last = k == opts.frames - 1
                while next_flow <= k and (next_flow + opts.gap <= k or last):
                    self._write_flow(frames, next_flow, buffered, qs, ts)
                    next_flow += 1
                for old in [i for i in buffered if i < next_flow - opts.gap]:
                    del buffered[old]
            if progress is not None:
                progress(1)
        return SequenceResult(job.index, job.name, frames, _sequence_info(trajectory, bin_name, ts, frames,
                                                                          sequence_scene, look))

    def _write_extras(self, frame: Frame, depth: np.ndarray, part_id: np.ndarray) -> None:
        extras_root = self.root / "extras"
        if "depth" in self.options.extras:
            atomic_write_bytes(extras_path(extras_root, frame, "depth"), _encode_npz(depth=depth), durable=False)
        if "mask" in self.options.extras:
            atomic_write_bytes(extras_path(extras_root, frame, "mask"), encode_png(part_id, self.options.png_compression), durable=False)

    def _write_flow(self, frames: list[Frame], j: int, buffered: dict, qs: np.ndarray, ts: np.ndarray) -> None:
        n, g = self.options.frames, self.options.gap
        depth, part = buffered[j]
        for neighbour, direction in ((max(j - g, 0), "prev"), (min(j + g, n - 1), "next")):
            distance = abs(neighbour - j)
            if distance == 0:
                continue
            depth_n, part_n = buffered[neighbour]
            flow, valid = gtflow.rigid_flow(
                depth, part, (qs[j], ts[j]), (qs[neighbour], ts[neighbour]), self.camera.K, depth_n, part_n,
                self.options.scene_scale,
            )
            path = extras_path(self.root / "extras", frames[j], "flow", distance, direction)
            atomic_write_bytes(path, _encode_npz(flow=flow, valid=valid), durable=False)


# ------------------------------------------------------------------------------------------ workers


def _worker_main(tasks, results, options: GeneratorOptions, root: str, threads: int, model: SpacecraftModel) -> None:
    """A worker process: one GL context, sequences from ``tasks`` until None, or until the parent
    is gone (a killed ``spacepose generate`` runs no clean-up, and its queue still holds every job:
    without this check its workers would render the whole dataset on their own)."""
    configure_llvmpipe_threads(threads)
    parent = multiprocessing.parent_process()
    try:
        with SequenceWriter(options, Path(root), model) as writer:
            while parent is None or parent.is_alive():
                job = tasks.get()
                if job is None:
                    break
                results.put(("done", writer.write_sequence(job, progress=lambda n: results.put(("frames", n)))))
    except BaseException as exc:  # report everything, the parent decides
        results.put(("error", type(exc).__name__, str(exc), traceback.format_exc()))
    if parent is not None and not parent.is_alive():
        # Nobody reads the results any more: exit without waiting to flush them into a full pipe.
        results.cancel_join_thread()


def _raise_worker_error(name: str, message: str, trace: str) -> None:
    if name == "RenderingUnavailable":
        raise RenderingUnavailable(message)
    if name == "DataError":
        raise DataError(message)
    raise RuntimeError(f"a generator worker failed with {name}: {message}\n{trace}")


def _run_in_workers(jobs: list[SequenceJob], options: GeneratorOptions, root: Path, workers: int, bar,
                    model: SpacecraftModel) -> list[SequenceResult]:
    mp = multiprocessing.get_context("spawn")  # a fresh interpreter: GL state must not be forked
    tasks, results = mp.Queue(), mp.Queue()
    for job in jobs:
        tasks.put(job)
    for _ in range(workers):
        tasks.put(None)
    threads = max(1, usable_cores() // workers)
    # The model travels pickled (arrays and plain data), so a mesh is read once, by this process.
    procs = [mp.Process(target=_worker_main, args=(tasks, results, options, str(root), threads, model), daemon=True)
             for _ in range(workers)]
    for p in procs:
        p.start()
    done: list[SequenceResult] = []
    try:
        while len(done) < len(jobs):
            try:
                message = results.get(timeout=1.0)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise RuntimeError(
                        f"a generator worker died (exit code {dead[0].exitcode}); if its traceback shows your "
                        "script running again, guard the script's code with `if __name__ == \"__main__\":`"
                    ) from None
                continue
            if message[0] == "frames":
                bar.update(message[1])
            elif message[0] == "done":
                done.append(message[1])
            else:
                _raise_worker_error(*message[1:])
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join()
    return sorted(done, key=lambda r: r.index)


def _run_in_process(jobs: list[SequenceJob], options: GeneratorOptions, root: Path, bar,
                    model: SpacecraftModel) -> list[SequenceResult]:
    # Mesa's llvmpipe and triton (imported by torch._dynamo, e.g. through torchvision.ops) each bring
    # an LLVM; triton loaded after llvmpipe in one process segfaults, loaded first it does not.
    import torch._dynamo  # noqa: F401

    configure_llvmpipe_threads(usable_cores())
    with SequenceWriter(options, root, model) as writer:
        return [writer.write_sequence(job, progress=bar.update) for job in jobs]


# ------------------------------------------------------------------------------------------ folder


def prepare_output(out: Path, overwrite: bool) -> None:
    """Create ``out``; refuse a non-empty folder unless ``overwrite``, which first removes
    dataset.json (so the folder stops looking complete) and then what this generator writes."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise DataError(f"{out}: folder is not empty; choose another --out or pass --overwrite to replace it")
        (out / "dataset.json").unlink(missing_ok=True)
        for name in GENERATED_ENTRIES:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def resolve_target(options: GeneratorOptions) -> tuple[SpacecraftModel, GeneratorOptions]:
    """The model to render and the options to render it with.

    The built-in model: the options unchanged. A mesh (``options.model``): ``load_spacecraft``, and
    the options with ``scene_scale`` = its bounding radius over the built-in model's and range_m and
    distance_thresholds_m multiplied by scene_scale / options.scene_scale (so resolved options come
    back unchanged). Raises DataError / ConfigError for the mesh, its keypoints or the result.
    """
    if options.fleet:
        return fleet_spacecraft(options.seed, 0), options
    if options.model is None:
        return proba2_model(), options
    from spacepose.synthetic.mesh_model import load_spacecraft, reference_radius

    model = load_spacecraft(options.model, options.units, options.up, options.keypoints, options.recentre)
    ratio = model.bounding_radius / reference_radius()
    factor = ratio / options.scene_scale
    resolved = dataclasses.replace(
        options, scene_scale=ratio, range_m=tuple(float(v * factor) for v in options.range_m),
        distance_thresholds_m=tuple(float(v * factor) for v in options.distance_thresholds_m))
    resolved.validate()
    return model, resolved


# A keypoint seen in fewer of the frames than this is worth a warning: the network rarely sees it.
RARELY_VISIBLE = 0.1


def mesh_info(model: SpacecraftModel, options: GeneratorOptions, results: list[SequenceResult]) -> dict:
    """dataset.json's record of a mesh target: how it was loaded (``MeshSpacecraft.record``), the
    scene scale, each keypoint's share of frames where it is visible, and the warnings."""
    visible = np.concatenate([[f.visibility for f in r.frames] for r in results]).mean(axis=0)
    shares = {name: round(float(v), 4) for name, v in zip(model.keypoint_names, visible)}
    rare = [f"keypoint {name!r} is visible in {share:.0%} of the frames (under {RARELY_VISIBLE:.0%}): the network "
            "will rarely see it; pick another point (--keypoints points.json)" for name, share in shares.items()
            if share < RARELY_VISIBLE]
    record = getattr(model, "record", {})
    return {**record, "scene_scale": round(options.scene_scale, 6), "keypoint_visible_share": shares,
            "warnings": list(record.get("warnings", [])) + rare}


def _dataset_info(options: GeneratorOptions, model: SpacecraftModel, splits: dict, results: list[SequenceResult]) -> dict:
    split_of = {name: split for split, names in splits.items() for name in names}
    lo, hi = options.range_m
    t0, t1 = options.distance_thresholds_m
    info = {
        "source": "synthetic",
        "image_size": [options.width, options.height],
        "fps": float(options.fps),
        "num_keypoints": int(len(model.keypoints)),
        "generator": {
            "name": "spacepose.synthetic",
            "version": __version__,
            "model": "fleet" if options.fleet else model.name,
            "parts": {str(pid): part.name for pid, part in model.parts.items()},
            "options": options.to_json(),
            "distance_bins_m": {"close": [lo, t0], "mid": [t0, t1], "far": [t1, hi]},
            "notes": {
                "camera": "pinhole renders: camera.json has distCoeffs = 0",
                "earth": "the background (Earth, stars) is fixed within a sequence",
                "bbox": "extent of the rendered mask in pixel edges; projected keypoints when not in view",
                "visibility": "inside the image and not self-occluded (rendered depth test)",
                "flow": "extras flow t -> t +- gap from depth and poses; clamped at sequence ends, named by the actual distance",
            },
        },
        "extras": {"kinds": list(options.extras), "gap": options.gap},
        "sequences": {r.name: {"split": split_of[r.name], **r.info} for r in results},
    }
    if options.model is not None:
        info["generator"]["mesh"] = mesh_info(model, options, results)
    if options.fleet:
        info["generator"]["notes"]["keypoints"] = (f"a fleet of {options.fleet} spacecraft: sequence i shows number "
                                                   f"i % {options.fleet}, its keypoints in points/<sequence>.json; "
                                                   "points.json holds number 0's")
    return info


def generate_dataset(out: Path, options: GeneratorOptions | None = None, progress: bool = True) -> Path:
    """Write a synthetic dataset into ``out`` (see the module docstring) and return ``out``.

    Raises ConfigError for bad options, DataError for an unusable ``out`` or mesh (nothing is written
    then) and RenderingUnavailable when no headless OpenGL is available. With more than one worker
    the workers are spawned processes, so a calling script needs the usual
    ``if __name__ == "__main__":`` guard.
    """
    from spacepose.progress import progress_bar

    options = options or GeneratorOptions()
    options.validate()
    model, options = resolve_target(options)  # before touching ``out``: a bad mesh writes nothing
    out = Path(out)
    prepare_output(out, options.overwrite)
    neutral.write_camera_json(out / "camera.json", options.camera())
    neutral.write_points_json(out / "points.json", model.keypoints, model.keypoint_names)
    splits = assign_splits(options.sequences, tuple(options.splits))
    jobs = [SequenceJob(i, sequence_name(i)) for i in range(options.sequences)]
    workers = max(1, min(options.workers or usable_cores(), len(jobs)))
    with progress_bar(total=len(jobs) * options.frames, unit="frame", desc="generate", enabled=progress) as bar:
        if options.workers == 1:  # asked for: this process renders (tests, debugging)
            results = _run_in_process(jobs, options, out, bar, model)
        else:
            results = _run_in_workers(jobs, options, out, workers, bar, model)
    by_name = {r.name: r for r in results}
    for split, names in splits.items():
        frames = [f for name in names for f in by_name[name].frames]
        neutral.write_table_csv(out / f"{split}.csv", frames, len(model.keypoints))
    neutral.write_split_lists(out, splits)
    if options.preview:
        from spacepose.synthetic.preview import write_contact_sheet

        write_contact_sheet(out / "preview.png", results)
    neutral.write_dataset_json(out / "dataset.json", _dataset_info(options, model, splits, results))
    return out
