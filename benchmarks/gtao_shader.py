"""``"gtao"`` at its defaults as GLSL fragment shaders, run on the CPU by Mesa, next to the torch method.

``gtao.frag`` (next to this file) ports the method's slices and taps; ``gtao_denoise.frag``
its depth-aware blur and the common tail (clamp, 1 on background). They run as three
full-screen draws through an EGL context without a display, as :mod:`benchmarks.shader`
runs the seed kernel: on a machine without a GPU, Mesa's llvmpipe (LLVM's SIMD code on all
cores, ``LP_NUM_THREADS``).

What the shaders take is what ``ssao_torch.api.prepare`` builds before the method runs (the
filled depth and foreground mask, the view-space points, the normals reconstructed from
depth, ``K^-1``, the radius in the library's internal unit): uploading those is not timed,
the three draws are (:meth:`GTAOShader.draw`). The torch call it is compared with does all
of it, normal reconstruction included; :func:`torch_parts` times the parts the shader does
not port, so that a report can state both.

Run ``python -m benchmarks.gtao_shader`` for the agreement at 256 x 192 and the times at
512 x 512 and 1024 x 1024 (a small table; docs/BENCHMARKS.md's "gtao against its GLSL
port" section is the same measurement, written by ``python -m benchmarks``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ssao_torch import ssao
from ssao_torch.api import prepare
from ssao_torch.methods.gtao import GTAOSettings
from ssao_torch.noise import _hash32

from .shader import VERTEX_SHADER, shader_available

__all__ = ["GTAOShader", "gtao_inputs", "agreement", "torch_parts", "GTAO_SHADER", "DENOISE_SHADER"]

#: the GLSL sources: the method's pass and the blur's
GTAO_SHADER = Path(__file__).with_name("gtao.frag")
DENOISE_SHADER = Path(__file__).with_name("gtao_denoise.frag")

_GOLDEN = 0.6180339887498949  # taps.py's R1 step
_IGN_SHIFT = 5.588238  # noise.py's interleaved gradient noise seed offset per unit


@dataclass(frozen=True)
class GTAOInputs:
    """What the shaders read, as float32 numpy arrays (row 0 = image row 0).

    Attributes:
        taps: ``(H, W, 2)`` filled depth and foreground mask (the method's tap image).
        points: ``(H, W, 4)`` view-space point and foreground mask.
        normals: ``(H, W, 3)`` unit normals facing the camera.
        k_inv: ``(3, 3)`` inverse intrinsics; focal: ``(fx, skew, fy)``; radius: the world
            radius, all in the library's internal unit.
        denoise: the blur radius (pixels) of the settings.
    """

    taps: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    k_inv: np.ndarray
    focal: tuple[float, float, float]
    radius: float
    denoise: int


def gtao_inputs(depth: torch.Tensor, K: torch.Tensor, radius: float) -> GTAOInputs:
    """The shaders' inputs for ``ssao(depth, K, method="gtao", radius=radius)``.

    Args:
        depth: ``(1, 1, H, W)`` float32 linear depth (background <= 0); K: ``(3, 3)``;
        radius: world radius in scene units.
    """
    call = prepare(depth, K, method="gtao", radius=radius)
    frame, settings = call.frame, call.settings  # the defaults, which the shader hard-codes
    mask = frame.valid[0, 0].to(torch.float32)
    depth_hw = frame.depth[0, 0]
    taps = torch.stack((depth_hw, mask), dim=-1)
    points = torch.cat((frame.points[0].permute(1, 2, 0), mask.unsqueeze(-1)), dim=-1)
    K3 = frame.K[0]
    return GTAOInputs(taps=taps.numpy(), points=points.contiguous().numpy(),
                      normals=frame.normals[0].permute(1, 2, 0).contiguous().numpy(),
                      k_inv=frame.k_inv[0].numpy(), focal=(float(K3[0, 0]), float(K3[0, 1]), float(K3[1, 1])),
                      radius=float(call.radius[0]), denoise=settings.denoise)


def _spatial(radius: int) -> list[float]:
    """The blur's Gaussian weights of offsets ``-radius..radius``, as denoise.py makes them (float32)."""
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float32)
    return torch.exp(-0.5 * (offsets / max(radius / 2.0, 0.5)) ** 2).tolist()


class GTAOShader:
    """``"gtao"``'s default on one ``H x W`` view: the method's pass and the blur's two.

    Args:
        height, width: image size in pixels.

    Example (needs EGL)::

        shader = GTAOShader(192, 256)
        vis = shader.run(gtao_inputs(depth, K, radius))  # (H, W) float32 numpy array
    """

    def __init__(self, height: int, width: int) -> None:
        import moderngl

        self._gl = moderngl
        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=450)
        self.renderer = self.ctx.info["GL_RENDERER"]
        self.height, self.width = height, width
        self.gtao = self.ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=GTAO_SHADER.read_text())
        self.blur = self.ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=DENOISE_SHADER.read_text())
        triangle = np.array([-1.0, -1.0, 3.0, -1.0, -1.0, 3.0], dtype="f4")  # covers the viewport
        self.vbo = self.ctx.buffer(triangle.tobytes())
        self.vaos = [self.ctx.vertex_array(p, [(self.vbo, "2f", "pos")]) for p in (self.gtao, self.blur)]
        size = (width, height)
        self.textures = {name: self.ctx.texture(size, n, dtype="f4") for name, n in (("taps", 2), ("points", 4),
                                                                                    ("normals", 3))}
        for tex in self.textures.values():  # read by texelFetch only
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.targets = [self.ctx.texture(size, 1, dtype="f4") for _ in range(2)]
        for tex in self.targets:
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.fbos = [self.ctx.framebuffer(color_attachments=[t]) for t in self.targets]
        self.gtao["tap_tex"], self.gtao["point_tex"], self.gtao["normal_tex"] = 0, 1, 2
        self.gtao["max_px"] = 0.5 * max(height, width)
        self.gtao["pi_over_slices"] = math.pi / 8
        self.gtao["golden"] = _GOLDEN
        seed = GTAOSettings().seed
        self.gtao["seed_key"] = int(_hash32(torch.tensor(seed * 0x9E3779B1, dtype=torch.int64)))
        self.gtao["ign_shift"] = (_IGN_SHIFT * (seed % 4096), _IGN_SHIFT * (seed // 4096 % 4096))
        self.blur["value_tex"], self.blur["point_tex"] = 3, 1
        self.blur["sigma"] = 0.02
        self.denoise = 0

    def upload(self, inputs: GTAOInputs) -> None:
        """The inputs -> the textures and uniforms (row 0 first)."""
        for name in self.textures:
            self.textures[name].write(np.ascontiguousarray(getattr(inputs, name), dtype="f4").tobytes())
        self.gtao["k_inv"] = tuple(float(x) for x in inputs.k_inv.T.reshape(-1))  # column-major
        self.gtao["focal"] = inputs.focal
        self.gtao["radius"] = inputs.radius
        self.denoise = inputs.denoise
        if inputs.denoise:
            self.blur["spatial"] = _spatial(inputs.denoise)

    def draw(self) -> None:
        """One frame: the method's pass into target 0, then the blur along rows into target 1
        and along columns back into target 0; waits until llvmpipe is done."""
        for unit, tex in enumerate(self.textures.values()):
            tex.use(unit)
        self.fbos[0].use()
        self.vaos[0].render(self._gl.TRIANGLES)
        if self.denoise:
            for axis, source, target in (((1, 0), 0, 1), ((0, 1), 1, 0)):
                self.targets[source].use(3)
                self.blur["axis"] = axis
                self.blur["finish"] = int(target == 0)
                self.fbos[target].use()
                self.vaos[1].render(self._gl.TRIANGLES)
        self.ctx.finish()

    def read(self) -> np.ndarray:
        """``(H, W)`` float32 visibility of the last frame."""
        raw = self.fbos[0].read(components=1, dtype="f4")
        return np.frombuffer(raw, dtype="f4").reshape(self.height, self.width).copy()

    def run(self, inputs: GTAOInputs) -> np.ndarray:
        """Upload, draw, read: the inputs -> ``(H, W)`` visibility."""
        self.upload(inputs)
        self.draw()
        return self.read()

    def release(self) -> None:
        self.ctx.release()
