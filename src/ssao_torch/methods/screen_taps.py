"""Screen taps: whether a tap offset from a pixel lands inside the image.

Shared by the per-sample form of ``"hbao"`` (HBAO+, NVIDIA 2013) and by ``"sao"`` (McGuire,
Mara, Luebke 2012), whose taps are screen offsets read with bilinear filtering; a tap off
screen is dropped rather than clamped to the border.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["on_screen"]


def on_screen(offsets: Tensor, height: int, width: int, rows: tuple[int, int] | None = None) -> Tensor:
    """Whether each tap lands inside the image (pixel centres at integers, edges at -1/2).

    Args:
        offsets: ``(B, S, h, W, 2)`` tap offsets in pixels of output rows ``rows``
            (``(start, stop)``, ``h = stop - start``; None = all ``height`` rows).

    Returns:
        ``(B, S, h, W)`` bool.
    """
    r0, r1 = (0, height) if rows is None else rows
    v, u = torch.meshgrid(torch.arange(r0, r1, dtype=offsets.dtype, device=offsets.device),
                          torch.arange(width, dtype=offsets.dtype, device=offsets.device), indexing="ij")
    tu, tv = offsets[..., 0] + u, offsets[..., 1] + v  # (B, S, H, W)
    return (tu > -0.5) & (tu < width - 0.5) & (tv > -0.5) & (tv < height - 0.5)
