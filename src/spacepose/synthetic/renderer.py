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
from spacepose.synthetic import shaders
from spacepose.synthetic.appearance import SpotLight
from spacepose.synthetic.scene import Scene, SceneTextures, make_textures
from spacepose.synthetic.spacecraft import Material, SpacecraftModel

NEAR_M = 0.25
FAR_M = 100.0
MAX_PARTS = 16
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


def projection_matrix(
    K: np.ndarray,
    width: int,
    height: int,
    near: float = NEAR_M,
    far: float = FAR_M,
    jitter: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """(4, 4) float64 camera-frame -> clip matrix for OpenCV intrinsics K (skew allowed).

    A camera point p with pixel (u, v) = project(K, p) lands at window (u + 0.5 + jx, v + 0.5 + jy)
    for jitter (jx, jy) pixels; window y grows with v (image rows top-down in memory).
    Depth: z = near -> NDC -1, z = far -> +1.
    """
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    jx, jy = jitter
    P = np.zeros((4, 4))
    P[0] = [2.0 * fx / width, 2.0 * s / width, 2.0 * (cx + 0.5 + jx) / width - 1.0, 0.0]
    P[1] = [0.0, 2.0 * fy / height, 2.0 * (cy + 0.5 + jy) / height - 1.0, 0.0]
    P[2] = [0.0, 0.0, (far + near) / (far - near), -2.0 * far * near / (far - near)]
    P[3] = [0.0, 0.0, 1.0, 0.0]
    return P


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


def _mat_bytes(m: np.ndarray) -> bytes:
    """A row-major NumPy matrix as GLSL's column-major float32 bytes."""
    return np.ascontiguousarray(np.asarray(m, dtype=np.float64).T, dtype=np.float32).tobytes()


def _set(program, name: str, value) -> None:
    """Set a uniform; GL compilers drop uniforms a shader variant does not use, so skip those."""
    if name in program:
        program[name].value = value


def _write(program, name: str, data: bytes) -> None:
    """Write raw bytes to a uniform (matrices, arrays), skipping uniforms the compiler dropped."""
    if name in program:
        program[name].write(data)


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
        import moderngl  # importable: create_context checked it

        self._mgl = moderngl
        self.model = model
        self.camera = camera
        self.width, self.height = int(camera.width), int(camera.height)
        self.K = np.asarray(camera.K, dtype=np.float64)
        self.shadows = shadows
        self.antialias = antialias
        self.shadow_map_size = shadow_map_size or auto_shadow_map_size(self.width, self.height)
        self._radius = model.bounding_radius * 1.02
        lo, hi = model.mesh.positions.min(axis=0), model.mesh.positions.max(axis=0)
        self._corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        self._scene: Scene | None = None
        self._spot: SpotLight | None = None
        self._noise = False
        self._noise_seed = 0
        self._dirty: tuple[int, int, int, int] | None = None
        try:
            self._build_programs()
            self._upload_model()
            self._upload_textures(textures if textures is not None else make_textures(0))
            self._build_targets()
            self.set_scene(None)
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- setup

    def _program(self, vertex: str, fragment: str):
        return self.ctx.program(vertex_shader=vertex, fragment_shader=fragment)

    def _build_programs(self) -> None:
        ctx = self.ctx
        self._model_prog = self._program(shaders.MODEL_VERTEX, shaders.MODEL_FRAGMENT)
        self._shadow_prog = self._program(shaders.SHADOW_VERTEX, shaders.SHADOW_FRAGMENT)
        self._background_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.BACKGROUND_FRAGMENT)
        self._star_prog = self._program(shaders.STAR_VERTEX, shaders.STAR_FRAGMENT)
        self._accumulate_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.ACCUMULATE_FRAGMENT)
        self._composite_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.COMPOSITE_FRAGMENT)
        self._background_vao = ctx.vertex_array(self._background_prog, [])
        self._accumulate_vao = ctx.vertex_array(self._accumulate_prog, [])
        self._composite_vao = ctx.vertex_array(self._composite_prog, [])
        self._noise_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.NOISE_FRAGMENT)
        self._noise_vao = ctx.vertex_array(self._noise_prog, [])
        _set(self._noise_prog, "u_source", 6)
        self._proj = projection_matrix(self.K, self.width, self.height, self._near, self._far)
        _write(self._model_prog, "u_proj", _mat_bytes(self._proj))
        # Stars are points 50 m away, whatever the target's clip planes: their own default planes.
        _write(self._star_prog, "u_proj", _mat_bytes(projection_matrix(self.K, self.width, self.height)))
        _write(self._background_prog, "u_K_inv", _mat_bytes(np.linalg.inv(self.K)))
        _set(self._background_prog, "u_atmosphere", 60.0 / 6371.0)
        self.set_materials(None)
        # Texture units: 0 shadow map, 1 detail noise, 2 Earth base, 3 source layer, 4 background,
        # 5 MLI crinkles, 6 image to add noise to.
        _set(self._model_prog, "u_shadow_map", 0)
        _set(self._model_prog, "u_crinkle", 5)
        _set(self._background_prog, "u_detail", 1)
        _set(self._background_prog, "u_base", 2)
        _set(self._accumulate_prog, "u_source", 3)
        _set(self._composite_prog, "u_layer", 3)
        _set(self._composite_prog, "u_background", 4)
        _set(self._background_prog, "u_linear", 1)
        _set(self._star_prog, "u_linear", 1)
        _set(self._composite_prog, "u_linear", 0)

    def _upload_model(self) -> None:
        mesh = self.model.mesh
        data = np.concatenate([mesh.positions, mesh.normals, mesh.part_ids[:, None].astype(np.float32)], axis=1)
        self._model_vbo = self.ctx.buffer(data.astype(np.float32).tobytes())
        self._model_vao = self.ctx.vertex_array(
            self._model_prog, [(self._model_vbo, "3f 3f 1f", "in_position", "in_normal", "in_part")]
        )
        self._shadow_vao = self.ctx.vertex_array(self._shadow_prog, [(self._model_vbo, "3f 16x", "in_position")])

    def _upload_textures(self, textures: SceneTextures) -> None:
        mgl = self._mgl
        base = textures.base
        self._base_tex = self.ctx.texture((base.shape[1], base.shape[0]), 4, np.ascontiguousarray(base).tobytes())
        self._base_tex.build_mipmaps()
        self._base_tex.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)
        self._base_tex.repeat_x, self._base_tex.repeat_y = True, False
        detail = textures.detail
        self._detail_tex = self.ctx.texture3d(detail.shape[:3], 4, np.ascontiguousarray(detail).tobytes())
        self._detail_tex.build_mipmaps()
        self._detail_tex.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)
        crinkle = textures.crinkle
        self._crinkle_tex = self.ctx.texture(crinkle.shape[1::-1], 4, np.ascontiguousarray(crinkle).tobytes())
        self._crinkle_tex.build_mipmaps()
        self._crinkle_tex.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)

    def _build_targets(self) -> None:
        ctx, size = self.ctx, (self.width, self.height)
        mgl = self._mgl
        self._shadow_tex = ctx.depth_texture((self.shadow_map_size,) * 2)
        self._shadow_tex.compare_func = "<="
        self._shadow_tex.filter = (mgl.LINEAR, mgl.LINEAR)
        self._shadow_tex.repeat_x = self._shadow_tex.repeat_y = False
        self._shadow_fbo = ctx.framebuffer(depth_attachment=self._shadow_tex)
        self._rgb_tex = ctx.texture(size, 4, dtype="f1")
        self._depth_rb = ctx.depth_renderbuffer(size)
        self._gt_fbo = ctx.framebuffer(
            color_attachments=[self._rgb_tex, ctx.texture(size, 1, dtype="f4"), ctx.texture(size, 1, dtype="f1")],
            depth_attachment=self._depth_rb,
        )
        self._gt_rgb_fbo = ctx.framebuffer(color_attachments=[self._rgb_tex], depth_attachment=self._depth_rb)
        self._gt_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self._bg_linear_tex = ctx.texture(size, 4, dtype="f2")
        self._bg_linear_fbo = ctx.framebuffer(color_attachments=[self._bg_linear_tex])
        self._bg_display_fbo = ctx.framebuffer(color_attachments=[ctx.texture(size, 4, dtype="f1")])
        self._final_fbo = ctx.framebuffer(color_attachments=[ctx.texture(size, 4, dtype="f1")])
        self._final_tex = self._final_fbo.color_attachments[0]
        self._layer_tex = None  # supersampling / motion-blur targets, made on first use
        self._noisy_fbo = None

    def _ensure_layer_targets(self) -> None:
        if self._layer_tex is not None:
            return
        ctx, size = self.ctx, (self.width, self.height)
        self._layer_tex = ctx.texture(size, 4, dtype="f2")
        self._layer_fbo = ctx.framebuffer(color_attachments=[self._layer_tex], depth_attachment=ctx.depth_renderbuffer(size))
        self._accum_tex = ctx.texture(size, 4, dtype="f4")
        self._accum_fbo = ctx.framebuffer(color_attachments=[self._accum_tex])

    # ----------------------------------------------------------------- per sequence

    def set_materials(self, materials: dict[int, Material] | None, pattern_strength: float = 1.0) -> None:
        """Materials by part id for the frames that follow (None: the model's own; a part missing
        from ``materials`` keeps its own); ``pattern_strength`` scales the MLI crinkles (1 = as made)."""
        albedo = np.zeros((MAX_PARTS, 3), dtype=np.float32)
        specular = np.zeros((MAX_PARTS, 3), dtype=np.float32)
        shininess = np.ones(MAX_PARTS, dtype=np.float32)
        pattern = np.zeros(MAX_PARTS, dtype=np.int32)
        for pid, part in self.model.parts.items():
            material = part.material if materials is None else materials.get(pid, part.material)
            albedo[pid] = material.albedo
            specular[pid] = material.specular
            shininess[pid] = material.shininess
            pattern[pid] = material.pattern
        _write(self._model_prog, "u_albedo", albedo.tobytes())
        _write(self._model_prog, "u_specular", specular.tobytes())
        _write(self._model_prog, "u_shininess", shininess.tobytes())
        _write(self._model_prog, "u_pattern", pattern.tobytes())
        _set(self._model_prog, "u_pattern_strength", float(pattern_strength))

    def set_scene(self, scene: Scene | None) -> None:
        """Lighting, background and stars for the frames that follow (None: a neutral test scene:
        Sun behind the camera, black space, no stars, no noise). Renders the background layer."""
        self._scene = scene
        sun = np.array([0.0, 0.0, -1.0]) if scene is None else np.asarray(scene.sun_dir, dtype=np.float64)
        self._sun = sun / np.linalg.norm(sun)
        sun = tuple(self._sun)
        exposure = 1.0 if scene is None else scene.exposure
        intensity = 1.0 if scene is None else scene.sun_intensity
        self._noise = bool(scene is not None and scene.noise)
        model, background = self._model_prog, self._background_prog
        _set(model, "u_sun_dir", sun)
        _set(model, "u_sun_intensity", intensity)
        _set(model, "u_sun_colour", (1.0, 1.0, 1.0) if scene is None else tuple(float(c) for c in scene.sun_colour))
        self._set_spot(None if scene is None else scene.spot)
        _set(model, "u_ambient", 0.05 if scene is None else scene.ambient)
        _set(model, "u_specular_scale", 1.0 if scene is None else scene.specular_scale)
        _set(model, "u_shadows", int(self.shadows))
        earth = None if scene is None else scene.earth
        # Earthshine grows with the fraction of the Earth's visible disc that is sunlit.
        lit_fraction = 0.0 if earth is None else 0.5 + 0.5 * float(np.dot(-earth.centre_dir, self._sun))
        _set(model, "u_earth_dir", (0.0, 0.0, 1.0) if earth is None else tuple(earth.centre_dir))
        _set(model, "u_earthshine", (0.12 if scene is None else scene.earthshine) * lit_fraction)
        for prog in (model, self._composite_prog):
            _set(prog, "u_exposure", exposure)
        _set(self._noise_prog, "u_read_noise", 0.0 if scene is None else scene.read_noise)
        _set(self._noise_prog, "u_shot_noise", 0.0 if scene is None else scene.shot_noise)
        _set(background, "u_has_earth", int(earth is not None))
        _set(background, "u_sun_dir", sun)
        _set(background, "u_sun_intensity", intensity)
        _set(self._star_prog, "u_has_earth", int(earth is not None))
        if earth is not None:
            _set(background, "u_earth_centre", tuple(earth.centre))
            _set(self._star_prog, "u_earth_centre", tuple(earth.centre))
            _write(background, "u_earth_R", _mat_bytes(earth.rotation))
        self._render_background(scene)

    def _set_spot(self, spot: SpotLight | None) -> None:
        self._spot = spot
        model = self._model_prog
        _set(model, "u_spot", int(spot is not None))
        if spot is not None:
            _set(model, "u_spot_pos", tuple(spot.position))
            _set(model, "u_spot_dir", tuple(spot.direction))
            _set(model, "u_spot_cos_outer", float(np.cos(np.radians(spot.cone_deg))))
            _set(model, "u_spot_cos_inner", float(np.cos(np.radians(0.8 * spot.cone_deg))))
            _set(model, "u_spot_reference", float(spot.reference_distance))

    def _render_background(self, scene: Scene | None) -> None:
        """The linear background layer (Earth, stars, or the scene's own image) and its finished,
        noise-free display copy."""
        mgl, ctx = self._mgl, self.ctx
        self._bg_linear_fbo.use()
        self._bg_linear_fbo.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
        if scene is not None and scene.background_image is not None:
            image = np.asarray(scene.background_image, dtype=np.float32)
            if image.shape != (self.height, self.width, 3):
                raise ValueError(f"background image {image.shape}; expected ({self.height}, {self.width}, 3)")
            rgba = np.concatenate([image, np.zeros(image.shape[:2] + (1,), np.float32)], axis=2)
            self._bg_linear_tex.write(rgba.astype(np.float16).tobytes())
        if scene is not None and scene.earth is not None:
            self._detail_tex.use(1)
            self._base_tex.use(2)
            self._background_vao.render(mgl.TRIANGLES, vertices=3)
        if scene is not None and len(scene.star_dirs):
            stars = np.concatenate([scene.star_dirs, scene.star_flux[:, None]], axis=1).astype(np.float32)
            vbo = ctx.buffer(stars.tobytes())
            vao = ctx.vertex_array(self._star_prog, [(vbo, "3f 1f", "in_dir", "in_flux")])
            ctx.enable(mgl.BLEND)
            ctx.blend_func = mgl.ONE, mgl.ONE
            vao.render(mgl.POINTS)
            ctx.disable(mgl.BLEND)
            vao.release()
            vbo.release()
        self._composite(self._bg_display_fbo, rect=(0, 0, 0, 0))

    # ----------------------------------------------------------------- per frame

    def _set_pose(self, pose: Pose) -> None:
        R = geometry.quat_to_matrix(pose.q)
        t = np.asarray(pose.t, dtype=np.float64)
        rot = _mat_bytes(R)
        for prog in (self._model_prog, self._shadow_prog):
            _write(prog, "u_R", rot)
            _set(prog, "u_t", tuple(t))
        light = self._sun
        if self._spot is not None:  # shadows cast away from the lamp, a parallel projection per frame
            light = np.asarray(self._spot.position, dtype=np.float64) - t
            light = light / np.linalg.norm(light)
        ndc, tex = light_matrices(light, t, self._radius)
        texel = 2.0 * self._radius / self.shadow_map_size
        tex[2, 3] -= 1.0 * texel / (2.0 * self._radius)  # one texel of constant depth bias
        _write(self._shadow_prog, "u_light_ndc", _mat_bytes(ndc))
        _write(self._model_prog, "u_shadow_matrix", _mat_bytes(tex))
        _set(self._model_prog, "u_normal_offset", 1.5 * texel)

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

    @staticmethod
    def _viewport(rect: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        return rect[0], rect[1], rect[2] - rect[0], rect[3] - rect[1]

    def _shadow_pass(self) -> None:
        if not self.shadows:
            return
        mgl = self._mgl
        self._shadow_fbo.use()
        self._shadow_fbo.clear(depth=1.0)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE | mgl.BLEND)  # thin parts: both sides cast
        self._shadow_vao.render(mgl.TRIANGLES)

    def _draw_model(self, fbo, linear: bool) -> None:
        mgl, ctx = self._mgl, self.ctx
        self._shadow_tex.use(0)
        self._crinkle_tex.use(5)
        _set(self._model_prog, "u_linear", int(linear))
        fbo.use()
        ctx.disable(mgl.BLEND)
        ctx.enable(mgl.DEPTH_TEST | mgl.CULL_FACE)
        ctx.front_face = "cw"  # outward CCW triangles turn clockwise in window space (y grows down the image)
        ctx.cull_face = "back"
        self._model_vao.render(mgl.TRIANGLES)

    def _composite(self, target, rect: tuple[int, int, int, int], scissor: tuple[int, int, int, int] | None = None) -> None:
        """target <- finish(layer inside rect over the linear background), within ``scissor``."""
        mgl, ctx = self._mgl, self.ctx
        if self._layer_tex is not None:
            self._accum_tex.use(3)
        self._bg_linear_tex.use(4)
        _set(self._composite_prog, "u_rect", rect)
        target.scissor = scissor
        target.use()
        ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
        self._composite_vao.render(mgl.TRIANGLES, vertices=3)
        target.scissor = None

    def _ground_truth_pass(self, pose: Pose, rect: tuple[int, int, int, int], with_background: bool) -> None:
        """Depth, part ids and (when ``with_background``) the plain image into the MRT target."""
        # Outside the union of this frame's and the last frame's rectangles the targets still hold
        # their cleared values, so only that union needs clearing (a full clear costs ~2.5 ms/Mpx).
        self._gt_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=self._viewport(_union(self._dirty, rect)))
        self._dirty = rect
        if with_background:
            self.ctx.copy_framebuffer(self._gt_rgb_fbo, self._bg_display_fbo)
        self._draw_model(self._gt_fbo, linear=False)

    def _supersampled_image(self, samples: list[tuple[Pose, tuple[float, float]]]) -> np.ndarray:
        """Average of linear spacecraft layers at (pose, jitter) samples, over the background."""
        self._ensure_layer_targets()
        mgl, ctx = self._mgl, self.ctx
        rect = None
        for pose, _ in samples:
            rect = _union(rect, self._screen_rect(pose, margin=3))
        viewport = self._viewport(rect)
        self._accum_fbo.clear(0.0, 0.0, 0.0, 0.0, viewport=viewport)
        previous = None
        for pose, jitter in samples:
            if pose is not previous:
                self._set_pose(pose)
                self._shadow_pass()
                previous = pose
            jittered = projection_matrix(self.K, self.width, self.height, self._near, self._far, jitter=jitter)
            _write(self._model_prog, "u_proj", _mat_bytes(jittered))
            self._layer_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=viewport)
            self._draw_model(self._layer_fbo, linear=True)
            self._layer_tex.use(3)
            self._accum_fbo.scissor = viewport
            self._accum_fbo.use()
            ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
            ctx.enable(mgl.BLEND)
            ctx.blend_func = mgl.ONE, mgl.ONE
            _set(self._accumulate_prog, "u_weight", 1.0 / len(samples))
            self._accumulate_vao.render(mgl.TRIANGLES, vertices=3)
            ctx.disable(mgl.BLEND)
            self._accum_fbo.scissor = None
        _write(self._model_prog, "u_proj", _mat_bytes(self._proj))
        # The display background is already finished; only the rectangle needs compositing.
        ctx.copy_framebuffer(self._final_fbo, self._bg_display_fbo)
        self._composite(self._final_fbo, rect, scissor=viewport)

    def _add_noise(self, source_tex) -> None:
        """self._noisy_fbo <- source + sensor noise (full screen)."""
        if self._noisy_fbo is None:
            self._noisy_fbo = self.ctx.framebuffer(color_attachments=[self.ctx.texture((self.width, self.height), 4)])
        mgl = self._mgl
        source_tex.use(6)
        _set(self._noise_prog, "u_noise_seed", self._noise_seed)
        self._noisy_fbo.use()
        self.ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
        self._noise_vao.render(mgl.TRIANGLES, vertices=3)

    def _read_rgba(self, fbo) -> np.ndarray:
        # Reading four components is ~6x faster than three on llvmpipe (no repacking).
        rgba = np.empty((self.height, self.width, 4), dtype=np.uint8)
        fbo.read_into(rgba, components=4, attachment=0)
        return rgba

    def render(
        self,
        q: np.ndarray,
        t: np.ndarray,
        *,
        noise_seed: int = 0,
        blur_poses: list[Pose] | None = None,
    ) -> RenderOutput:
        """Render one frame at pose (q (4,) xyzw, t (3,) m).

        noise_seed: selects the sensor-noise pattern (when the scene has noise); blur_poses:
        sub-frame poses over the exposure, whose average is the image (ground truth stays at
        (q, t)). With ``antialias`` every sub-frame (or the single pose) is supersampled.
        """
        self._noise_seed = int(noise_seed) & 0x7FFFFFFF
        centre = Pose(np.asarray(q, dtype=np.float64), np.asarray(t, dtype=np.float64))
        self._set_pose(centre)
        self._shadow_pass()
        plain = not blur_poses and not self.antialias
        self._ground_truth_pass(centre, self._screen_rect(centre), with_background=plain)
        depth = np.empty((self.height, self.width), dtype=np.float32)
        part = np.empty((self.height, self.width), dtype=np.uint8)
        self._gt_fbo.read_into(depth, components=1, attachment=1, dtype="f4")
        self._gt_fbo.read_into(part, components=1, attachment=2, dtype="f1")
        if plain:
            image_fbo, image_tex = self._gt_fbo, self._rgb_tex
        else:
            poses = list(blur_poses) if blur_poses else [centre]
            jitters = JITTER_RGSS if self.antialias else ((0.0, 0.0),)
            count = max(len(poses), len(jitters))
            samples = [(poses[k * len(poses) // count], jitters[k % len(jitters)]) for k in range(count)]
            self._supersampled_image(samples)
            image_fbo, image_tex = self._final_fbo, self._final_tex
        if self._noise:
            self._add_noise(image_tex)
            image_fbo = self._noisy_fbo
        return RenderOutput(rgba=self._read_rgba(image_fbo), depth=depth, part_id=part)

    def close(self) -> None:
        """Release the GL context (if this renderer made it)."""
        if self._owns_context and self.ctx is not None:
            self.ctx.release()
        self.ctx = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
