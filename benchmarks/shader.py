"""The seed kernel (Auerbach 2008) as the fragment shader it was, run on the CPU by Mesa.

``auerbach.frag`` (next to this file) is the kernel of docs/CONVENTIONS.md in GLSL 3.30. It runs
through an EGL context without a display (``moderngl.create_context(standalone=True,
backend="egl")``), which on a machine without a GPU is Mesa's llvmpipe: the shader compiled
by LLVM to SIMD code and run on all cores (``LP_NUM_THREADS``, default: the core count).

The texture is R32F with ``GL_LINEAR`` filtering and ``GL_CLAMP_TO_EDGE``: the same texel
centres and clamp as ``grid_sample(align_corners=False, padding_mode="border")``. Texture
row 0 is image row 0 and ``gl_FragCoord.y = v + 1/2``, so no flip is needed either way.
The angles are passed as ``(cos a, sin a)`` of the torch code's angles, so the "original"
quirk (degrees used as radians) is the same number on both sides.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["FullScreen", "ShaderKernel", "shader_available", "FRAGMENT_SHADER", "VERTEX_SHADER"]

#: the GLSL source of the seed kernel
FRAGMENT_SHADER = Path(__file__).with_name("auerbach.frag")

#: the vertex shader of a full-screen triangle (every shader here draws one)
VERTEX_SHADER = """#version 330
in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }
"""


def shader_available() -> tuple[bool, str]:
    """Whether an EGL context opens here; ``(True, renderer)`` or ``(False, the reason)``."""
    try:
        import moderngl
    except ImportError as err:
        return False, f"moderngl is not installed ({err})"
    try:
        ctx = moderngl.create_context(standalone=True, backend="egl")
    except Exception as err:  # moderngl/glcontext raise bare Exceptions when EGL is missing
        return False, f"no EGL context ({type(err).__name__}: {err})"
    renderer = ctx.info["GL_RENDERER"]
    ctx.release()
    return True, renderer


class FullScreen:
    """An EGL context without a display and the full-screen triangle every shader here draws.

    Args:
        require: the OpenGL version the shaders need (330 = 3.3, 450 = 4.5).

    Attributes:
        ctx: the ``moderngl`` context; renderer: its ``GL_RENDERER`` (llvmpipe on a CPU).
    """

    def __init__(self, require: int = 330) -> None:
        import moderngl

        self._gl = moderngl
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=require)
        self.renderer = self.ctx.info["GL_RENDERER"]
        triangle = np.array([-1.0, -1.0, 3.0, -1.0, -1.0, 3.0], dtype="f4")  # covers the viewport
        self._vbo = self.ctx.buffer(triangle.tobytes())

    def program(self, fragment: Path):
        """The program of ``fragment`` (a GLSL file) on the triangle, and its vertex array."""
        program = self.ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=fragment.read_text())
        return program, self.ctx.vertex_array(program, [(self._vbo, "2f", "pos")])

    def release(self) -> None:
        self.ctx.release()


class ShaderKernel(FullScreen):
    """The seed kernel on one ``H x W`` float32 buffer, drawn as one full-screen triangle.

    Args:
        height, width: buffer size in pixels.
        angles: the four angles as the torch code uses them (radians), e.g. the "original"
            quirk ``(0, 45, 90, 135)``.

    Example (needs EGL)::

        k = ShaderKernel(512, 512, (0.0, 45.0, 90.0, 135.0))
        occ = k.run(buffer)  # (H, W) float32 numpy array
    """

    def __init__(self, height: int, width: int, angles: tuple[float, ...]) -> None:
        super().__init__()
        self.height, self.width = height, width
        self.kernel, self.vao = self.program(FRAGMENT_SHADER)
        self.texture = self.ctx.texture((width, height), 1, dtype="f4")
        self.texture.filter = (self._gl.LINEAR, self._gl.LINEAR)
        self.texture.repeat_x = self.texture.repeat_y = False  # GL_CLAMP_TO_EDGE
        self.target = self.ctx.texture((width, height), 1, dtype="f4")
        self.fbo = self.ctx.framebuffer(color_attachments=[self.target])
        self.kernel["depth_tex"] = 0
        self.kernel["texel"] = (1.0 / width, 1.0 / height)
        self.kernel["dirs"] = [(math.cos(a), math.sin(a)) for a in angles]

    def upload(self, buffer: np.ndarray) -> None:
        """``(H, W)`` buffer -> the R32F texture (row 0 first)."""
        self.texture.write(np.ascontiguousarray(buffer, dtype="f4").tobytes())

    def draw(self) -> None:
        """One frame: every fragment runs the kernel; waits until the GPU (llvmpipe) is done."""
        self.fbo.use()
        self.texture.use(0)
        self.vao.render(self._gl.TRIANGLES)
        self.ctx.finish()

    def read(self) -> np.ndarray:
        """``(H, W)`` float32 occlusion of the last frame."""
        raw = self.fbo.read(components=1, dtype="f4")
        return np.frombuffer(raw, dtype="f4").reshape(self.height, self.width).copy()

    def run(self, buffer: np.ndarray) -> np.ndarray:
        """Upload, draw, read: ``(H, W)`` buffer -> ``(H, W)`` occlusion."""
        self.upload(buffer)
        self.draw()
        return self.read()
