"""``"sao"``'s fused native kernel: every spiral tap of every pixel in one pass of C
(``sao_kernel.c`` on ``point_kernel.h``, built by :mod:`ssao_torch.native`), for the calls that
need no gradient.

It computes what :mod:`ssao_torch.methods.sao` computes before the blur (without the point
pyramid), operation for operation in float32: the same values up to float rounding
(tests/methods/test_native_kernels.py). It runs where :func:`applies` (hard mode, no autograd
recording, float32 on the CPU, a perspective camera, no ``mip``, every setting a plain
number, a view under 2^31 pixels), by default and under ``compile=True``
(:func:`ssao_torch.native.wanted`); elsewhere, or where no C compiler is found, the method
runs its tensor code.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..frame import Frame
from ..ops import Ops
from .point_native import point_applies

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("sao_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _P, _P, _I, _I, ctypes.c_float, _P, _I, _I, _P]


def applies(frame: Frame, radius: Tensor, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module)."""
    return not settings.mip and point_applies(frame, radius, settings, ops)


def native_visibility(frame: Frame, radius: Tensor, settings, radius_px: Tensor, rotation: Tensor) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur, or None where the kernel cannot be built
    (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` scene units;
            settings: :class:`~ssao_torch.methods.sao.SAOSettings` for which :func:`applies`
            holds; radius_px: ``(B, 1, H, W)`` the radius in pixels; rotation: ``(H, W)`` the
            spiral's per-pixel angle.
    """
    b, _, h, w = frame.shape
    points, normals, depth = (t.contiguous() for t in (frame.points, frame.normals, frame.depth))
    radius_px, rotation = radius_px.to(torch.float32).contiguous(), rotation.to(torch.float32).contiguous()
    radii = radius.to(torch.float32).reshape(b)
    out = torch.empty((b, 1, h, w), dtype=torch.float32)

    # per view: samples, turns, bias, eps R^2 (the tensor code's, in float32), 2 sigma / s, power
    params = torch.stack([torch.tensor([settings.samples, settings.turns, float(settings.bias),
                                        float(settings.epsilon * (r * r)),
                                        2.0 * float(settings.intensity) / settings.samples, float(settings.power)],
                                       dtype=torch.float32) for r in radii])  # (B, 6)

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(points[n]), native.pointer(normals[n]), native.pointer(depth[n, 0]),
                native.pointer(radius_px[n, 0]), native.pointer(rotation), h, w, float(radii[n]),
                native.pointer(params[n]), start, stop, native.pointer(out[n, 0]))

    work = b * h * w * settings.samples
    return out if native.run(_SOURCE, "sao_rows", _ARGTYPES, h, b, args, work) else None
