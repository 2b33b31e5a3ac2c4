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
of it, normal reconstruction included; :func:`compare` also times the parts the shader does
not port (:attr:`Comparison.prepare_s`), so that a report can state both.

Run ``python -m benchmarks.gtao_shader`` for the agreement at 256 x 192 and the times at
512 x 512 and 1024 x 1024 (a small table; docs/BENCHMARKS.md's "gtao against its GLSL
port" section is the same measurement, written by ``python -m benchmarks``).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ssao_torch import ssao
from ssao_torch.api import prepare
from ssao_torch.methods.gtao import GTAOSettings

from .shader import FullScreen, shader_available
from .suite import interleaved_medians

__all__ = ["GTAOShader", "GTAOInputs", "gtao_inputs", "compare", "Comparison", "GTAO_SHADER", "DENOISE_SHADER"]

#: the GLSL sources: the method's pass and the blur's
GTAO_SHADER = Path(__file__).with_name("gtao.frag")
DENOISE_SHADER = Path(__file__).with_name("gtao_denoise.frag")

_GOLDEN = 0.6180339887498949  # taps.py's R1 step
_IGN_SHIFT = 5.588238  # noise.py's interleaved gradient noise seed offset per unit
_BLUR_RADIUS = 2  # gtao_denoise.frag's RADIUS: gtao's default denoise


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
    if depth.dim() != 4 or depth.shape[:2] != (1, 1):
        raise ValueError(f"depth must have shape (1, 1, H, W), got {tuple(depth.shape)}")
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


class GTAOShader(FullScreen):
    """``"gtao"``'s default on one ``H x W`` view: the method's pass and the blur's two.

    Args:
        height, width: image size in pixels.

    Example (needs EGL)::

        shader = GTAOShader(192, 256)
        vis = shader.run(gtao_inputs(depth, K, radius))  # (H, W) float32 numpy array
    """

    def __init__(self, height: int, width: int) -> None:
        super().__init__(require=450)
        moderngl = self._gl
        self.height, self.width = height, width
        (self.gtao, gtao_vao), (self.blur, blur_vao) = self.program(GTAO_SHADER), self.program(DENOISE_SHADER)
        self.vaos = [gtao_vao, blur_vao]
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
        self.gtao["seed_word"] = (seed * 0x9E3779B1) & 0xFFFFFFFF  # pixel_noise's key, before its hash
        self.gtao["ign_shift"] = (_IGN_SHIFT * (seed % 4096), _IGN_SHIFT * (seed // 4096 % 4096))
        self.blur["value_tex"], self.blur["point_tex"] = 3, 1
        self.blur["sigma"] = 0.02  # depth_aware_blur's default depth_sigma

    def upload(self, inputs: GTAOInputs) -> None:
        """The inputs -> the textures and uniforms (row 0 first).

        Raises:
            ValueError: inputs of another size, or a blur radius other than the shader's 2.
        """
        if inputs.taps.shape[:2] != (self.height, self.width):
            raise ValueError(f"inputs must be {self.height}x{self.width} (H x W), got "
                             f"{inputs.taps.shape[0]}x{inputs.taps.shape[1]}")
        if inputs.denoise != _BLUR_RADIUS:
            raise ValueError(f"the blur shader's radius is {_BLUR_RADIUS} pixels, got denoise={inputs.denoise}")
        for name in self.textures:
            self.textures[name].write(np.ascontiguousarray(getattr(inputs, name), dtype="f4").tobytes())
        self.gtao["k_inv"] = tuple(float(x) for x in inputs.k_inv.T.reshape(-1))  # column-major
        self.gtao["focal"] = inputs.focal
        self.gtao["radius"] = inputs.radius
        self.blur["spatial"] = _spatial(inputs.denoise)

    def draw(self) -> None:
        """One frame: the method's pass into target 0, then the blur along rows into target 1
        and along columns back into target 0; waits until llvmpipe is done."""
        for unit, tex in enumerate(self.textures.values()):
            tex.use(unit)
        self.fbos[0].use()
        self.vaos[0].render(self._gl.TRIANGLES)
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


def _torch_gtao(depth: torch.Tensor, K: torch.Tensor, radius: float, compiled: bool) -> torch.Tensor:
    """``ssao(depth, K, method="gtao", radius=radius)``: fused (``compiled``: gtao's native
    kernel, the default path) or its tensor code (eager, native kernels off)."""
    from ssao_torch import native

    with native.using(compiled):
        return ssao(depth, K, method="gtao", radius=radius)


@dataclass(frozen=True)
class Comparison:
    """One size of :func:`compare`: times in seconds (medians), agreement of the outputs.

    Attributes:
        size: ``(H, W)``; shader_s: the three draws, ``glFinish`` included; eager_s: the
            torch call by gtao's tensor code (eager, native kernels off); prepare_s:
            ``ssao_torch.api.prepare`` alone (checks, background fill, points, normal
            reconstruction: what the shader is given);
        compiled_s: the call by gtao's native kernel, the default path (None when not
            timed); compile_s: its first call, the kernel's build included unless cached;
        flipped: fraction of pixels where torch (the worse of eager and compiled) and the
            shader differ by more than 1e-3; max_diff: the largest difference anywhere.
    """

    size: tuple[int, int]
    shader_s: float
    eager_s: float
    prepare_s: float
    compiled_s: float | None
    compile_s: float
    flipped: float
    max_diff: float


def compare(height: int, width: int, scene_name: str = "stairs", repeats: int = 3, timed: bool = True) -> Comparison:
    """The shader against ``ssao(..., method="gtao")`` (float32, hard) on a built-in scene's view.

    Args:
        height, width: image size; scene_name: a name of ``ssao_torch.truth.scenes.SCENES``;
        repeats: timed runs of each (medians), after one warm-up; timed: False checks the
            agreement only (the times are then 0).
    """
    from ssao_torch.truth.scenes import load_scene, scene_views

    scene = load_scene(scene_name)
    depth, K, _ = scene_views(scene, height, width)
    radius = scene.radius
    shader = GTAOShader(height, width)
    inputs = gtao_inputs(depth, K, radius)
    try:
        out = torch.from_numpy(shader.run(inputs))
        with torch.no_grad():
            outs = [_torch_gtao(depth, K, radius, False)[0, 0]]
            times = [0.0, 0.0, 0.0]
            if timed:
                times = interleaved_medians([shader.draw, lambda: _torch_gtao(depth, K, radius, False),
                                      lambda: prepare(depth, K, method="gtao", radius=radius)], repeats)
            compiled_s = None
            start = time.perf_counter()
            outs.append(_torch_gtao(depth, K, radius, True)[0, 0])
            compile_s = time.perf_counter() - start
            if timed:
                compiled_s, _ = interleaved_medians([lambda: _torch_gtao(depth, K, radius, True), shader.draw], repeats)
    finally:
        shader.release()
    diffs = [(o - out).abs() for o in outs]
    return Comparison(size=(height, width), shader_s=times[0], eager_s=times[1], prepare_s=times[2],
                      compiled_s=compiled_s, compile_s=compile_s,
                      flipped=max(float((d > 1e-3).float().mean()) for d in diffs),
                      max_diff=max(float(d.max()) for d in diffs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (medians)")
    parser.add_argument("--scene", default="stairs", help="built-in scene of the views")
    parser.add_argument("--sizes", default="512x512,1024x1024", help="WxH,... of the timings")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    ok, renderer = shader_available()
    if not ok:
        raise SystemExit(f"the GLSL port cannot run here: {renderer}")
    check = compare(192, 256, args.scene, timed=False)
    print(f"{renderer}; torch {torch.__version__}, {torch.get_num_threads()} threads; scene {args.scene}")
    print(f"agreement at 256x192: {check.flipped:.2e} of pixels differ by > 1e-3, max difference {check.max_diff:.1e}")
    print("| size | shader ms | torch tensor code ms | tensor code / shader | torch prepare ms | native ms | native / shader "
          "| pixels differing > 1e-3 | max diff |")
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        c = compare(h, w, args.scene, args.repeats)
        compiled = ("-", "-") if c.compiled_s is None else (f"{1e3 * c.compiled_s:.1f}", f"{c.compiled_s / c.shader_s:.2f}")
        print(f"| {w}x{h} | {1e3 * c.shader_s:.1f} | {1e3 * c.eager_s:.1f} | {c.eager_s / c.shader_s:.2f} "
              f"| {1e3 * c.prepare_s:.1f} | {compiled[0]} | {compiled[1]} | {c.flipped:.2e} | {c.max_diff:.1e} |")


if __name__ == "__main__":
    main()
