"""Slice integrals: the horizon angle of a view-space offset in a slice, and the closed-form
cosine-weighted arc integral (Jimenez, Wu, Pesce, Jarabo 2016, eq. 10). Shared by
``"gtao"``, ``"bitmask"`` and ``"hbao"``.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["horizon_angle", "arc_integral"]


def horizon_angle(along_d: Tensor, along_v: Tensor, side: Tensor | float) -> Tensor:
    """Signed angle (radians) from ``v`` of view-space offsets on a given side of the slice.

    The angle is ``side * atan2(|delta . d|, delta . v)``: a tap belongs to the side it was
    taken on, so that the angle is continuous (no branch cut at ``-v``) even for a tap off
    the slice plane or clamped at the screen's border.

    Args:
        along_d, along_v: ``(..., B, T, H, W)`` the offsets' ``delta . d`` and ``delta . v``
            (:func:`projections`; their component off the slice plane is ignored);
        side: ``(1, T, 1, 1)`` +1 or -1 per tap (:attr:`SliceTaps.side`), or a number.

    Returns:
        ``(..., B, T, H, W)`` in [-pi, pi].
    """
    angle = torch.atan2(along_d.abs(), along_v)
    return angle if isinstance(side, (int, float)) and side == 1 else side * angle  # 1 * x is x


def arc_integral(h: Tensor, n: Tensor) -> Tensor:
    """``int_0^h cos(theta - n) |sin theta| dtheta`` for ``h >= 0``, and the same integral
    from ``h`` to 0 for ``h <= 0`` (Jimenez et al. 2016, eq. 10): ``(cos n + 2 h sin n -
    cos(2 h - n)) / 4``. Both halves of an open hemisphere sum to 1 at ``n = 0``.

    Args:
        h, n: broadcastable tensors of angles in radians.
    """
    return (torch.cos(n) + 2.0 * h * torch.sin(n) - torch.cos(2.0 * h - n)) * 0.25
