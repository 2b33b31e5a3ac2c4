"""3-vectors stored along a channel dimension: dot and cross products by components.

Positions, normals and offsets are ``(..., 3, H, W)`` tensors. Reductions and products
along that dimension (``(a * b).sum(-3)``, ``torch.linalg.cross``, ``norm(dim=-3)``) are
strided over ``H * W``: on the CPU they are never faster, and for the norm and the cross
product much slower, than the same arithmetic written by components, which also makes no
3-vector temporary (``python benchmarks/chunks.py`` times both forms).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["dot3", "cross3"]


def dot3(a: Tensor, b: Tensor) -> Tensor:
    """Dot product over the 3-vector dimension ``-3`` of broadcastable ``(..., 3, H, W)``
    tensors, removed: ``(..., H, W)``. Written by components (two fused multiply-adds), it
    makes no 3-vector temporary and reduces over no strided dimension (``unbind``, not
    indexing, so that the backward pass stacks the components' gradients once instead of
    scattering each)."""
    ax, ay, az = a.unbind(-3)
    bx, by, bz = b.unbind(-3)
    return torch.addcmul(torch.addcmul(ax * bx, ay, by), az, bz)


def cross3(a: Tensor, b: Tensor) -> Tensor:
    """Cross product over the 3-vector dimension ``-3`` of broadcastable ``(..., 3, H, W)``
    tensors, by components: ``(..., 3, H, W)``."""
    ax, ay, az = a.unbind(-3)
    bx, by, bz = b.unbind(-3)
    return torch.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), dim=-3)
