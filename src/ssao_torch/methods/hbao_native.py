"""``"hbao"``'s fused native kernel: the horizon form's whole per-pixel loop over slices and
taps in one pass of C (``hbao_kernel.c`` on ``slice_kernel.h``, built by
:mod:`ssao_torch.native`), for the calls that need no gradient.

It computes what the tensor code's horizon form computes (:mod:`ssao_torch.methods.hbao`,
:mod:`ssao_torch.methods.hbao_sides`) before the blur: the same values up to float rounding
(its sin, cos and atan2 are polynomials within a few ulp, so that its loops vectorise;
tests/methods/test_native_kernels.py).

It runs where :func:`applies` (the horizon form in hard mode, no autograd recording,
float32 on the CPU, a perspective camera, no ``mip``, every setting a plain number), by
default and under ``compile=True`` (:func:`ssao_torch.native.wanted`). Elsewhere, or where
no C compiler is found, the method runs its tensor code (under ``compile=True`` after one
warning, compiled by ``torch.compile``).
"""

from __future__ import annotations

from pathlib import Path

from torch import Tensor

from ..frame import Frame
from ..ops import Ops
from .slice_native import run_rows, usable
from .slices import SliceSampling

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("hbao_kernel.c")


def applies(frame: Frame, radius: Tensor, settings, ops: Ops) -> bool:
    """Whether the native kernel computes this call (see the module)."""
    return settings.form == "horizon" and usable(frame, radius, settings, ops)


def native_visibility(frame: Frame, radius: Tensor, settings, sampling: SliceSampling) -> Tensor | None:
    """``(B, 1, H, W)`` visibility before the blur (1 on background pixels), or None where the
    kernel cannot be built (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` world
            radius (scene units); settings: :class:`~ssao_torch.methods.hbao.HBAOSettings`
            for which :func:`applies` holds; sampling: its slice layout.
    """
    return run_rows(_SOURCE, "hbao_rows", frame, radius, sampling,
                    [float(settings.bias), float(settings.falloff), float(settings.strength), float(settings.power),
                     1.0 if settings.weighting == "cosine" else 0.0])
