"""The soft sector union of :mod:`ssao_torch.methods.sector_union` by a native kernel
(``sector_union_kernel.c``, built by :mod:`ssao_torch.native`), forward and backward.

It computes what :func:`~ssao_torch.methods.sector_union.sector_union` computes in the plain
soft mode, per block of pixels one loop per sector, tap and candidate instead of a dozen
eager passes over sector-sized temporaries: the same values and gradients to float rounding
(its sigmoids' exponential is a polynomial a few ulp from torch's; tests/methods/
test_sector_union.py). It runs where :func:`applies`: the plain soft mode, one or two
candidates per tap, float32 CPU tensors, native kernels on
(:func:`ssao_torch.native.get_native`) and not ``compile=True``; elsewhere, or where no C
compiler is found, the tensor code runs.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..ops import Ops
from ..sampling import get_compile

__all__ = ["applies", "native_union", "native_union_backward"]

_SOURCE = Path(__file__).with_name("sector_union_kernel.c")
_P, _I, _F = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
#: the mask, lo, hi, weight, centres; candidates, view, views, taps, sectors, pixels; the
#: temperature; the pixel range
_INPUTS = [_P] * 5 + [_I] * 6 + [_F, _I, _I]
_FORWARD = _INPUTS + [_P]
_BACKWARD = _INPUTS + [_P] * 5


def applies(unoccluded: Tensor, lo: Tensor, ops: Ops) -> bool:
    """Whether the kernel computes this union (see the module): ``unoccluded`` ``(B, K, h,
    W)``, ``lo`` ``(C, B, T, h, W)``."""
    return (native.get_native() and not get_compile() and ops.plain_soft and lo.shape[0] in (1, 2)
            and lo.shape[2] > 0 and all(t.dtype == torch.float32 and t.device.type == "cpu" for t in (unoccluded, lo))
            and unoccluded.shape[2] * unoccluded.shape[3] < 2 ** 31)


def _inputs(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor) -> tuple[Tensor, ...]:
    """The kernel's inputs, contiguous: the mask ``(B, K, h W)``, the taps' ``(C, B, T, h W)``
    (broadcast to one shape) and the centres ``(K,)``."""
    shape = torch.broadcast_shapes(lo.shape, hi.shape, weight.shape)
    c, b, t, h, w = shape
    taps = tuple(x.expand(shape).reshape(c, b, t, h * w).contiguous() for x in (lo, hi, weight))
    mask = unoccluded.expand(b, -1, h, w).reshape(b, -1, h * w).contiguous()
    return (mask, *taps, centres.reshape(-1).to(torch.float32).contiguous())


def _run(name: str, argtypes: list, inputs: tuple[Tensor, ...], tau: float, tail: tuple[Tensor, ...]) -> bool:
    """The kernel ``name`` over every view's pixels (``tail``: the tensors after the inputs
    and the range)."""
    mask, lo = inputs[0], inputs[1]
    c, b, t, pixels = lo.shape
    k_count = mask.shape[1]
    pointers = [native.pointer(x) for x in inputs]
    return native.run_pixels(_SOURCE, name, argtypes, pixels, b,
                             lambda view: (*pointers, c, view, b, t, k_count, pixels, tau), tail,
                             work=c * b * t * k_count * pixels)


def native_union(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor,
                 tau: float) -> Tensor | None:
    """``(B, K, h, W)``: :func:`~ssao_torch.methods.sector_union.sector_union_graph`'s value
    (soft, temperature times scale ``tau``), or None where the kernel cannot be built.

    Args:
        unoccluded: ``(B, K, h, W)`` (or broadcastable to it); lo, hi, weight: ``(C, B, T,
            h, W)`` broadcastable; centres: the ``K`` sectors' centres (any shape).
    """
    if native.load(_SOURCE) is None:
        return None
    inputs = _inputs(unoccluded, lo, hi, weight, centres)
    out = torch.empty_like(inputs[0])
    _run("union_rows", _FORWARD, inputs, tau, (out,))
    b, k_count = out.shape[:2]
    return out.view(b, k_count, *lo.shape[-2:])


def native_union_backward(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor, tau: float,
                          grad: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor] | None:
    """The gradients of ``(unoccluded, lo, hi, weight)`` from the result's ``grad`` (``(B, K,
    h, W)``), each of the broadcast shapes of :func:`native_union`'s inputs (``(B, K, h, W)``
    and ``(C, B, T, h, W)``; the caller sums them to its inputs' shapes), or None where the
    kernel cannot be built."""
    if native.load(_SOURCE) is None:
        return None
    inputs = _inputs(unoccluded, lo, hi, weight, centres)
    mask, taps = inputs[0], inputs[1]
    grad = grad.reshape(mask.shape).contiguous()
    grads = (torch.empty_like(mask), torch.empty_like(taps), torch.empty_like(taps), torch.empty_like(taps))
    _run("union_backward_rows", _BACKWARD, inputs, tau, (grad, *grads))
    h, w = lo.shape[-2:]
    return tuple(g.view(*g.shape[:-1], h, w) for g in grads)
