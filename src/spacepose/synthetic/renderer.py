"""Headless OpenGL renderer of the spacecraft (moderngl, EGL): images and exact ground truth.

One ``Renderer`` owns one GL context (Mesa llvmpipe on a CPU machine, the NVIDIA driver on a GPU
one), so each worker process makes its own. Passes:

0. Per sequence (``set_scene``): the background layer, the Earth ray-cast per pixel plus the stars,
   in linear radiance, kept in a texture (llvmpipe shades a textured Earth at ~100 ns a pixel, far
   too slow to redo per frame), with a finished display copy.
1. Per frame, shadow pass: the spacecraft's depth seen from the Sun (orthographic, fitted to the
   model's bounding sphere) into a depth texture; lookups use 2 x 2 hardware PCF and a normal
   offset against acne.
2. Ground-truth pass, never anti-aliased, one draw into three render targets: display RGB over the
   background, camera depth z as float32 metres (0 on background) and the part id (0 on
   background). Without anti-aliasing or motion blur its RGB is the image.
3. Optional image pass (``antialias`` and/or blur poses): the spacecraft alone is drawn several
   times in linear radiance with alpha = coverage, at sub-pixel jitters (4-sample rotated grid,
   i.e. supersampling) and/or at sub-frame poses over the exposure (motion blur), averaged,
   composited over the linear background and finished once (exposure, gamma). Only the screen
   rectangle that the model can cover is touched, which keeps this cheap on a CPU.
4. Optional sensor noise over the whole finished image (``Scene.noise``).

Pixel centres: OpenCV puts pixel (column i, row j) at (u, v) = (i, j); GL samples window
coordinates (i + 0.5, j + 0.5). ``projection_matrix`` maps camera points so that window
(x, y) = (u + 0.5, v + 0.5), with window rows in image order, so nothing is flipped at read-back.

Lens distortion is not rendered: images are pinhole renders with K, and the generator writes
distCoeffs = 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from spacepose import geometry
from spacepose.data.records import Camera
from spacepose.synthetic import gl_passes
from spacepose.synthetic.appearance import SpotLight, Surface
from spacepose.synthetic.gl_passes import MAX_PARTS
from spacepose.synthetic.gl_resources import (
    FAR_M,
    NEAR_M,
    GlResources,
    mat_bytes,
    projection_matrix,
    set_uniform,
    write_uniform,
)
from spacepose.synthetic.scene import Scene, SceneTextures, make_textures
from spacepose.synthetic.spacecraft import Material, SpacecraftModel

# Rotated-grid supersampling offsets (pixels) used for anti-aliasing.
JITTER_RGSS = ((0.125, 0.375), (0.375, -0.125), (-0.125, -0.375), (-0.375, 0.125))

INSTALL_HINT = (
    "the synthetic generator renders with OpenGL 3.3 through headless EGL. Install an EGL/OpenGL "
    "driver: on Debian/Ubuntu `apt-get install libegl1 libgl1-mesa-dri` (Mesa llvmpipe, CPU), or the "
    "NVIDIA driver with its EGL library (libnvidia-egl) on a GPU machine"
)


class RenderingUnavailable(RuntimeError):
    """No usable headless OpenGL (EGL) context; the message says what to install."""


def configure_llvmpipe_threads(threads: int) -> None:
    """Set Mesa llvmpipe's rasteriser threads for contexts created later in this process.

    ``threads`` <= 1 renders in the calling thread (best when several worker processes already
    share the cores). A value the user already put in LP_NUM_THREADS wins.
    """
    os.environ.setdefault("LP_NUM_THREADS", str(threads if threads > 1 else 0))


def create_context():
    """A standalone headless moderngl context (OpenGL >= 3.3) through EGL, or RenderingUnavailable."""
    try:
        import moderngl
    except ImportError as exc:
        raise RenderingUnavailable(f"moderngl is not installed ({exc}); `pip install moderngl`") from None
    try:
        ctx = moderngl.create_standalone_context(backend="egl")
    except Exception as exc:  # glcontext raises plain Exceptions for a missing libEGL or driver
        raise RenderingUnavailable(f"cannot create a headless EGL context ({exc}); {INSTALL_HINT}") from None
    if ctx.version_code < 330:
        version = ctx.info.get("GL_VERSION", ctx.version_code)
        ctx.release()
        raise RenderingUnavailable(f"OpenGL {version} is too old (3.3 needed); {INSTALL_HINT}")
    return ctx


def light_matrices(sun_dir: np.ndarray, centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic Sun view of the sphere (centre, radius), camera frame.

    Returns (ndc, tex): (4, 4) matrices to the shadow map's NDC and to its [0, 1]^3 texture/depth
    coordinates; depth grows away from the Sun.
    """
    e3 = np.asarray(sun_dir, dtype=np.float64)
    e3 = e3 / np.linalg.norm(e3)
    helper = np.array([1.0, 0.0, 0.0]) if abs(e3[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, e3)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e3, e1)
    rows = np.stack([e1, e2, -e3]) / radius
    ndc = np.eye(4)
    ndc[:3, :3] = rows
    ndc[:3, 3] = -rows @ centre
    to_tex = np.array([[0.5, 0, 0, 0.5], [0, 0.5, 0, 0.5], [0, 0, 0.5, 0.5], [0, 0, 0, 1.0]])
    return ndc, to_tex @ ndc


def auto_shadow_map_size(width: int, height: int) -> int:
    """The next power of two of the image's longer side, within [512, 4096]."""
    side = max(width, height)
    return int(min(4096, max(512, 1 << int(np.ceil(np.log2(side))))))


@dataclass
class RenderOutput:
    """rgba (H, W, 4) uint8 display colour (alpha unused); depth (H, W) float32 camera z in metres,
    0 on background; part_id (H, W) uint8, 0 on background. Row 0 is the top of the image."""

    rgba: np.ndarray
    depth: np.ndarray
    part_id: np.ndarray

    @property
    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 view of the colour."""
        return self.rgba[..., :3]


@dataclass(frozen=True)
class Pose:
    """A pose to render: q (4,) xyzw, t (3,) metres (p_cam = R(q) p_body + t)."""

    q: np.ndarray
    t: np.ndarray


def _viewport(rect: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) -> GL's (x, y, width, height)."""
    return rect[0], rect[1], rect[2] - rect[0], rect[3] - rect[1]


def _union(a: tuple[int, int, int, int] | None, b: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    if a is None:
        return b
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


class Renderer:
    """Renders one spacecraft model with one camera.

    model: the spacecraft; camera: pinhole intrinsics and image size (distortion must be zero);
    shadows: cast shadows from the Sun; shadow_map_size: texels (0 = auto); antialias:
    supersample the image (ground truth never is); textures: procedural textures (made from seed 0
    if None); near_m, far_m: the clip planes (camera z, metres; a target much smaller or larger than
    the built-in model, seen from proportionally nearer or farther, needs them scaled alike). Use
    ``set_scene`` once per sequence, then ``render`` per frame; ``close`` releases the context.
    """

    def __init__(
        self,
        model: SpacecraftModel,
        camera: Camera,
        *,
        shadows: bool = True,
        shadow_map_size: int = 0,
        antialias: bool = False,
        textures: SceneTextures | None = None,
        context=None,
        near_m: float = NEAR_M,
        far_m: float = FAR_M,
    ) -> None:
        if camera.dist is not None and np.any(np.asarray(camera.dist) != 0):
            raise ValueError("the renderer draws pinhole images; pass a camera with zero distortion")
        if max(model.parts) >= MAX_PARTS:
            raise ValueError(f"part ids must be below {MAX_PARTS}")
        if not 0 < near_m < far_m:
            raise ValueError(f"clip planes near_m = {near_m}, far_m = {far_m}; expected 0 < near_m < far_m")
        self._near, self._far = float(near_m), float(far_m)
        self.ctx = context if context is not None else create_context()
        self._owns_context = context is None
        self.camera = camera
        self.width, self.height = int(camera.width), int(camera.height)
        self.K = np.asarray(camera.K, dtype=np.float64)
        self.shadows = shadows
        self.antialias = antialias
        self.shadow_map_size = shadow_map_size or auto_shadow_map_size(self.width, self.height)
        self._take_model(model)
        self._scene: Scene | None = None
        self._spot: SpotLight | None = None
        self._noise = False
        self._dirty: tuple[int, int, int, int] | None = None
        try:
            self.gl = GlResources(self.ctx, model, self.K, self.width, self.height, self._near, self._far,
                                  self.shadow_map_size, textures if textures is not None else make_textures(0))
            self.set_materials(None)
            self.set_scene(None)
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- per sequence

    def set_model(self, model: SpacecraftModel) -> None:
        """Draw ``model`` in the frames that follow (a fleet's spacecraft change per sequence),
        with its own materials; the camera, clip planes and scene stay."""
        if max(model.parts) >= MAX_PARTS:
            raise ValueError(f"part ids must be below {MAX_PARTS}")
        self._take_model(model)
        self.gl.replace_model(model)
        self.set_materials(None)

    def _take_model(self, model: SpacecraftModel) -> None:
        """The model and what the passes need of its extent: the shadow sphere and the box corners."""
        self.model = model
        self._radius = model.bounding_radius * 1.02
        lo, hi = model.mesh.positions.min(axis=0), model.mesh.positions.max(axis=0)
        self._corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def set_materials(self, materials: dict[int, Material] | None, pattern_strength: float = 1.0,
                      surface: Surface | None = None) -> None:
        """Materials by part id for the frames that follow (None: the model's own; a part missing
        from ``materials`` keeps its own); ``pattern_strength`` scales the MLI crinkles (1 = as made);
        ``surface``: flat shading and texture (None: neither)."""
        gl_passes.write_materials(self.gl, self.model, materials, pattern_strength, surface or Surface())

    def set_scene(self, scene: Scene | None) -> None:
        """Lighting, background and stars for the frames that follow (None: a neutral test scene:
        Sun behind the camera, black space, no stars, no noise). Renders the background layer."""
        self._scene = scene
        sun = np.array([0.0, 0.0, -1.0]) if scene is None else np.asarray(scene.sun_dir, dtype=np.float64)
        self._sun = sun / np.linalg.norm(sun)
        self._noise = bool(scene is not None and scene.noise)
        self._spot = None if scene is None else scene.spot
        gl_passes.write_lighting(self.gl, scene, self._sun, self.shadows)
        gl_passes.render_background(self.gl, scene, self.width, self.height)

    # ----------------------------------------------------------------- per frame

    def _set_pose(self, pose: Pose) -> None:
        R = geometry.quat_to_matrix(pose.q)
        t = np.asarray(pose.t, dtype=np.float64)
        rot = mat_bytes(R)
        for prog in (self.gl.model_prog, self.gl.shadow_prog):
            write_uniform(prog, "u_R", rot)
            set_uniform(prog, "u_t", tuple(t))
        light = self._sun
        if self._spot is not None:  # shadows cast away from the lamp, a parallel projection per frame
            light = np.asarray(self._spot.position, dtype=np.float64) - t
            light = light / np.linalg.norm(light)
        ndc, tex = light_matrices(light, t, self._radius)
        texel = 2.0 * self._radius / self.shadow_map_size
        tex[2, 3] -= 1.0 * texel / (2.0 * self._radius)  # one texel of constant depth bias
        write_uniform(self.gl.shadow_prog, "u_light_ndc", mat_bytes(ndc))
        write_uniform(self.gl.model_prog, "u_shadow_matrix", mat_bytes(tex))
        set_uniform(self.gl.model_prog, "u_normal_offset", 1.5 * texel)
        if self.shadows:
            gl_passes.shadow_pass(self.gl)

    def _screen_rect(self, pose: Pose, margin: int = 2) -> tuple[int, int, int, int]:
        """Window pixels (x0, y0, x1, y1), end exclusive, that the model can cover at ``pose``."""
        cam = geometry.transform_points(pose.q, pose.t, self._corners)
        if np.any(cam[:, 2] <= self._near):
            return 0, 0, self.width, self.height
        uv = geometry.project_camera_points(cam, self.K)
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - margin
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + margin + 1
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.width), min(y1, self.height)
        return (x0, y0, max(x1, x0), max(y1, y0))

    def _ground_truth_pass(self, pose: Pose, rect: tuple[int, int, int, int], with_background: bool) -> None:
        """Depth, part ids and (when ``with_background``) the plain image into the MRT target."""
        # Outside the union of this frame's and the last frame's rectangles the targets still hold
        # their cleared values, so only that union needs clearing (a full clear costs ~2.5 ms/Mpx).
        self.gl.gt_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=_viewport(_union(self._dirty, rect)))
        self._dirty = rect
        if with_background:
            self.ctx.copy_framebuffer(self.gl.gt_rgb_fbo, self.gl.bg_display_fbo)
        gl_passes.draw_model(self.gl, self.gl.gt_fbo, linear=False)

    def _supersampled_image(self, samples: list[tuple[Pose, tuple[float, float]]]) -> None:
        """Average of linear spacecraft layers at (pose, jitter) samples, over the background,
        into the final target."""
        gl = self.gl
        gl.layer_targets()
        rect = None
        for pose, _ in samples:
            rect = _union(rect, self._screen_rect(pose, margin=3))
        viewport = _viewport(rect)
        gl.accum_fbo.clear(0.0, 0.0, 0.0, 0.0, viewport=viewport)
        previous = None
        for pose, jitter in samples:
            if pose is not previous:
                self._set_pose(pose)
                previous = pose
            jittered = projection_matrix(self.K, self.width, self.height, self._near, self._far, jitter=jitter)
            write_uniform(gl.model_prog, "u_proj", mat_bytes(jittered))
            gl.layer_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=viewport)
            gl_passes.draw_model(gl, gl.layer_fbo, linear=True)
            gl_passes.accumulate_layer(gl, viewport, 1.0 / len(samples))
        write_uniform(gl.model_prog, "u_proj", mat_bytes(gl.proj))
        # The display background is already finished; only the rectangle needs compositing.
        self.ctx.copy_framebuffer(gl.final_fbo, gl.bg_display_fbo)
        gl_passes.composite(gl, gl.final_fbo, rect, scissor=viewport)

    def render(self, q: np.ndarray, t: np.ndarray, *, noise_seed: int = 0,
               blur_poses: list[Pose] | None = None) -> RenderOutput:
        """Render one frame at pose (q (4,) xyzw, t (3,) m).

        noise_seed: selects the sensor-noise pattern (when the scene has noise); blur_poses:
        sub-frame poses over the exposure, whose average is the image (ground truth stays at
        (q, t)). With ``antialias`` every sub-frame (or the single pose) is supersampled.
        """
        centre = Pose(np.asarray(q, dtype=np.float64), np.asarray(t, dtype=np.float64))
        self._set_pose(centre)
        plain = not blur_poses and not self.antialias
        self._ground_truth_pass(centre, self._screen_rect(centre), with_background=plain)
        depth = np.empty((self.height, self.width), dtype=np.float32)
        part = np.empty((self.height, self.width), dtype=np.uint8)
        self.gl.gt_fbo.read_into(depth, components=1, attachment=1, dtype="f4")
        self.gl.gt_fbo.read_into(part, components=1, attachment=2, dtype="f1")
        if plain:
            image_fbo, image_tex = self.gl.gt_fbo, self.gl.rgb_tex
        else:
            poses = list(blur_poses) if blur_poses else [centre]
            jitters = JITTER_RGSS if self.antialias else ((0.0, 0.0),)
            count = max(len(poses), len(jitters))
            samples = [(poses[k * len(poses) // count], jitters[k % len(jitters)]) for k in range(count)]
            self._supersampled_image(samples)
            image_fbo, image_tex = self.gl.final_fbo, self.gl.final_tex
        if self._noise:
            image_fbo = gl_passes.add_noise(self.gl, image_tex, int(noise_seed) & 0x7FFFFFFF)
        return RenderOutput(rgba=gl_passes.read_rgba(image_fbo, self.width, self.height), depth=depth, part_id=part)

    def close(self) -> None:
        """Release the GL context (if this renderer made it)."""
        if self._owns_context and self.ctx is not None:
            self.ctx.release()
        self.ctx = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
