"""The draws of one renderer that depend only on its GL objects (``gl_resources.GlResources``)
and what is handed to them: the scene's uniforms, the background layer, the shadow and model
passes, compositing, sensor noise and read-back. ``synthetic.renderer`` sequences them per
sequence and per frame (its docstring lists the passes)."""

from __future__ import annotations

import numpy as np

from spacepose.synthetic.appearance import SpotLight, Surface
from spacepose.synthetic.gl_resources import GlResources, mat_bytes, set_uniform, write_uniform
from spacepose.synthetic.scene import Scene
from spacepose.synthetic.spacecraft import Material, SpacecraftModel

MAX_PARTS = 16


def write_materials(gl: GlResources, model: SpacecraftModel, materials: dict[int, Material] | None,
                    pattern_strength: float, surface: Surface) -> None:
    """Materials by part id (None: the model's own; a part missing from ``materials`` keeps its
    own); ``pattern_strength`` scales the MLI crinkles (1 = as made); ``surface``: flat shading
    and the albedo texture (``Surface()``: neither)."""
    albedo = np.zeros((MAX_PARTS, 3), dtype=np.float32)
    specular = np.zeros((MAX_PARTS, 3), dtype=np.float32)
    shininess = np.ones(MAX_PARTS, dtype=np.float32)
    pattern = np.zeros(MAX_PARTS, dtype=np.int32)
    for pid, part in model.parts.items():
        material = part.material if materials is None else materials.get(pid, part.material)
        albedo[pid] = material.albedo
        specular[pid] = material.specular
        shininess[pid] = material.shininess
        pattern[pid] = material.pattern
    write_uniform(gl.model_prog, "u_albedo", albedo.tobytes())
    write_uniform(gl.model_prog, "u_specular", specular.tobytes())
    write_uniform(gl.model_prog, "u_shininess", shininess.tobytes())
    write_uniform(gl.model_prog, "u_pattern", pattern.tobytes())
    set_uniform(gl.model_prog, "u_pattern_strength", float(pattern_strength))
    set_uniform(gl.model_prog, "u_flat", int(surface.flat))
    set_uniform(gl.model_prog, "u_texture_contrast", float(surface.texture_contrast))
    set_uniform(gl.model_prog, "u_texture_cell", float(surface.texture_cell_m))
    set_uniform(gl.model_prog, "u_texture_offset", tuple(float(x) for x in surface.texture_offset))


def write_lighting(gl: GlResources, scene: Scene | None, sun_dir: np.ndarray, shadows: bool) -> None:
    """The scene's light, exposure, noise and Earth uniforms (None: the neutral test scene);
    ``sun_dir``: the unit direction towards the Sun, camera frame."""
    sun = tuple(sun_dir)
    exposure = 1.0 if scene is None else scene.exposure
    intensity = 1.0 if scene is None else scene.sun_intensity
    model, background = gl.model_prog, gl.background_prog
    set_uniform(model, "u_sun_dir", sun)
    set_uniform(model, "u_sun_intensity", intensity)
    set_uniform(model, "u_sun_colour", (1.0, 1.0, 1.0) if scene is None else tuple(float(c) for c in scene.sun_colour))
    write_spot(gl, None if scene is None else scene.spot)
    set_uniform(model, "u_ambient", 0.05 if scene is None else scene.ambient)
    set_uniform(model, "u_specular_scale", 1.0 if scene is None else scene.specular_scale)
    set_uniform(model, "u_shadows", int(shadows))
    earth = None if scene is None else scene.earth
    # Earthshine grows with the fraction of the Earth's visible disc that is sunlit.
    lit_fraction = 0.0 if earth is None else 0.5 + 0.5 * float(np.dot(-earth.centre_dir, sun_dir))
    set_uniform(model, "u_earth_dir", (0.0, 0.0, 1.0) if earth is None else tuple(earth.centre_dir))
    set_uniform(model, "u_earthshine", (0.12 if scene is None else scene.earthshine) * lit_fraction)
    for prog in (model, gl.composite_prog):
        set_uniform(prog, "u_exposure", exposure)
    set_uniform(gl.noise_prog, "u_read_noise", 0.0 if scene is None else scene.read_noise)
    set_uniform(gl.noise_prog, "u_shot_noise", 0.0 if scene is None else scene.shot_noise)
    set_uniform(background, "u_has_earth", int(earth is not None))
    set_uniform(background, "u_sun_dir", sun)
    set_uniform(background, "u_sun_intensity", intensity)
    set_uniform(gl.star_prog, "u_has_earth", int(earth is not None))
    if earth is not None:
        set_uniform(background, "u_earth_centre", tuple(earth.centre))
        set_uniform(gl.star_prog, "u_earth_centre", tuple(earth.centre))
        write_uniform(background, "u_earth_R", mat_bytes(earth.rotation))


def write_spot(gl: GlResources, spot: SpotLight | None) -> None:
    """The lab spot light's uniforms (None: no spot)."""
    model = gl.model_prog
    set_uniform(model, "u_spot", int(spot is not None))
    if spot is not None:
        set_uniform(model, "u_spot_pos", tuple(spot.position))
        set_uniform(model, "u_spot_dir", tuple(spot.direction))
        set_uniform(model, "u_spot_cos_outer", float(np.cos(np.radians(spot.cone_deg))))
        set_uniform(model, "u_spot_cos_inner", float(np.cos(np.radians(0.8 * spot.cone_deg))))
        set_uniform(model, "u_spot_reference", float(spot.reference_distance))


def render_background(gl: GlResources, scene: Scene | None, width: int, height: int) -> None:
    """The linear background layer (Earth, stars, or the scene's own image) and its finished,
    noise-free display copy."""
    mgl, ctx = gl.mgl, gl.ctx
    gl.bg_linear_fbo.use()
    gl.bg_linear_fbo.clear(0.0, 0.0, 0.0, 0.0)
    ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
    if scene is not None and scene.background_image is not None:
        image = np.asarray(scene.background_image, dtype=np.float32)
        if image.shape != (height, width, 3):
            raise ValueError(f"background image {image.shape}; expected ({height}, {width}, 3)")
        rgba = np.concatenate([image, np.zeros(image.shape[:2] + (1,), np.float32)], axis=2)
        gl.bg_linear_tex.write(rgba.astype(np.float16).tobytes())
    if scene is not None and scene.earth is not None:
        gl.detail_tex.use(1)
        gl.base_tex.use(2)
        gl.background_vao.render(mgl.TRIANGLES, vertices=3)
    if scene is not None and len(scene.star_dirs):
        stars = np.concatenate([scene.star_dirs, scene.star_flux[:, None]], axis=1).astype(np.float32)
        vbo = ctx.buffer(stars.tobytes())
        vao = ctx.vertex_array(gl.star_prog, [(vbo, "3f 1f", "in_dir", "in_flux")])
        ctx.enable(mgl.BLEND)
        ctx.blend_func = mgl.ONE, mgl.ONE
        vao.render(mgl.POINTS)
        ctx.disable(mgl.BLEND)
        vao.release()
        vbo.release()
    composite(gl, gl.bg_display_fbo, rect=(0, 0, 0, 0))


def shadow_pass(gl: GlResources) -> None:
    """The spacecraft's depth seen from the light into the shadow map."""
    mgl = gl.mgl
    gl.shadow_fbo.use()
    gl.shadow_fbo.clear(depth=1.0)
    gl.ctx.enable(mgl.DEPTH_TEST)
    gl.ctx.disable(mgl.CULL_FACE | mgl.BLEND)  # thin parts: both sides cast
    gl.shadow_vao.render(mgl.TRIANGLES)


def draw_model(gl: GlResources, fbo, linear: bool) -> None:
    """The spacecraft into ``fbo``, in linear radiance (a layer) or finished display colour."""
    mgl, ctx = gl.mgl, gl.ctx
    gl.shadow_tex.use(0)
    gl.crinkle_tex.use(5)
    set_uniform(gl.model_prog, "u_linear", int(linear))
    fbo.use()
    ctx.disable(mgl.BLEND)
    ctx.enable(mgl.DEPTH_TEST | mgl.CULL_FACE)
    ctx.front_face = "cw"  # outward CCW triangles turn clockwise in window space (y grows down the image)
    ctx.cull_face = "back"
    gl.model_vao.render(mgl.TRIANGLES)


def accumulate_layer(gl: GlResources, viewport: tuple[int, int, int, int], weight: float) -> None:
    """accumulation target += ``weight`` x the layer, inside ``viewport``."""
    mgl, ctx = gl.mgl, gl.ctx
    gl.layer_tex.use(3)
    gl.accum_fbo.scissor = viewport
    gl.accum_fbo.use()
    ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
    ctx.enable(mgl.BLEND)
    ctx.blend_func = mgl.ONE, mgl.ONE
    set_uniform(gl.accumulate_prog, "u_weight", weight)
    gl.accumulate_vao.render(mgl.TRIANGLES, vertices=3)
    ctx.disable(mgl.BLEND)
    gl.accum_fbo.scissor = None


def composite(gl: GlResources, target, rect: tuple[int, int, int, int],
              scissor: tuple[int, int, int, int] | None = None) -> None:
    """target <- finish(layer inside rect over the linear background), within ``scissor``."""
    mgl, ctx = gl.mgl, gl.ctx
    if gl.layer_tex is not None:
        gl.accum_tex.use(3)
    gl.bg_linear_tex.use(4)
    set_uniform(gl.composite_prog, "u_rect", rect)
    target.scissor = scissor
    target.use()
    ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
    gl.composite_vao.render(mgl.TRIANGLES, vertices=3)
    target.scissor = None


def add_noise(gl: GlResources, source_tex, noise_seed: int):
    """gl's noise target <- source + sensor noise (full screen); returns that framebuffer."""
    noisy = gl.noisy_target()
    mgl = gl.mgl
    source_tex.use(6)
    set_uniform(gl.noise_prog, "u_noise_seed", noise_seed)
    noisy.use()
    gl.ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
    gl.noise_vao.render(mgl.TRIANGLES, vertices=3)
    return noisy


def read_rgba(fbo, width: int, height: int) -> np.ndarray:
    """(height, width, 4) uint8 of the framebuffer's first colour attachment."""
    # Reading four components is ~6x faster than three on llvmpipe (no repacking).
    rgba = np.empty((height, width, 4), dtype=np.uint8)
    fbo.read_into(rgba, components=4, attachment=0)
    return rgba
