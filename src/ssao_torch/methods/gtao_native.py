"""``"gtao"``'s fused native kernel: the whole per-pixel loop over slices and taps in one
pass of C (``gtao_kernel.c`` on ``slice_kernel.h``, built by :mod:`ssao_torch.native`), for
the calls that need no gradient.

The tensor code (:mod:`ssao_torch.methods.gtao`) streams every tap through dozens of eager
operations, each a pass over a tap-sized tensor; the kernel keeps a row's slice in arrays
over its pixels and reads the depth buffer once per tap, in loops the compiler vectorises
(docs/BENCHMARKS.md, rows 3 and 8, time both). It computes what the tensor code computes
before the blur, operation for operation in float32 (its sin, cos, acos and atan2 are
polynomials within a few ulp, so that its loops vectorise): the same values up to float
rounding (tests/methods/test_native_kernels.py).

It runs where :func:`applies` (no autograd recording, float32 on the CPU, a perspective
camera, the default taps: ``solid_behind`` off, no ``mip``; every setting a plain number;
hard mode, or soft mode without straight-through at a temperature that needs no gradient
and without ``nearest_texel``), by default and under ``compile=True``
(:func:`ssao_torch.native.wanted`). Soft mode without a gradient is what method
``"learned"`` computes for its prior (:func:`ssao_torch.methods.learned.prior_visibility`).
Elsewhere, or where no C compiler is found, the method runs its tensor code (under
``compile=True`` after one warning, compiled by ``torch.compile``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from ..frame import Frame
from ..ops import Ops
from .slice_native import run_rows, usable

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("gtao_kernel.c")


def applies(frame: Frame, radius: Tensor, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module)."""
    if ops.soft and settings.nearest_texel:  # the soft kernel has no nearest texel's smooth snap
        return False
    return not settings.solid_behind and usable(frame, radius, settings, ops, soft=True)


def native_visibility(frame: Frame, radius: Tensor, settings, ops: Ops = Ops()) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur (1 on background pixels), or None where the
    kernel cannot be built (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` world
            radius (scene units); settings: :class:`~ssao_torch.methods.gtao.GTAOSettings`
            and ops the operator set (default hard), for which :func:`applies` holds.
    """
    c = float(settings.thin_occluder_compensation)
    lim = 1.0 - 16.0 * torch.finfo(torch.float32).eps  # the acos guard of gtao.py
    params = [float(settings.falloff), float(settings.intensity), 2.0 * c + c * c, lim]
    if ops.soft:
        return run_rows(_SOURCE, "gtao_soft_rows", frame, radius, settings.sampling, [*params, float(ops.temperature)])
    return run_rows(_SOURCE, "gtao_rows", frame, radius, settings.sampling, params)
