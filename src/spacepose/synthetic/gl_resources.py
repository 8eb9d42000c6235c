"""The GL objects of one renderer: shader programs and their fixed uniforms, the model's vertex
buffer, the procedural textures and the render targets (``GlResources``), and the small helpers
that write uniforms. ``synthetic.renderer`` draws with them; nothing here draws.

Texture units: 0 shadow map, 1 detail noise, 2 Earth base, 3 source layer, 4 background, 5 MLI
crinkles, 6 image to add noise to.
"""

from __future__ import annotations

import numpy as np

from spacepose.synthetic import shaders
from spacepose.synthetic.scene import SceneTextures
from spacepose.synthetic.spacecraft import SpacecraftModel

NEAR_M = 0.25
FAR_M = 100.0


def mat_bytes(m: np.ndarray) -> bytes:
    """A row-major NumPy matrix as GLSL's column-major float32 bytes."""
    return np.ascontiguousarray(np.asarray(m, dtype=np.float64).T, dtype=np.float32).tobytes()


def set_uniform(program, name: str, value) -> None:
    """Set a uniform; GL compilers drop uniforms a shader variant does not use, so skip those."""
    if name in program:
        program[name].value = value


def write_uniform(program, name: str, data: bytes) -> None:
    """Write raw bytes to a uniform (matrices, arrays), skipping uniforms the compiler dropped."""
    if name in program:
        program[name].write(data)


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


class GlResources:
    """Every GL object a renderer of ``model`` at (width, height) with intrinsics ``K`` needs, in the
    context ``ctx``; the supersampling and noise targets are made on first use
    (``layer_targets``, ``noisy_target``). ``proj``: the unjittered projection (clip planes
    ``near``, ``far``)."""

    def __init__(self, ctx, model: SpacecraftModel, K: np.ndarray, width: int, height: int, near: float,
                 far: float, shadow_map_size: int, textures: SceneTextures) -> None:
        import moderngl  # importable: the context exists

        self.ctx, self.mgl = ctx, moderngl
        self.size = (width, height)
        self.proj = projection_matrix(K, width, height, near, far)
        self._build_programs(K)
        self._upload_model(model)
        self._upload_textures(textures)
        self._build_targets(shadow_map_size)

    def _program(self, vertex: str, fragment: str):
        return self.ctx.program(vertex_shader=vertex, fragment_shader=fragment)

    def _build_programs(self, K: np.ndarray) -> None:
        ctx = self.ctx
        self.model_prog = self._program(shaders.MODEL_VERTEX, shaders.MODEL_FRAGMENT)
        self.shadow_prog = self._program(shaders.SHADOW_VERTEX, shaders.SHADOW_FRAGMENT)
        self.background_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.BACKGROUND_FRAGMENT)
        self.star_prog = self._program(shaders.STAR_VERTEX, shaders.STAR_FRAGMENT)
        self.accumulate_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.ACCUMULATE_FRAGMENT)
        self.composite_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.COMPOSITE_FRAGMENT)
        self.background_vao = ctx.vertex_array(self.background_prog, [])
        self.accumulate_vao = ctx.vertex_array(self.accumulate_prog, [])
        self.composite_vao = ctx.vertex_array(self.composite_prog, [])
        self.noise_prog = self._program(shaders.FULLSCREEN_VERTEX, shaders.NOISE_FRAGMENT)
        self.noise_vao = ctx.vertex_array(self.noise_prog, [])
        set_uniform(self.noise_prog, "u_source", 6)
        write_uniform(self.model_prog, "u_proj", mat_bytes(self.proj))
        # Stars are points 50 m away, whatever the target's clip planes: their own default planes.
        write_uniform(self.star_prog, "u_proj", mat_bytes(projection_matrix(K, *self.size)))
        write_uniform(self.background_prog, "u_K_inv", mat_bytes(np.linalg.inv(K)))
        set_uniform(self.background_prog, "u_atmosphere", 60.0 / 6371.0)
        for prog, name, unit in ((self.model_prog, "u_shadow_map", 0), (self.model_prog, "u_crinkle", 5),
                                 (self.background_prog, "u_detail", 1), (self.background_prog, "u_base", 2),
                                 (self.accumulate_prog, "u_source", 3), (self.composite_prog, "u_layer", 3),
                                 (self.composite_prog, "u_background", 4)):
            set_uniform(prog, name, unit)
        set_uniform(self.background_prog, "u_linear", 1)
        set_uniform(self.star_prog, "u_linear", 1)
        set_uniform(self.composite_prog, "u_linear", 0)

    def _upload_model(self, model: SpacecraftModel) -> None:
        mesh = model.mesh
        data = np.concatenate([mesh.positions, mesh.normals, mesh.part_ids[:, None].astype(np.float32)], axis=1)
        self.model_vbo = self.ctx.buffer(data.astype(np.float32).tobytes())
        self.model_vao = self.ctx.vertex_array(
            self.model_prog, [(self.model_vbo, "3f 3f 1f", "in_position", "in_normal", "in_part")]
        )
        self.shadow_vao = self.ctx.vertex_array(self.shadow_prog, [(self.model_vbo, "3f 16x", "in_position")])

    def replace_model(self, model: SpacecraftModel) -> None:
        """Release the model's vertex buffer and arrays and upload ``model``'s instead."""
        for handle in (self.model_vao, self.shadow_vao, self.model_vbo):
            handle.release()
        self._upload_model(model)

    def _texture(self, pixels: np.ndarray, volume: bool = False):
        """A mipmapped RGBA texture (3D for ``volume``) of uint8 ``pixels``."""
        data = np.ascontiguousarray(pixels).tobytes()
        texture = (self.ctx.texture3d(pixels.shape[:3], 4, data) if volume
                   else self.ctx.texture((pixels.shape[1], pixels.shape[0]), 4, data))
        texture.build_mipmaps()
        texture.filter = (self.mgl.LINEAR_MIPMAP_LINEAR, self.mgl.LINEAR)
        return texture

    def _upload_textures(self, textures: SceneTextures) -> None:
        self.base_tex = self._texture(textures.base)
        self.base_tex.repeat_x, self.base_tex.repeat_y = True, False
        self.detail_tex = self._texture(textures.detail, volume=True)
        self.crinkle_tex = self._texture(textures.crinkle)

    def _build_targets(self, shadow_map_size: int) -> None:
        ctx, size, mgl = self.ctx, self.size, self.mgl
        self.shadow_tex = ctx.depth_texture((shadow_map_size,) * 2)
        self.shadow_tex.compare_func = "<="
        self.shadow_tex.filter = (mgl.LINEAR, mgl.LINEAR)
        self.shadow_tex.repeat_x = self.shadow_tex.repeat_y = False
        self.shadow_fbo = ctx.framebuffer(depth_attachment=self.shadow_tex)
        self.rgb_tex = ctx.texture(size, 4, dtype="f1")
        self.depth_rb = ctx.depth_renderbuffer(size)
        self.gt_fbo = ctx.framebuffer(
            color_attachments=[self.rgb_tex, ctx.texture(size, 1, dtype="f4"), ctx.texture(size, 1, dtype="f1")],
            depth_attachment=self.depth_rb,
        )
        self.gt_rgb_fbo = ctx.framebuffer(color_attachments=[self.rgb_tex], depth_attachment=self.depth_rb)
        self.gt_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.bg_linear_tex = ctx.texture(size, 4, dtype="f2")
        self.bg_linear_fbo = ctx.framebuffer(color_attachments=[self.bg_linear_tex])
        self.bg_display_fbo = ctx.framebuffer(color_attachments=[ctx.texture(size, 4, dtype="f1")])
        self.final_fbo = ctx.framebuffer(color_attachments=[ctx.texture(size, 4, dtype="f1")])
        self.final_tex = self.final_fbo.color_attachments[0]
        self.layer_tex = None  # supersampling / motion-blur targets, made on first use
        self.noisy_fbo = None

    def layer_targets(self) -> None:
        """The supersampling / motion-blur layer and accumulation targets (made once)."""
        if self.layer_tex is not None:
            return
        ctx, size = self.ctx, self.size
        self.layer_tex = ctx.texture(size, 4, dtype="f2")
        self.layer_fbo = ctx.framebuffer(color_attachments=[self.layer_tex], depth_attachment=ctx.depth_renderbuffer(size))
        self.accum_tex = ctx.texture(size, 4, dtype="f4")
        self.accum_fbo = ctx.framebuffer(color_attachments=[self.accum_tex])

    def noisy_target(self):
        """The framebuffer sensor noise is added into (made once)."""
        if self.noisy_fbo is None:
            self.noisy_fbo = self.ctx.framebuffer(color_attachments=[self.ctx.texture(self.size, 4)])
        return self.noisy_fbo
