"""``"hemisphere"``'s fused native kernel: every sample of every pixel in one pass of C
(``hemisphere_kernel.c`` on ``point_kernel.h``, built by :mod:`ssao_torch.native`), for the
calls that need no gradient.

It computes what :mod:`ssao_torch.methods.hemisphere` computes before the blur, operation for
operation in float32: the same values up to float rounding
(tests/methods/test_native_kernels.py). It runs where :func:`applies` (hard mode, no autograd
recording, float32 on the CPU, a perspective camera, ``bias``, ``strength`` and ``power``
plain numbers, a view under 2^31 pixels), by default and under ``compile=True``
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
from .point_native import point_applies, point_cameras

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("hemisphere_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _P, _I, _I, _P, ctypes.c_float, _P, _I, _P, _I, _I, _P]

applies = point_applies


def native_visibility(frame: Frame, radius: Tensor, settings, kernel: Tensor, turn: Tensor) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur, or None where the kernel cannot be built
    (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` scene units;
            settings: :class:`~ssao_torch.methods.hemisphere.HemisphereSettings` for which
            :func:`applies` holds; kernel: ``(S, 3)`` its samples; turn: ``(2, H, W)`` the
            cosine and sine of each pixel's turn of its tangent frame.
    """
    b, _, h, w = frame.shape
    turn = turn.to(torch.float32).contiguous()
    depth, points, normals = (t.contiguous() for t in (frame.depth, frame.points, frame.normals))
    cameras = point_cameras(frame)  # (B, 5)
    samples = kernel.to(torch.float32).contiguous()
    params = torch.tensor([float(settings.bias), float(settings.strength), float(settings.power)], dtype=torch.float32)
    radii = radius.to(torch.float32).reshape(b).tolist()
    out = torch.empty((b, 1, h, w), dtype=torch.float32)

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(depth[n, 0]), native.pointer(points[n]), native.pointer(normals[n]),
                native.pointer(turn), h, w, native.pointer(cameras[n]), radii[n], native.pointer(samples),
                samples.shape[0], native.pointer(params), start, stop, native.pointer(out[n, 0]))

    work = b * h * w * samples.shape[0]
    return out if native.run(_SOURCE, "hemisphere_rows", _ARGTYPES, h, b, args, work) else None
