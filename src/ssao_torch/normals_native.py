"""Normals reconstructed from depth by a native kernel (``normals_kernel.c``, built by
:mod:`ssao_torch.native`), for the calls that need no gradient.

It computes what :func:`ssao_torch.camera.normals_from_depth` computes (with a background
mask and a far point), operation for operation in float32, in one pass over each row
instead of a dozen full-frame temporaries: the same normals to float rounding
(tests/test_normals_native.py). It runs where :func:`applies` (float32 CPU tensors that
autograd does not record, a view under 2^31 pixels), by default and under
``compile=True`` (:func:`ssao_torch.native.wanted`); elsewhere, or where no C compiler is
found, the tensor code runs.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from . import native

__all__ = ["applies", "native_normals"]

_SOURCE = Path(__file__).with_name("normals_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _I, _I, ctypes.c_float, _I, _I, _I, _P]


def applies(points: Tensor, valid: Tensor) -> bool:
    """Whether the kernel computes these normals: float32 CPU tensors, nothing recorded by
    autograd, a view under 2^31 pixels (:func:`ssao_torch.native.accepts`)."""
    return native.accepts(points, pixels=points.shape[2] * points.shape[3])


def native_normals(points: Tensor, valid: Tensor, orthographic: bool, far: Tensor) -> Tensor | None:
    """``(B, 3, H, W)`` unit normals of ``normals_from_depth(points, valid, orthographic=...,
    far=far)``, or None where the kernel cannot be built (the caller then runs the tensor code).

    Args:
        points: ``(B, 3, H, W)`` view-space positions (finite), for which :func:`applies`
            holds; valid: ``(B, 1, H, W)`` bool; far: the scalar tensor background points
            are moved to.
    """
    b, _, h, w = points.shape
    points = points.contiguous()
    mask = valid[:, 0].to(torch.int32).contiguous()  # (B, H, W): 1 on the foreground
    out = torch.empty((b, 3, h, w), dtype=torch.float32)
    distance = float(far)

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(points[n]), native.pointer(mask[n]), h, w, distance, int(orthographic), start, stop,
                native.pointer(out[n]))

    # work: one unit per pixel, a pixel's normal costing about one tap
    return out if native.run(_SOURCE, "normals_rows", _ARGTYPES, h, b, args, work=b * h * w) else None
