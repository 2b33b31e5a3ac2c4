"""Depth-aware filtering of a noisy visibility image.

A separable cross-bilateral blur: each pass averages along one axis with weights
``gaussian(offset; radius / 2) * exp(-0.5 * (dz / (sigma * z))^2)``, so that it never mixes
pixels across a depth edge (the relative depth difference ``dz / z`` is large there).
Background pixels get no weight. Two 1-D passes cost ``2 (2 r + 1)`` taps instead of
``(2 r + 1)^2``; taps are whole-pixel shifts of a padded tensor, not interpolated lookups.

Chosen over kornia's full-window joint bilateral filter (``kornia.filters.joint_bilateral_blur``
guided by log depth, the same edge scale) by measurement (``benchmarks/denoise_compare.py``,
the noisy 8-sample output of ``crytek`` and ``hemisphere`` on the built-in scenes): the same
PSNR against the ray-traced reference in less time on a CPU; that script prints both.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from . import denoise_native, native
from .sampling import fast_row_chunks

__all__ = ["depth_aware_blur"]


def _spatial(radius: int, depth: Tensor) -> list[float]:
    """The ``2 radius + 1`` spatial weights, a gaussian of deviation ``radius / 2`` pixels
    (at least 1/2), computed in depth's dtype."""
    offsets = torch.arange(-radius, radius + 1, dtype=depth.dtype, device=depth.device)
    return torch.exp(-0.5 * (offsets / max(radius / 2.0, 0.5)) ** 2).tolist()


def _pass(values: Tensor, depth: Tensor, valid: Tensor, radius: int, sigma: float, dim: int) -> Tensor:
    """One 1-D pass along ``dim`` (3 = columns, 2 = rows), edge-clamped, in bands of rows
    (:func:`~ssao_torch.sampling.fast_row_chunks`: a 4K frame's temporaries stay bounded)."""
    b, c, h, w = values.shape
    spatial = _spatial(radius, depth)  # (2r+1,) weights
    pad = (radius, radius, 0, 0) if dim == 3 else (0, 0, radius, radius)
    log_mask = torch.zeros_like(depth).masked_fill_(~valid, -math.inf)  # exp(-inf) = 0: no weight on background
    padded = [F.pad(x, pad, mode="replicate") for x in (values, depth, log_mask)]
    inv = 1.0 / (sigma * depth)  # (B, 1, H, W)
    parts = []
    for start, stop in fast_row_chunks(h, b * w * (2 * c + 8) * depth.element_size()):
        def shifted(x: Tensor, k: int) -> Tensor:
            """Rows ``start:stop`` of ``x`` (padded) shifted by ``k - radius`` along ``dim``."""
            return x[:, :, start:stop, k:k + w] if dim == 3 else x[:, :, start + k:stop + k]

        scale = inv[:, :, start:stop]  # (B, 1, h, W)
        offset = -depth[:, :, start:stop] * scale  # rel = z scale + offset = (z - centre) scale
        num = torch.zeros_like(values[:, :, start:stop])
        den = torch.zeros_like(scale)
        for k in range(2 * radius + 1):
            v, z, lm = (shifted(x, k) for x in padded)
            rel = torch.addcmul(offset, z, scale)
            wgt = torch.exp(torch.addcmul(lm, rel, rel, value=-0.5))  # (B, 1, h, W), times spatial[k]:
            num = torch.addcmul(num, wgt, v, value=spatial[k])
            den = torch.add(den, wgt, alpha=spatial[k])
        # The centre tap of a valid pixel has weight 1, so den >= 1 there; background keeps its
        # value (its den may be a denormal from far-away valid neighbours: not a weight to divide by).
        parts.append(torch.where(valid[:, :, start:stop], num / den.clamp_min(1e-12), values[:, :, start:stop]))
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)


def depth_aware_blur(values: Tensor, depth: Tensor, valid: Tensor, radius: int, *,
                     depth_sigma: float = 0.02) -> Tensor:
    """Blur ``values`` over ``radius`` pixels without crossing depth discontinuities.

    Args:
        values: ``(B, C, H, W)`` e.g. visibility.
        depth: ``(B, 1, H, W)`` linear depth, finite and > 0 (background filled).
        valid: ``(B, 1, H, W)`` bool foreground mask.
        radius: filter radius in pixels (>= 0; 0 returns ``values``).
        depth_sigma: relative depth difference ``dz / z`` at which a neighbour's weight
            falls to ``exp(-1/2)``; default 0.02 (2 % of the depth): a tilted plane
            changes depth by less than that per pixel at our resolutions, a silhouette by more.

    Returns:
        ``(B, C, H, W)`` filtered values; differentiable in values and depth. Without a
        gradient, float32 on the CPU, a native kernel computes them
        (:mod:`ssao_torch.denoise_native`: the same values within float rounding).

    Example:
        >>> vis = torch.tensor([[[[1.0, 1.0, 0.0, 0.0]]]])
        >>> depth = torch.tensor([[[[1.0, 1.0, 5.0, 5.0]]]])
        >>> depth_aware_blur(vis, depth, depth > 0, 2).flatten().tolist()  # no mixing across the edge
        [1.0, 1.0, 0.0, 0.0]
    """
    if radius <= 0:
        return values
    if native.wanted() and denoise_native.applies(values, depth):
        out = denoise_native.native_blur(values, depth, valid, radius, depth_sigma, _spatial(radius, depth))
        if out is not None:
            return out
    out = _pass(values, depth, valid, radius, depth_sigma, 3)
    return _pass(out, depth, valid, radius, depth_sigma, 2)
