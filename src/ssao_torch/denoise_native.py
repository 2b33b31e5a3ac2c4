"""The depth-aware blur by a native kernel (``denoise_kernel.c``, built by
:mod:`ssao_torch.native`), for the calls that need no gradient.

It computes what :func:`ssao_torch.denoise.depth_aware_blur` computes, each 1-D pass one
loop over a row's pixels per tap in float32 instead of a dozen tensor operations per tap:
the same values within a few float roundings (tests/test_denoise_native.py). It runs where
:func:`applies` (float32 CPU tensors that autograd does not record, a view under 2^31
pixels), by default and under ``compile=True`` (:func:`ssao_torch.native.wanted`);
elsewhere, or where no C compiler is found, the tensor code runs.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from . import native

__all__ = ["applies", "native_blur"]

_SOURCE = Path(__file__).with_name("denoise_kernel.c")
_P, _I, _F = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
_ARGTYPES = [_P, _I, _P, _P, _I, _I, _I, _P, _F, _I, _I, _I, _P]


def applies(values: Tensor, depth: Tensor) -> bool:
    """Whether the kernel blurs these tensors: float32 CPU tensors, nothing recorded by
    autograd, a view under 2^31 pixels (:func:`ssao_torch.native.accepts`)."""
    return native.accepts(values, depth, pixels=depth.shape[2] * depth.shape[3])


def native_blur(values: Tensor, depth: Tensor, valid: Tensor, radius: int, sigma: float,
                spatial: list[float]) -> Tensor | None:
    """``(B, C, H, W)`` values blurred along rows, then along columns, or None where the
    kernel cannot be built (the caller then runs the tensor code).

    Args:
        values: ``(B, C, H, W)``; depth: ``(B, 1, H, W)`` finite, > 0 on the foreground;
            valid: ``(B, 1, H, W)`` bool (:func:`applies` holds for values and depth);
            radius: pixels, >= 1; sigma: the relative depth difference of weight
            ``exp(-1/2)``; spatial: the ``2 radius + 1`` spatial weights.
    """
    b, c, h, w = values.shape
    values, depth = values.contiguous(), depth.contiguous()
    mask = valid.to(torch.float32).contiguous()  # (B, 1, H, W): 1.0 on the foreground
    weights = torch.tensor(spatial, dtype=torch.float32)
    across, out = torch.empty_like(values), torch.empty_like(values)
    work = b * h * w * c * (2 * radius + 1)  # taps times pixels, per pass

    def blurred(source: Tensor, target: Tensor, columns: int) -> bool:
        def args(n: int, start: int, stop: int) -> tuple:
            return (native.pointer(source[n]), c, native.pointer(depth[n]), native.pointer(mask[n]), h, w, radius,
                    native.pointer(weights), sigma, columns, start, stop, native.pointer(target[n]))

        return native.run(_SOURCE, "blur_rows", _ARGTYPES, h, b, args, work=work)

    return out if blurred(values, across, 1) and blurred(across, out, 0) else None
