"""What the slice methods' native kernels share on the Python side: when one applies, and
the call of its C function over the image's bands of rows (:mod:`ssao_torch.native`).

A slice kernel (``gtao_kernel.c``, ``bitmask_kernel.c``, on ``slice_kernel.h``) is one C
function ``NAME_rows(tap, points, normals, xi, jitter, h, w, k, radius, params, slices,
steps, nearest, r0, r1, out)`` that computes rows ``[r0, r1)`` of one view: ``tap`` ``(H,
W)`` the depth (> 0, the background filled) signed by the foreground mask (negated on the
background), ``points`` and ``normals`` ``(3, H, W)``, ``xi`` and ``jitter`` ``(H, W)`` the slice rotation and step jitter noise, ``k`` the
camera (``K^-1`` row-major, then ``fx``, skew, ``fy``), ``radius`` the world radius in the
frame's unit, ``params`` the layout's seven numbers (:func:`~ssao_torch.native.layout_params`)
then the method's own, ``out`` ``(H, W)`` the visibility before the blur (1 on background
pixels); it returns 0, or 1 where memory for a row's arrays was refused.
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
from .slices import SliceSampling
from .taps import step_jitter

__all__ = ["usable", "run_rows"]

#: a kernel's largest view: pixels (its reads are indexed by 32-bit ints) and side (pixel
#: coordinates are float32, exact up to 2^24); larger views run the tensor code
MAX_PIXELS, MAX_SIDE = 2 ** 31, 2 ** 24

_P, _I = ctypes.c_void_p, ctypes.c_int
_ARGTYPES = [_P, _P, _P, _P, _P, _I, _I, _P, ctypes.c_float, _P, _I, _I, _I, _I, _I, _P]


def usable(frame: Frame, radius: Tensor, settings, ops: Ops, soft: bool = False) -> bool:
    """Whether a slice kernel may compute this call: hard mode (or, where the method's
    kernel has it, ``soft``, the plain soft mode: :attr:`~ssao_torch.ops.Ops.plain_soft`),
    nothing recorded by autograd, float32 CPU tensors, a perspective camera, no ``mip``, no
    setting given as a tensor or a per-pixel map, and a view under :data:`MAX_PIXELS` pixels
    and :data:`MAX_SIDE` on a side. A method adds its own conditions."""
    if ops.soft and not (soft and ops.plain_soft):
        return False
    if frame.orthographic or settings.mip or setting_tensors(settings):
        return False
    h, w = frame.shape[2:]
    if frame.normals is None or h * w >= MAX_PIXELS or max(h, w) > MAX_SIDE:  # 32-bit ints and floats index a view
        return False
    return native.accepts(frame.depth, frame.points, frame.normals, frame.K, radius, pixels=h * w)


def run_rows(source: Path, name: str, frame: Frame, radius: Tensor, sampling: SliceSampling,
             method_params: list[float]) -> Tensor | None:
    """``(B, 1, H, W)``: the kernel ``name`` of the C file ``source`` over every view's rows, on
    ``torch.get_num_threads()`` threads; None where it cannot be built (after one warning).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` world radius;
        sampling: the method's slice layout (plain-number settings); method_params: the
            method's numbers after the layout's.
    """
    b, _, h, w = frame.shape
    params = torch.tensor([*native.layout_params(sampling, h, w), *method_params], dtype=torch.float32)
    xi = interleaved_gradient_noise(h, w, seed=sampling.seed, dtype=torch.float32).contiguous()  # (1, H, W)
    jitter = step_jitter(frame, sampling).contiguous()  # (1, H, W)
    tap = torch.where(frame.valid, frame.depth, -frame.depth)[:, 0].contiguous()  # (B, H, W): depth signed by the mask
    points, normals = frame.points.contiguous(), frame.normals.contiguous()
    cameras = torch.cat((frame.k_inv.reshape(b, 9), frame.K[:, 0, 0:2], frame.K[:, 1, 1:2]), dim=1)
    cameras = cameras.to(torch.float32).contiguous()  # (B, 12): K^-1 row-major, fx, skew, fy
    out = torch.empty(frame.depth.shape, dtype=torch.float32)  # contiguous, whatever the input's strides
    radii = radius.to(torch.float32).reshape(b).tolist()

    def args(n: int, start: int, stop: int) -> tuple:
        return (native.pointer(tap[n]), native.pointer(points[n]), native.pointer(normals[n]), native.pointer(xi),
                native.pointer(jitter), h, w, native.pointer(cameras[n]), radii[n], native.pointer(params),
                sampling.slice_count, sampling.step_count, int(sampling.nearest_texel), start, stop,
                native.pointer(out[n]))

    work = b * h * w * sampling.slice_count * sampling.step_count * 2
    return out if native.run(source, name, _ARGTYPES, h, b, args, work) else None
