"""Method ``"learned"``'s per-sample features by a native kernel (``learned_kernel.c``, built by
:mod:`ssao_torch.native`), for the calls that need no gradient.

It computes what :func:`ssao_torch.methods.learned.learned_features` computes for its kernel's
samples (the frame of each normal, each sample's point, its projection and bilinear depth
read, the three ``tanh`` features), operation for operation in float32, in one pass over each
row instead of a dozen sample-sized temporaries: the same features to float rounding
(tests/methods/test_native_kernels.py). It runs where :func:`applies` (float32 CPU tensors
that autograd does not record, a perspective camera, a view under 2^31 pixels), by default
and under ``compile=True`` (:func:`ssao_torch.native.wanted`); elsewhere, or where no C
compiler is found, the tensor code runs.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..frame import Frame
from .point_native import point_cameras

__all__ = ["applies", "native_taps"]

_SOURCE = Path(__file__).with_name("learned_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _I, _I, _P, ctypes.c_float, _P, _I, _I, _I, _I, _I, _P]


def applies(frame: Frame, radius: Tensor) -> bool:
    """Whether the kernel computes this call's features (see the module)."""
    h, w = frame.shape[2:]
    return not frame.orthographic and native.accepts(frame.depth, frame.points, frame.normals, frame.K, radius,
                                                     pixels=h * w)


def native_taps(frame: Frame, radius: Tensor, kernel: Tensor, rows: tuple[int, int]) -> Tensor | None:
    """``(B, 3 S, h, W)`` the per-sample features of rows ``[start, stop)``, sample-major, or
    None where the kernel cannot be built (the caller then runs the tensor code).

    Args:
        frame: the validated views, with normals, for which :func:`applies` holds; radius:
            ``(B,)`` scene units; kernel: ``(S, 3)`` the samples; rows: ``(start, stop)``.
    """
    b, _, h, w = frame.shape
    start, stop = rows
    depth, points, normals = (t.contiguous() for t in (frame.depth, frame.points, frame.normals))
    cameras = point_cameras(frame)  # (B, 5)
    samples = kernel.to(torch.float32).contiguous()
    radii = radius.to(torch.float32).reshape(b).tolist()
    out = torch.empty((b, 3 * samples.shape[0], stop - start, w), dtype=torch.float32)

    def args(n: int, r0: int, r1: int) -> tuple:  # rows [start + r0, start + r1), written in place
        return (native.pointer(depth[n, 0]), native.pointer(points[n]), native.pointer(normals[n]), h, w,
                native.pointer(cameras[n]), radii[n], native.pointer(samples), samples.shape[0], start + r0,
                start + r1, start, stop - start, native.pointer(out[n]))

    work = b * (stop - start) * w * samples.shape[0]
    return out if native.run(_SOURCE, "learned_taps_rows", _ARGTYPES, stop - start, b, args, work) else None
