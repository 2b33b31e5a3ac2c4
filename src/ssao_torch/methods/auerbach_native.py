"""``"auerbach"``'s fused native kernel: every tap of every pixel in one pass of C
(``auerbach_kernel.c``, built by :mod:`ssao_torch.native`), for the calls that need no
gradient.

It computes what :mod:`ssao_torch.methods.auerbach` computes before the blur (with
``radius``: the per-pixel scaled offsets; without: the 2008 shader's pixel radii), and the
raw occlusion of :func:`ssao_torch.auerbach_occlusion`, operation for operation in float32:
the same values up to float rounding (tests/methods/test_native_kernels.py). It runs where
:func:`applies` (hard mode, no autograd recording, float32 on the CPU, ``strength`` a plain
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
from ..settings import setting_tensors

__all__ = ["applies", "native_occlusion", "native_visibility"]

_SOURCE = Path(__file__).with_name("auerbach_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _I, _I, ctypes.c_float, _I, _I, _I, _P]


def applies(frame: Frame, radius: Tensor | None, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module)."""
    if ops.soft or setting_tensors(settings):
        return False
    h, w = frame.shape[2:]
    return native.accepts(frame.depth, frame.pixels_per_unit, radius, pixels=h * w)


def native_visibility(frame: Frame, settings, scale: Tensor | None, unit: Tensor) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur, or None where the kernel cannot be built
    (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU); settings:
            :class:`~ssao_torch.methods.auerbach.AuerbachSettings` for which :func:`applies`
            holds; scale: ``(B, 1, H, W)`` each pixel's offset factor, or None (the 2008
            shader's pixel radii); unit: ``(16, 2)`` the offsets per pixel of jitter.
    """
    return _run(frame.depth, scale, unit, float(settings.strength), raw=False)


def native_occlusion(buffer: Tensor, unit: Tensor) -> Tensor | None:
    """``(B, 1, H, W)`` the raw accumulated occlusion of the 2008 kernel at its own pixel
    radii (:func:`~ssao_torch.methods.auerbach.depth_ratio_occlusion` in hard mode), or None
    where the kernel cannot be built.

    Args:
        buffer: ``(B, 1, H, W)`` float32 stored depth, finite and > 0 (background filled),
            nothing recorded by autograd; unit: ``(16, 2)`` the offsets per pixel of jitter.
    """
    return _run(buffer, None, unit, 0.0, raw=True)


def _run(depth: Tensor, scale: Tensor | None, unit: Tensor, strength: float, raw: bool) -> Tensor | None:
    """The kernel over ``(B, 1, H, W)`` depth: visibility, or the raw occlusion (``raw``)."""
    b, _, h, w = depth.shape
    depth = depth.contiguous()
    scale = torch.ones(()) if scale is None else scale
    scale = scale.to(torch.float32).expand(b, 1, h, w).contiguous()
    unit = unit.to(torch.float32).contiguous()
    out = torch.empty((b, 1, h, w), dtype=torch.float32)

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(depth[n, 0]), native.pointer(scale[n, 0]), native.pointer(unit), h, w, strength,
                int(raw), start, stop, native.pointer(out[n, 0]))

    return out if native.run(_SOURCE, "auerbach_rows", _ARGTYPES, h, b, args, b * h * w * 16) else None
