"""``"bitmask"``'s fused native kernel: the whole per-pixel loop over slices and taps, with
each slice's mask as one 64-bit word, in one pass of C (``bitmask_kernel.c`` on
``slice_kernel.h``, built by :mod:`ssao_torch.native`), for the calls that need no gradient.

It computes what the tensor code's integer-word path computes (:mod:`ssao_torch.methods.bitmask`,
``_uses_bits``): the same words up to float rounding (its sin, cos and atan2 are polynomials within a
few ulp, so that the tap loop vectorises; a tap angle within rounding of a sector's centre
may mark that sector differently; tests/methods/test_native_kernels.py).

It runs where bitmask.py's integer words apply (``_uses_bits``: hard mode, ``falloff`` 0,
at most 62 sectors) and :func:`applies`, the slice kernels' conditions
(:func:`~ssao_torch.methods.slice_native.usable`: no autograd recording, float32 on the
CPU, a perspective camera, no ``mip``, a uniform ``thickness``, every setting a plain
number), by default and under ``compile=True`` (:func:`ssao_torch.native.wanted`).
Elsewhere, or where no C compiler is found, the method runs its tensor code (under
``compile=True`` after one warning, compiled by ``torch.compile``).
"""

from __future__ import annotations

import math
from pathlib import Path

from torch import Tensor

from ..frame import Frame
from .slice_native import run_rows, usable as applies

__all__ = ["applies", "native_visibility"]

_SOURCE = Path(__file__).with_name("bitmask_kernel.c")


def native_visibility(frame: Frame, radius: Tensor, settings) -> Tensor | None:
    """``(B, 1, H, W)`` visibility (1 on background pixels), or None where the kernel cannot
    be built (the caller then runs the tensor code).

    Args:
        frame: the validated views (float32, CPU, perspective); radius: ``(B,)`` world
            radius (scene units); settings: :class:`~ssao_torch.methods.bitmask.BitmaskSettings`
            for which :func:`applies` holds.
    """
    return run_rows(_SOURCE, "bitmask_rows", frame, radius, settings.sampling,
                    [float(settings.intensity), float(settings.thickness), float(settings.sectors),
                     math.pi / settings.sectors])
