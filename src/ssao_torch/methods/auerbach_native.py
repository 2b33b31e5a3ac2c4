"""``"auerbach"``'s fused native kernel, with a world radius: every tap of every pixel in one
pass of C (``auerbach_kernel.c``, built by :mod:`ssao_torch.native`), for the calls that need
no gradient.

It computes what :mod:`ssao_torch.methods.auerbach` computes before the blur (with
``radius``: the per-pixel scaled offsets), operation for operation in float32: the same values
up to float rounding (tests/methods/test_native_kernels.py). It runs where :func:`applies`
(hard mode, no autograd recording, float32 on the CPU, a radius, ``strength`` a plain number,
a view under 2^31 pixels), by default and under ``compile=True``
(:func:`ssao_torch.native.wanted`); elsewhere, or where no C compiler is found, the method
runs its tensor code. Without a radius (the 2008 shader's own pixel radii) the phase-plane
path of the tensor code runs.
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

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("auerbach_kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _I, _I, ctypes.c_float, _I, _I, _P]


def applies(frame: Frame, radius: Tensor | None, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module)."""
    if radius is None or ops.soft or setting_tensors(settings):
        return False
    h, w = frame.shape[2:]
    return native.accepts(frame.depth, frame.pixels_per_unit, radius, pixels=h * w)


def native_visibility(frame: Frame, settings, scale: Tensor, unit: Tensor) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur, or None where the kernel cannot be built
    (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU); settings:
            :class:`~ssao_torch.methods.auerbach.AuerbachSettings` for which :func:`applies`
            holds; scale: ``(B, 1, H, W)`` each pixel's offset factor; unit: ``(16, 2)`` the
            offsets per pixel of jitter.
    """
    b, _, h, w = frame.shape
    depth, scale = frame.depth.contiguous(), scale.to(torch.float32).expand(b, 1, h, w).contiguous()
    unit = unit.to(torch.float32).contiguous()
    strength = float(settings.strength)
    out = torch.empty((b, 1, h, w), dtype=torch.float32)

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(depth[n, 0]), native.pointer(scale[n, 0]), native.pointer(unit), h, w, strength,
                start, stop, native.pointer(out[n, 0]))

    return out if native.run(_SOURCE, "auerbach_rows", _ARGTYPES, h, b, args, b * h * w * 16) else None
