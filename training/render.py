"""Headless rasterisation with moderngl on EGL: colour, depth (mm) and per-instance ids.

Camera model: ``service.geometry``'s pinhole ``K`` and OpenCV camera frame. ``gl_projection``
maps camera points straight to clip space such that framebuffer row ``v`` is image row ``v``
(no flip on read-back) and pixel centres sit at integer image coordinates.

One ``Renderer`` holds one EGL context, one compiled program and the uploaded meshes; each
``render`` call draws any subset of them with their poses. Instance ``k`` of a call has id
``k + 1`` in ``RenderOutput.instance`` (0 is background).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import moderngl
import numpy as np
from numpy.typing import NDArray

from training.mesh import Mesh

VERTEX_SHADER = """
#version 330
uniform mat4 P;          // camera (OpenCV frame) -> clip
uniform mat3 R_m2c;
uniform vec3 t_m2c;      // mm
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_pos_c;
out vec3 v_normal_c;
out vec3 v_color;
out vec2 v_uv;
void main() {
    vec3 p = R_m2c * in_pos + t_m2c;
    v_pos_c = p;
    v_normal_c = R_m2c * in_normal;
    v_color = in_color;
    v_uv = in_uv;
    gl_Position = P * vec4(p, 1.0);
}
"""

FRAGMENT_SHADER = """
#version 330
uniform sampler2D tex;
uniform vec3 light_dir_c;   // unit, camera frame, pointing from the surface to the light
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
uniform float instance_id;
in vec3 v_pos_c;
in vec3 v_normal_c;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 out_rgb;
layout(location = 1) out vec2 out_depth_id;
void main() {
    vec3 n = normalize(v_normal_c);
    vec3 to_cam = normalize(-v_pos_c);
    if (dot(n, to_cam) < 0.0) n = -n;    // two-sided lighting
    vec3 albedo = v_color * texture(tex, v_uv).rgb;
    float lambert = max(dot(n, light_dir_c), 0.0);
    vec3 h = normalize(light_dir_c + to_cam);
    float spec = lambert > 0.0 ? pow(max(dot(n, h), 0.0), shininess) : 0.0;
    vec3 c = albedo * (ambient + diffuse * lambert) + vec3(specular * spec);
    out_rgb = vec4(clamp(c, 0.0, 1.0), 1.0);
    out_depth_id = vec2(v_pos_c.z, instance_id);
}
"""


# moderngl's stub annotates ``**settings`` as dict values; passing the settings as a dict matches it.
EGL_SETTINGS: dict[str, Any] = {"backend": "egl"}


class RenderError(RuntimeError):
    """The GL context cannot be created or a draw call is invalid."""


@dataclass(frozen=True)
class Light:
    """Phong lighting in the camera frame.

    Attributes:
        direction_c: (3,) direction from the surface towards the light, camera frame (normalised here).
        ambient, diffuse, specular: weights of the three terms (colour in [0, 1]).
        shininess: specular exponent.
    """

    direction_c: tuple[float, float, float] = (0.0, 0.0, -1.0)
    ambient: float = 0.4
    diffuse: float = 0.6
    specular: float = 0.1
    shininess: float = 32.0


@dataclass(frozen=True)
class Instance:
    """One mesh to draw: the handle from ``Renderer.add_mesh`` and its pose (R_m2c (3, 3), t_m2c (3,) mm)."""

    mesh: int
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]


@dataclass(frozen=True)
class RenderOutput:
    """What one ``render`` call produced.

    Attributes:
        rgb: (H, W, 3) uint8 shaded colour (black background), or None when not asked.
        depth_mm: (H, W) float32 camera-frame z in mm, 0 on the background.
        instance: (H, W) int32, ``k + 1`` where instance ``k`` is the front-most surface, else 0.
    """

    rgb: NDArray[np.uint8] | None
    depth_mm: NDArray[np.float32]
    instance: NDArray[np.int32]


def gl_projection(K: NDArray[np.float64], width: int, height: int, near: float, far: float) -> NDArray[np.float64]:
    """OpenGL projection (4, 4) for intrinsics ``K`` (3, 3) and an OpenCV-frame camera.

    A camera point ``(X, Y, Z)`` (mm, ``Z > 0``) maps to clip coordinates whose NDC give
    ``x_ndc = (2 (u + 0.5) / W) - 1`` and ``y_ndc = (2 (v + 0.5) / H) - 1`` with ``(u, v)`` the
    pixel of ``K @ (X, Y, Z)`` (pixel centres at integers) and ``z_ndc`` in ``[-1, 1]`` from
    ``near`` to ``far``. Rendering with it and reading the framebuffer bottom-up yields image rows
    top-down, so no flip is needed; triangle winding is mirrored (render without face culling).
    """
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got {near}, {far}")
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    return np.array(
        [
            [2.0 * fx / width, 2.0 * s / width, 2.0 * (cx + 0.5) / width - 1.0, 0.0],
            [0.0, 2.0 * fy / height, 2.0 * (cy + 0.5) / height - 1.0, 0.0],
            [0.0, 0.0, (far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )


def create_context() -> moderngl.Context:
    """A standalone OpenGL 3.3 context on EGL (GPU driver or Mesa llvmpipe)."""
    try:
        return moderngl.create_standalone_context(**EGL_SETTINGS)
    except Exception as exc:  # moderngl raises plain Exception when EGL is missing
        raise RenderError(f"cannot create an EGL OpenGL context: {exc}") from exc


@dataclass
class _GpuMesh:
    vao: moderngl.VertexArray
    vbo: moderngl.Buffer
    ibo: moderngl.Buffer
    texture: moderngl.Texture
    radius_mm: float


@dataclass
class Renderer:
    """Renders meshes at ``width`` x ``height`` px with any intrinsics.

    Args:
        width, height: framebuffer size in px.
        ctx: an existing context to share; one is created when None.
    """

    width: int
    height: int
    ctx: moderngl.Context | None = None
    _meshes: list[_GpuMesh] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if self.ctx is None:
            self.ctx = create_context()
        ctx = self.ctx
        self.program = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
        self._rgb_rb = ctx.renderbuffer((self.width, self.height), components=4)
        self._depth_id_rb = ctx.renderbuffer((self.width, self.height), components=2, dtype="f4")
        self._zbuf = ctx.depth_renderbuffer((self.width, self.height))
        self.fbo = ctx.framebuffer(color_attachments=[self._rgb_rb, self._depth_id_rb], depth_attachment=self._zbuf)

    def _uniform(self, name: str) -> moderngl.Uniform:
        member = self.program[name]
        if not isinstance(member, moderngl.Uniform):
            raise RenderError(f"{name!r} is not a uniform of the program")
        return member

    def add_mesh(self, mesh: Mesh) -> int:
        """Upload ``mesh``; returns its handle for ``Instance.mesh``."""
        assert self.ctx is not None
        data = np.concatenate([mesh.vertices, mesh.normals, mesh.colors, mesh.uv], axis=1).astype("f4")
        vbo = self.ctx.buffer(np.ascontiguousarray(data).tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(mesh.faces, dtype="i4").tobytes())
        vao = self.ctx.vertex_array(
            self.program, [(vbo, "3f 3f 3f 2f", "in_pos", "in_normal", "in_color", "in_uv")], index_buffer=ibo
        )
        tex_img = np.ascontiguousarray(mesh.texture[::-1])  # GL textures start at the bottom row
        h, w = tex_img.shape[:2]
        tex = self.ctx.texture((w, h), 3, tex_img.tobytes(), alignment=1)
        tex.build_mipmaps()
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        tex.repeat_x = tex.repeat_y = True
        self._meshes.append(_GpuMesh(vao, vbo, ibo, tex, mesh.radius_mm()))
        return len(self._meshes) - 1

    def mesh_radius_mm(self, handle: int) -> float:
        return self._meshes[handle].radius_mm

    def _near_far(self, instances: Sequence[Instance]) -> tuple[float, float]:
        zs = [float(np.asarray(i.t_m2c)[2]) for i in instances]
        rs = [self._meshes[i.mesh].radius_mm for i in instances]
        near = max(1.0, min(z - r for z, r in zip(zs, rs, strict=True)) * 0.9)
        far = max(z + r for z, r in zip(zs, rs, strict=True)) * 1.1 + 1.0
        return near, far

    def render(
        self,
        K: NDArray[np.float64],
        instances: Sequence[Instance],
        light: Light | None = None,
        with_rgb: bool = True,
    ) -> RenderOutput:
        """Draw ``instances`` with intrinsics ``K`` (3, 3) and ``light``; returns rgb, depth and ids (H, W)."""
        if not instances:
            raise RenderError("nothing to render")
        for inst in instances:
            if not 0 <= inst.mesh < len(self._meshes):
                raise RenderError(f"unknown mesh handle {inst.mesh}")
        assert self.ctx is not None
        light = light or Light()
        near, far = self._near_far(instances)
        P = gl_projection(np.asarray(K, dtype=np.float64), self.width, self.height, near, far)
        self._uniform("P").write(P.T.astype("f4").tobytes())  # GLSL matrices are column-major
        direction = np.asarray(light.direction_c, dtype=np.float64)
        self._uniform("light_dir_c").value = tuple(float(x) for x in direction / np.linalg.norm(direction))
        self._uniform("ambient").value = light.ambient
        self._uniform("diffuse").value = light.diffuse
        self._uniform("specular").value = light.specular
        self._uniform("shininess").value = light.shininess
        self.fbo.use()
        self.fbo.viewport = (0, 0, self.width, self.height)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for k, inst in enumerate(instances):
            gm = self._meshes[inst.mesh]
            self._uniform("R_m2c").write(np.asarray(inst.R_m2c, dtype="f4").reshape(3, 3).T.copy().tobytes())
            self._uniform("t_m2c").value = tuple(float(x) for x in np.asarray(inst.t_m2c).reshape(3))
            self._uniform("instance_id").value = float(k + 1)
            gm.texture.use(0)
            self._uniform("tex").value = 0
            gm.vao.render(moderngl.TRIANGLES)
        shape = (self.height, self.width)
        rgb = None
        if with_rgb:
            raw = self.fbo.read(components=3, attachment=0, alignment=1)
            rgb = np.frombuffer(raw, dtype=np.uint8).reshape(*shape, 3).copy()
        raw_di = self.fbo.read(components=2, attachment=1, dtype="f4", alignment=1)
        depth_id = np.frombuffer(raw_di, dtype=np.float32).reshape(*shape, 2)
        return RenderOutput(
            rgb=rgb,
            depth_mm=np.ascontiguousarray(depth_id[:, :, 0]),
            instance=np.rint(depth_id[:, :, 1]).astype(np.int32),
        )

    def release(self) -> None:
        """Free the GL objects and the context."""
        for gm in self._meshes:
            gm.vao.release()
            gm.vbo.release()
            gm.ibo.release()
            gm.texture.release()
        self._meshes.clear()
        self.fbo.release()
        self.program.release()
        if self.ctx is not None:
            self.ctx.release()
            self.ctx = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()
