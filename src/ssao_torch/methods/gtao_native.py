"""``"gtao"``'s fused native kernel: the whole per-pixel loop over slices and taps in one
pass of C (``gtao_kernel.c``, built by :mod:`ssao_torch.native`), for the calls that need
no gradient.

The tensor code (:mod:`ssao_torch.methods.gtao`) streams every tap through dozens of eager
operations, each a pass over a tap-sized tensor; the kernel keeps a pixel's slice in
registers and reads the depth buffer once per tap, as an engine's shader does
(docs/BENCHMARKS.md, rows 3 and 8, time both). It computes what the tensor code computes
before the blur, operation for operation in float32: the same values up to float rounding
(tests/methods/test_gtao_native.py).

It runs under ``compile=True`` (:func:`ssao_torch.sampling.get_compile`) where
:func:`applies`: hard mode, no autograd recording, float32 on the CPU, a perspective
camera, the default taps (``solid_behind`` off, no ``mip``) and every setting a plain
number. Elsewhere, or where no C compiler is found (a warning, once), the method runs its
tensor code, compiled by ``torch.compile``.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..frame import Frame
from ..noise import interleaved_gradient_noise
from ..ops import Ops
from ..settings import setting_tensors
from .taps import step_jitter

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("gtao_kernel.c")


def _declare(library: ctypes.CDLL) -> None:
    p, i = ctypes.c_void_p, ctypes.c_int
    library.gtao_rows.argtypes = [p, p, p, p, p, i, i, p, ctypes.c_float, p, i, i, i, i, i, p]
    library.gtao_rows.restype = ctypes.c_int


def applies(frame: Frame, radius: Tensor, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module): hard mode, nothing
    recorded by autograd, float32 CPU tensors, a perspective camera, ``solid_behind`` and
    ``mip`` off, and no setting given as a tensor or a per-pixel map."""
    if ops.soft or frame.orthographic or settings.solid_behind or settings.mip:
        return False
    if frame.depth.dtype != torch.float32 or frame.depth.device.type != "cpu" or frame.normals is None:
        return False
    if setting_tensors(settings):  # a learnable setting given as a tensor (or a per-pixel map)
        return False
    inputs = (frame.depth, frame.points, frame.normals, frame.K, radius)
    return not (torch.is_grad_enabled() and any(t.requires_grad for t in inputs))


def native_visibility(frame: Frame, radius: Tensor, settings) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur (1 on background pixels), or None where the
    kernel cannot be built (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` world
            radius (scene units); settings: :class:`~ssao_torch.methods.gtao.GTAOSettings`
            for which :func:`applies` holds.
    """
    library = native.load(_SOURCE, _declare)
    if library is None:
        return None
    b, _, h, w = frame.shape
    sampling = settings.sampling
    c = float(settings.thin_occluder_compensation)
    params = torch.tensor([*native.layout_params(sampling, h, w), float(settings.falloff), float(settings.intensity),
                           2.0 * c + c * c, 1.0 - 16.0 * torch.finfo(torch.float32).eps], dtype=torch.float32)
    xi = interleaved_gradient_noise(h, w, seed=sampling.seed, dtype=torch.float32).contiguous()  # (1, H, W)
    jitter = step_jitter(frame, sampling).contiguous()  # (1, H, W)
    tap = torch.stack((frame.depth[:, 0], frame.valid[:, 0].to(torch.float32)), dim=-1).contiguous()  # (B, H, W, 2)
    points, normals = frame.points.contiguous(), frame.normals.contiguous()
    cameras = torch.cat((frame.k_inv.reshape(b, 9), frame.K[:, 0, 0:2], frame.K[:, 1, 1:2]), dim=1)
    cameras = cameras.to(torch.float32).contiguous()  # (B, 12): K^-1 row-major, fx, skew, fy
    out = torch.empty_like(frame.depth)
    radii = radius.to(torch.float32).reshape(b).tolist()
    for n in range(b):
        args = (native.pointer(tap[n]), native.pointer(points[n]),
                native.pointer(normals[n]), native.pointer(xi), native.pointer(jitter), h, w,
                native.pointer(cameras[n]), radii[n], native.pointer(params), sampling.slice_count,
                sampling.step_count, int(sampling.nearest_texel))

        def rows(start: int, stop: int, args=args, n=n) -> None:
            if library.gtao_rows(*args, start, stop, native.pointer(out[n])) != 0:
                raise MemoryError(f"gtao's native kernel could not allocate {w} floats per row")

        native.parallel_rows(h, rows)
    return out
