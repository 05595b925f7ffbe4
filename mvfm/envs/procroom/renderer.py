"""Offscreen rendering of a scene with moderngl: RGB, z-depth, semantic and instance ids in one pass.

One draw of the static geometry and one of the movable objects write four colour attachments (multiple
render targets); only the attachments a caller asks for are read back. The projection flips y so that the
read-back rows come out top row first, and the view is left-handed like AI2-THOR's (rotation 90 faces +x,
RotateRight turns clockwise seen from above).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from mvfm.envs.procroom import gl
from mvfm.envs.procroom.scene import VERTEX_FLOATS, Scene

NEAR_M, FAR_M = 0.05, 30.0

VERTEX_SHADER = """
#version 330
uniform mat4 view_proj;
uniform vec3 light_dir; uniform vec3 light_color; uniform float ambient; uniform vec3 lamp_pos;
in vec3 in_pos; in vec3 in_normal; in vec3 in_color; in float in_material; in float in_instance; in float in_class;
out vec3 v_pos; out vec3 v_normal; out vec3 v_color; out vec3 v_light;
flat out int v_material; flat out uint v_instance; flat out uint v_class;
void main() {
    gl_Position = view_proj * vec4(in_pos, 1.0);
    v_pos = in_pos; v_normal = in_normal; v_color = in_color;
    v_material = int(in_material + 0.5); v_instance = uint(in_instance + 0.5); v_class = uint(in_class + 0.5);
    // lighting per vertex (Gouraud): the software rasteriser's cost is per pixel, scenes are low-poly
    vec3 n = normalize(in_normal);
    vec3 to_lamp = lamp_pos - in_pos;
    float lamp = abs(dot(n, normalize(to_lamp))) / (1.0 + 0.08 * dot(to_lamp, to_lamp));
    v_light = ambient + (1.0 - ambient) * (0.55 * abs(dot(n, light_dir)) + 0.6 * lamp) * light_color;
}
"""

FRAGMENT_SHADER = """
#version 330
uniform vec3 eye; uniform vec3 forward; uniform vec3 light_dir;
in vec3 v_pos; in vec3 v_normal; in vec3 v_color; in vec3 v_light;
flat in int v_material; flat in uint v_instance; flat in uint v_class;
layout(location = 0) out vec4 out_rgb;
layout(location = 1) out float out_depth;
layout(location = 2) out uint out_instance;
layout(location = 3) out uint out_class;

// integer hash (cheaper than the classic sin() hash on a software rasteriser)
float hash(vec2 p) {
    uvec2 q = uvec2(ivec2(p) + ivec2(4096));
    uint h = q.x * 1597334673u ^ q.y * 3812015801u;
    h = (h ^ (h >> 16u)) * 2246822519u;
    return float(h >> 8u) * (1.0 / 16777216.0);
}

vec3 pattern(vec3 base, vec3 n, vec3 p) {
    // surface coordinates: floor/ceiling use (x, z), walls use (x + z, y)
    vec2 uv = abs(n.y) > 0.5 ? p.xz : vec2(p.x + p.z, p.y);
    if (v_material == 1) {          // wood planks
        float plank = floor(uv.x * 5.0);
        float g = 0.86 + 0.14 * hash(vec2(plank, 1.0)) + 0.04 * abs(fract(uv.y * 6.0 + plank * 0.37) - 0.5);
        float seam = smoothstep(0.0, 0.04, fract(uv.x * 5.0));
        return base * g * (0.75 + 0.25 * seam);
    } else if (v_material == 2) {   // tiles with grout
        vec2 f = fract(uv * 3.0);
        float grout = step(0.05, f.x) * step(0.05, f.y);
        return mix(base * 0.6, base * (0.95 + 0.05 * hash(floor(uv * 3.0))), grout);
    } else if (v_material == 3) {   // striped wallpaper / fabric
        return base * (0.9 + 0.1 * step(0.5, fract(uv.x * 4.0)));
    } else if (v_material == 4) {   // carpet / textile noise
        return base * (0.9 + 0.1 * hash(floor(uv * 60.0)));
    } else if (v_material == 5) {   // metal: a soft highlight
        vec3 r = reflect(normalize(p - eye), n);
        float k = max(dot(r, -light_dir), 0.0);
        k *= k; k *= k;
        return base * (0.85 + 0.35 * k * k);
    } else if (v_material == 6) {   // screen: self-lit
        return base + vec3(0.05);
    } else if (v_material == 7) {   // glass-like
        return base * 1.1;
    }
    return base;
}

void main() {
    vec3 n = normalize(v_normal);
    vec3 base = pattern(v_color, n, v_pos);
    vec3 lit = v_material == 6 ? base : base * v_light;
    out_rgb = vec4(clamp(lit, 0.0, 1.0), 1.0);
    out_depth = dot(v_pos - eye, forward);
    out_instance = v_instance;
    out_class = v_class;
}
"""

ID_VERTEX_SHADER = """
#version 330
uniform mat4 view_proj;
in vec3 in_pos; in float in_instance;
flat out uint v_instance;
void main() { gl_Position = view_proj * vec4(in_pos, 1.0); v_instance = uint(in_instance + 0.5); }
"""

ID_FRAGMENT_SHADER = """
#version 330
flat in uint v_instance;
layout(location = 0) out uint out_instance;
void main() { out_instance = v_instance; }
"""

RENDER_VERSION = 1
"""Version of what ProcRoom renders (scenes, meshes, shaders): raised with every change that alters a rendered frame,
so that datasets rendered by another version are recognised as stale."""

_ATTACHMENT = {"rgb": (0, 4, "f1"), "depth": (1, 1, "f4"), "instance": (2, 1, "u2"), "semantic": (3, 1, "u1")}
_NUMPY = {"f1": np.uint8, "f4": np.float32, "u2": np.uint16, "u1": np.uint8}

POSE_CACHE_SIZE = 1 << 16
"""Camera matrices a renderer keeps, one per pose (an offline graph's scene has a few thousand poses)."""

MAX_FRAME_SIZE_PX = 16384
"""The largest frame the renderer draws: OpenGL's ``GL_MAX_RENDERBUFFER_SIZE`` on Mesa's llvmpipe (a larger
framebuffer cannot be made there)."""
FRAMEBUFFER_BYTES_PER_PX = 15
"""The framebuffer a frame size gets: RGBA8, float32 depth, uint16 instance and uint8 semantic colour attachments,
and a 32-bit depth buffer."""


def frame_bytes(size_px: int, outputs: tuple[str, ...]) -> int:
    """Memory one ``size_px`` x ``size_px`` render of ``outputs`` needs: its framebuffer and the arrays read back."""
    read_back = sum(_ATTACHMENT[name][1] * np.dtype(_NUMPY[_ATTACHMENT[name][2]]).itemsize for name in outputs)
    read_back += 3 if "rgb" in outputs else 0  # rgb is read as RGBA, then copied without alpha
    return size_px * size_px * (FRAMEBUFFER_BYTES_PER_PX + read_back)


def camera_basis(rotation_deg: float, horizon_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors; horizon > 0 looks down, rotation 0 faces +z, 90 faces +x."""
    r, h = np.deg2rad(rotation_deg), np.deg2rad(horizon_deg)
    forward = np.array([np.sin(r) * np.cos(h), -np.sin(h), np.cos(r) * np.cos(h)])
    right = np.array([np.cos(r), 0.0, -np.sin(r)])
    f, q = forward, right  # up = forward x right, written out (np.cross's own products and differences)
    up = np.array([f[1] * q[2] - f[2] * q[1], f[2] * q[0] - f[0] * q[2], f[0] * q[1] - f[1] * q[0]])
    return right, up, forward


def view_projection(eye, rotation_deg, horizon_deg, fov_deg) -> np.ndarray:
    return _view_projection(eye, camera_basis(rotation_deg, horizon_deg), fov_deg)


def _view_projection(eye, basis: tuple[np.ndarray, np.ndarray, np.ndarray], fov_deg: float) -> np.ndarray:
    right, up, forward = basis
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, up, -forward
    view[:3, 3] = -view[:3, :3] @ np.asarray(eye, float)
    f = 1.0 / np.tan(np.deg2rad(fov_deg) / 2)
    proj = np.zeros((4, 4))
    proj[0, 0] = f
    proj[1, 1] = -f  # flip y: read-back rows come out top first
    proj[2, 2] = (FAR_M + NEAR_M) / (NEAR_M - FAR_M)
    proj[2, 3] = 2 * FAR_M * NEAR_M / (NEAR_M - FAR_M)
    proj[3, 2] = -1.0
    return proj @ view


class Renderer:
    """Renders scenes in this process's EGL context (made lazily; a new one after fork)."""

    def __init__(self, fov_deg: float = 90.0, camera_height_m: float = 1.5) -> None:
        self.fov_deg = fov_deg
        self.camera_height_m = camera_height_m
        # moderngl objects (moderngl ships no type information): the context once _setup ran, else None
        self._ctx: Any = None
        self._pid: int | None = None
        self._thread: int | None = None
        self._scene_key: str | None = None
        self._static_key: str | None = None
        self._poses: dict[tuple, tuple[bytes, tuple, tuple]] = {}

    def _setup(self) -> None:
        import os
        import threading

        if self._ctx is not None and self._pid == os.getpid() and self._thread == threading.get_ident():
            return
        import moderngl

        self._moderngl = moderngl
        self._ctx = gl.context()  # per thread: a renderer used from a new thread sets up again in its context
        self._pid = os.getpid()
        self._thread = threading.get_ident()
        self._prog = self._ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
        self._uniforms = {name: self._prog[name] for name in ("view_proj", "eye", "forward")}
        self._id_prog = self._ctx.program(vertex_shader=ID_VERTEX_SHADER, fragment_shader=ID_FRAGMENT_SHADER)
        self._fbos: dict[tuple[int, int], object] = {}
        self._id_fbos: dict[tuple[int, int], object] = {}
        self._vaos: list = []
        self._static_vbo: Any = None
        self._dynamic_vbo: Any = None
        self._scene_key = self._static_key = None

    def _fbo(self, width: int, height: int):
        key = (width, height)
        if key not in self._fbos:
            ctx = self._ctx
            self._fbos[key] = ctx.framebuffer(
                color_attachments=[
                    ctx.renderbuffer(key, 4),
                    ctx.renderbuffer(key, 1, dtype="f4"),
                    ctx.renderbuffer(key, 1, dtype="u2"),
                    ctx.renderbuffer(key, 1, dtype="u1"),
                ],
                depth_attachment=ctx.depth_renderbuffer(key),
            )
        return self._fbos[key]

    def _id_fbo(self, width: int, height: int):
        key = (width, height)
        if key not in self._id_fbos:
            ctx = self._ctx
            self._id_fbos[key] = ctx.framebuffer(
                color_attachments=[ctx.renderbuffer(key, 1, dtype="u2")], depth_attachment=ctx.depth_renderbuffer(key)
            )
        return self._id_fbos[key]

    def _vao(self, vbo):
        return self._ctx.vertex_array(
            self._prog, [(vbo, "3f 3f 3f 1f 1f 1f", "in_pos", "in_normal", "in_color", "in_material", "in_instance", "in_class")]
        )

    def _id_vao(self, vbo):
        return self._ctx.vertex_array(self._id_prog, [(vbo, "3f 12x 12x 4x 1f 4x", "in_pos", "in_instance")])

    def set_scene(self, scene: Scene) -> None:
        """Upload a scene's geometry (the static part only when the floor plan changed)."""
        self._setup()
        if self._scene_key == scene.key:
            return
        if self._static_key != scene.room_id:
            if self._static_vbo is not None:
                self._static_vbo.release()
            self._static_vbo = self._ctx.buffer(np.ascontiguousarray(scene.static_vertices, np.float32).tobytes())
            self._static_vao = self._vao(self._static_vbo)
            self._static_id_vao = self._id_vao(self._static_vbo)
            self._static_key = scene.room_id
            plan = scene.plan
            self._prog["light_dir"].value = tuple(np.asarray(plan.light_dir) / np.linalg.norm(plan.light_dir))
            self._prog["light_color"].value = plan.light_color
            self._prog["ambient"].value = plan.ambient
            self._prog["lamp_pos"].value = (plan.width_m / 2, plan.wall_height_m - 0.1, plan.depth_m / 2)
        if self._dynamic_vbo is not None:
            self._dynamic_vbo.release()
            self._dynamic_vbo = None
        self._dynamic_count = len(scene.dynamic_vertices)
        if self._dynamic_count:
            self._dynamic_vbo = self._ctx.buffer(np.ascontiguousarray(scene.dynamic_vertices, np.float32).tobytes())
            self._dynamic_vao = self._vao(self._dynamic_vbo)
            self._dynamic_id_vao = self._id_vao(self._dynamic_vbo)
        self._scene_key = scene.key
        assert scene.dynamic_vertices.shape[1] == VERTEX_FLOATS

    def render(
        self,
        scene: Scene,
        x_m: float,
        z_m: float,
        rotation_deg: float,
        horizon_deg: float,
        size: tuple[int, int],
        outputs: tuple[str, ...] = ("rgb",),
        eye_offset_m: float = 0.0,
    ) -> dict[str, np.ndarray]:
        """Render the view from an agent pose; ``size`` is (height, width); returns the requested outputs.

        ``eye_offset_m`` shifts the camera along its right vector (the right eye of a stereo pair).
        """
        self.set_scene(scene)
        height, width = size
        fbo = self._fbo(width, height)
        view_proj, eye, forward = self._camera(x_m, z_m, rotation_deg, horizon_deg, eye_offset_m)
        self._uniforms["view_proj"].write(view_proj)
        self._uniforms["eye"].value = eye
        self._uniforms["forward"].value = forward
        fbo.use()
        ctx = self._ctx
        ctx.viewport = (0, 0, width, height)
        ctx.enable(self._moderngl.DEPTH_TEST)
        fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self._static_vao.render()
        if self._dynamic_count:
            self._dynamic_vao.render()
        out = {}
        for name in outputs:
            attachment, comps, dtype = _ATTACHMENT[name]
            buf = bytearray(width * height * comps * np.dtype(_NUMPY[dtype]).itemsize)
            fbo.read_into(buf, components=comps, attachment=attachment, dtype=dtype, alignment=1)
            arr = np.frombuffer(buf, _NUMPY[dtype])
            if name == "rgb":  # read as RGBA (a plain copy in Mesa; RGB is a per-pixel conversion), alpha dropped
                out[name] = cv2.cvtColor(arr.reshape(height, width, 4), cv2.COLOR_RGBA2RGB)
            else:
                out[name] = arr.reshape(height, width)
        return out

    def _camera(self, x_m: float, z_m: float, rotation_deg: float, horizon_deg: float,
                eye_offset_m: float) -> tuple[bytes, tuple, tuple]:
        """The view-projection matrix (float32 bytes, column-major), the eye and the forward vector of a pose,
        computed once per pose (a graph's states repeat)."""
        key = (x_m, z_m, rotation_deg, horizon_deg, eye_offset_m, self.fov_deg, self.camera_height_m)
        camera = self._poses.get(key)
        if camera is None:
            basis = camera_basis(rotation_deg, horizon_deg)
            right, _, forward = basis
            eye = np.array([x_m, self.camera_height_m, z_m]) + eye_offset_m * right
            matrix = _view_projection(eye, basis, self.fov_deg).T.astype("f4").tobytes()
            if len(self._poses) >= POSE_CACHE_SIZE:
                self._poses.clear()
            camera = self._poses[key] = (matrix, tuple(eye), tuple(forward))
        return camera

    def render_instance_batch(self, scene: Scene, poses: list[tuple[float, float, float, float]], size_px: int) -> np.ndarray:
        """Instance-id renders of many views, (len(poses), size, size) uint16.

        Views are drawn side by side into one atlas and read back once per atlas: on a software rasteriser
        the read-back synchronisation, not the drawing, dominates small renders.
        """
        self.set_scene(scene)
        cols, rows = 8, 4
        fbo = self._id_fbo(cols * size_px, rows * size_px)
        out = np.empty((len(poses), size_px, size_px), np.uint16)
        ctx = self._ctx
        for start in range(0, len(poses), cols * rows):
            chunk = poses[start:start + cols * rows]
            fbo.use()
            ctx.enable(self._moderngl.DEPTH_TEST)
            fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            for k, (x, z, rot, hor) in enumerate(chunk):
                # the projection's y flip puts view row 0 at the top of its tile: tile (r, c) is at y = r * size
                r, c = divmod(k, cols)
                ctx.viewport = (c * size_px, r * size_px, size_px, size_px)
                eye = np.array([x, self.camera_height_m, z])
                self._id_prog["view_proj"].write(view_projection(eye, rot, hor, self.fov_deg).T.astype("f4").tobytes())
                self._static_id_vao.render()
                if self._dynamic_count:
                    self._dynamic_id_vao.render()
            buf = bytearray(cols * rows * size_px * size_px * 2)
            fbo.read_into(buf, components=1, attachment=0, dtype="u2", alignment=1)
            atlas = np.frombuffer(buf, np.uint16).reshape(rows * size_px, cols * size_px)
            for k in range(len(chunk)):
                r, c = divmod(k, cols)
                out[start + k] = atlas[r * size_px:(r + 1) * size_px, c * size_px:(c + 1) * size_px]
        ctx.viewport = (0, 0, 1, 1)
        return out
