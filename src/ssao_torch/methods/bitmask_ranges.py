"""``"bitmask"``'s soft tap ranges by a native kernel, forward and backward: each tap
candidate's occluded range ``(lo, hi)`` and weight from its offset, with a hand-written
vector-Jacobian product, for the calls that differentiate the soft mode.

The tensor code (:mod:`ssao_torch.methods.bitmask`'s ``_tap_ranges``:
:func:`~ssao_torch.methods.occluders.occluder_in_ball`,
:func:`~ssao_torch.methods.falloff.tap_weight`,
:func:`~ssao_torch.methods.slice_integrals.horizon_angle`) computes them in dozens of
eager operations on tap-sized tensors, and autograd records each of them, so that the
backward pass streams several times as many tap-sized tensors again. The kernel
(``bitmask_ranges_kernel.c``, built by :mod:`ssao_torch.native`) computes the chain in one
pass per tap candidate, and its backward recomputes it and applies the chain rule by hand
in one more: the same values and gradients to float rounding
(tests/methods/test_bitmask_ranges.py). Everything before the offsets (the reads, the
candidates, the slice's geometry) and after the ranges (the sectors' union) stays with
autograd, so gradients reach the depth, ``K``, the radius, the thickness and the settings
as before.

It runs where :func:`applies`: the plain soft mode (:attr:`~ssao_torch.ops.Ops.plain_soft`),
``falloff`` 0, a uniform ``thickness`` (a number or one per view), a perspective camera,
float32 CPU tensors, native kernels on (:func:`ssao_torch.native.get_native`) and not
``compile=True`` (whose graph ``torch.compile`` fuses). Elsewhere, or where no C compiler
is found, the tensor code runs.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import torch
from torch import Tensor

from .. import native
from ..ops import Ops
from ..sampling import get_compile
from ..settings import is_map, is_plain
from .slices import Slice
from .taps import SliceTaps

__all__ = ["applies", "builds", "tap_ranges"]

_SOURCE = Path(__file__).with_name("bitmask_ranges_kernel.c")
_P, _I, _F = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
#: the inputs' pointers (12) and sizes (candidates, view, taps, pixels), the temperature,
#: the views' count and the pixel range
_INPUTS = [_P] * 12 + [_I, _I, _I, _I, _F, _I, _I, _I]
_FORWARD = _INPUTS + [_P, _P, _P]
_BACKWARD = _INPUTS + [_P] * 3 + [_P] * 8


def applies(frame, settings, ops: Ops) -> bool:
    """Whether the kernel computes this call's tap ranges (see the module): ``settings`` a
    :class:`~ssao_torch.methods.bitmask.BitmaskSettings`."""
    thickness = settings.thickness
    return (native.get_native() and not get_compile() and ops.plain_soft and is_plain(settings.falloff, 0.0)
            and not is_map(thickness) and not frame.orthographic and frame.depth.dtype == torch.float32
            and frame.depth.device.type == "cpu" and math.prod(frame.shape[2:]) < 2 ** 31)


def builds() -> bool:
    """Whether the kernel builds here (a C compiler found; built once, then cached): with
    :func:`applies`, whether a call's taps hold the kernel's outputs alone (chunk sizing)."""
    return native.load(_SOURCE) is not None


def _flat(x: Tensor, shape: tuple[int, ...]) -> Tensor:
    """``x`` expanded to ``shape`` as a contiguous float32 tensor."""
    return x.expand(shape).contiguous()


def _inputs(taps: SliceTaps, sl: Slice, radius: Tensor, thickness: Tensor | float) -> tuple[Tensor, ...]:
    """The kernel's inputs from a chunk of taps, contiguous: the offsets and the foreground
    reads ``(C, B, T, h, W)``, the rays and the on-screen margin ``(B, T, h, W)``, the screen
    radius ``(B, 1, h, W)``, the slice's ``d`` and ``v`` ``(B, 3, h, W)`` and its
    hemisphere's edge angle ``n - pi/2`` ``(B, 1, h, W)``, and per view ``(radius,
    thickness)`` in scene units ``(B, 2)``."""
    dx, dy, dz = taps.parts
    shape = dx.shape  # (C, B, T, h, W)
    (margin, _, rpx), (fg, _, _) = taps.terms
    rx, ry = taps.rays
    b = shape[1]
    r = radius.reshape(-1).expand(b)
    thick = (thickness if isinstance(thickness, Tensor) else torch.tensor(float(thickness))).to(r)
    views = torch.stack((r, (thick.reshape(-1) * r).expand(b)), dim=1).contiguous()  # (B, 2)
    pixel = (b, 1, *shape[3:])
    return (_flat(dx, shape), _flat(dy, shape), _flat(dz, shape), _flat(fg, shape), _flat(rx, shape[1:]),
            _flat(ry, shape[1:]), _flat(margin, shape[1:]), _flat(rpx, pixel), sl.direction.contiguous(),
            sl.view.contiguous(), _flat(sl.normal_angle - 0.5 * math.pi, pixel), views)


def _run(name: str, argtypes: list, inputs: tuple[Tensor, ...], tau: float, tail: tuple[Tensor, ...]) -> bool:
    """The kernel ``name`` over every view's pixels (``tail``: the tensors after the inputs
    and the range); False where it cannot be built."""
    c, b, t = inputs[0].shape[:3]
    pixels = inputs[0].shape[3] * inputs[0].shape[4]
    pointers = [native.pointer(x) for x in inputs]
    return native.run_pixels(_SOURCE, name, argtypes, pixels, b, lambda view: (*pointers, c, view, t, pixels, tau, b),
                             tail, work=c * b * t * pixels)


def _forward(inputs: tuple[Tensor, ...], tau: float) -> tuple[Tensor, Tensor, Tensor]:
    """``(lo, hi, weight)`` by the kernel (loaded already)."""
    lo, hi, weight = (torch.empty_like(inputs[0]) for _ in range(3))
    if not _run("ranges_rows", _FORWARD, inputs, tau, (lo, hi, weight)):
        raise RuntimeError("the bitmask ranges kernel was loaded before and is not now")
    return lo, hi, weight


class _Ranges(torch.autograd.Function):
    """``(lo, hi, weight)`` from :func:`_inputs`; backward by the kernel (see the module)."""

    @staticmethod
    def forward(ctx, tau, *inputs):
        ctx.tau = tau
        ctx.save_for_backward(*inputs)
        return _forward(inputs, tau)

    @staticmethod
    def backward(ctx, g_lo, g_hi, g_weight):
        inputs = ctx.saved_tensors
        candidate, tap = inputs[0], inputs[4]
        grads = [torch.empty_like(candidate) for _ in range(4)] + [torch.empty_like(tap) for _ in range(3)]
        b, pixels = tap.shape[0], tap.shape[2] * tap.shape[3]
        pixel = torch.empty((b, 10, *tap.shape[2:]), dtype=tap.dtype)  # rpx, d, v, start, r, thickness
        wanted = tuple(torch.zeros_like(candidate) if g is None else g.contiguous() for g in (g_lo, g_hi, g_weight))
        if not _run("ranges_backward_rows", _BACKWARD, inputs, ctx.tau, (*wanted, *grads, pixel)):
            raise RuntimeError("the bitmask ranges kernel was loaded before and is not now")
        views = pixel[:, 8:10].reshape(b, 2, pixels).sum(dim=2)  # (B, 2)
        return (None, *grads, pixel[:, 0:1], pixel[:, 1:4], pixel[:, 4:7], pixel[:, 7:8], views)


def tap_ranges(taps: SliceTaps, sl: Slice, radius: Tensor, thickness: Tensor | float,
               ops: Ops) -> tuple[Tensor, Tensor, Tensor] | None:
    """``(lo, hi, weight)``, each ``(C, B, T, h, W)``, of a chunk of taps (bitmask.py's
    ``_tap_ranges`` for a call where :func:`applies`), or None where the kernel cannot be
    built (the caller then runs the tensor code).

    Args:
        taps: a chunk of slice ``sl``'s taps (perspective); sl: the slice; radius: ``(B,)``
            world radius; thickness: the occluders' depth in units of the radius, a number
            or a ``()``/``(1,)``/``(B,)`` tensor; ops: the plain soft operator set.
    """
    if native.load(_SOURCE) is None:
        return None
    inputs = _inputs(taps, sl, radius, thickness)
    tau = float(ops.temperature)
    if not (torch.is_grad_enabled() and any(x.requires_grad for x in inputs)):
        return _forward(inputs, tau)
    return _Ranges.apply(tau, *inputs)
