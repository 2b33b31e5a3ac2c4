"""Reduced-resolution AO: a method runs on every ``s``-th pixel, then a depth-aware upsample.

Engines compute AO at half resolution for large frames: the occlusion varies slowly over a
surface, so a quarter of the pixels carry most of the picture, and the cost falls with the
pixel count (and, for the horizon methods, with the radius in pixels too). Two choices make
it safe at silhouettes:

* **Point sampling.** The low-resolution depth is the full image's pixel ``(s i, s j)``,
  not an average: an average of a foreground and a background pixel is a surface that does
  not exist. The low-resolution camera is the same camera, ``fx / s, fy / s, cx / s, cy / s``
  (pixel centres at integers), so each low-resolution pixel's surface point is exactly the
  full image's.
* **Depth-aware upsampling** (a joint bilateral upsample, J. Kopf, M. F. Cohen, D. Lischinski,
  M. Uyttendaele, 2007): each full-resolution pixel blends the four low-resolution pixels
  around it with bilinear weights times a depth weight ``1 / (1 + (dz / (sigma z))**2)``,
  where ``dz`` is the depth difference to the full-resolution pixel, ``z`` its depth and
  ``sigma`` :data:`DEPTH_SIGMA`: a neighbour on another surface across a silhouette weighs
  almost nothing. Background neighbours weigh nothing; a pixel whose four neighbours are all
  background is unoccluded (1). The weights are smooth in depth, so gradients reach it.

What it costs in accuracy, method by method, and what it saves in time: the generated report
``docs/RESOLUTION.md`` (``python -m benchmarks.resolution``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

__all__ = ["DEPTH_SIGMA", "check_downsample", "downsample_intrinsics", "depth_aware_upsample"]

#: Relative depth difference (dz / z) at which a low-resolution neighbour's weight halves:
#: a few per cent separates two surfaces at a silhouette, while a smooth surface's
#: neighbours ``s`` pixels apart differ by less except at grazing angles.
DEPTH_SIGMA = 0.02

#: The largest reduction accepted: beyond it a pixel's neighbours are too far apart to carry
#: its occlusion.
MAX_DOWNSAMPLE = 8


def check_downsample(downsample: Any) -> int:
    """``downsample``: an int in ``1 .. MAX_DOWNSAMPLE`` (1 = full resolution)."""
    if isinstance(downsample, bool) or not isinstance(downsample, int):
        raise TypeError(f"downsample must be an int in [1, {MAX_DOWNSAMPLE}], got {type(downsample).__name__}")
    if not 1 <= downsample <= MAX_DOWNSAMPLE:
        raise ValueError(f"downsample must be an int in [1, {MAX_DOWNSAMPLE}], got {downsample}")
    return downsample


def downsample_intrinsics(K: Tensor, s: int) -> Tensor:
    """``(B, 3, 3)`` K of the image of every ``s``-th pixel: fx, fy, cx, cy divided by ``s``.

    Pixel ``(s i, s j)`` of the full image is pixel ``(i, j)`` of the small one, on the same ray.
    """
    scale = torch.tensor([1.0 / s, 1.0 / s, 1.0], dtype=K.dtype, device=K.device).view(1, 3, 1)
    return K * scale


def _neighbours(n: int, small: int, s: int, device: torch.device, dtype: torch.dtype):
    """Per full-resolution index ``0 .. n-1``: the two low-resolution indices around it and
    the bilinear weight of the second, ``(n,)`` each."""
    pos = torch.arange(n, device=device, dtype=dtype) / s
    lo = pos.floor().long().clamp(max=small - 1)
    hi = (lo + 1).clamp(max=small - 1)
    return lo, hi, (pos - lo.to(dtype)).clamp(0.0, 1.0)


def _pick(x: Tensor, ys: Tensor, xs: Tensor) -> Tensor:
    """``(B, C, h, w)`` -> ``(B, C, H, W)``: the low-resolution pixel ``(ys[i], xs[j])`` at ``(i, j)``."""
    return x[:, :, ys][:, :, :, xs]


def depth_aware_upsample(vis: Tensor, depth_small: Tensor, valid_small: Tensor, depth: Tensor, valid: Tensor,
                         s: int, sigma: float = DEPTH_SIGMA) -> Tensor:
    """Visibility of every ``s``-th pixel to every pixel, weighted by depth similarity.

    Args:
        vis: ``(B, C, h, w)`` visibility of the point-sampled pixels ``(s i, s j)``.
        depth_small, valid_small: ``(B, 1, h, w)`` their depth (scene units) and validity.
        depth, valid: ``(B, 1, H, W)`` the full image's depth and validity, with
            ``h = ceil(H / s)``, ``w = ceil(W / s)``.
        s: the reduction (pixels of the full image per low-resolution pixel).
        sigma: relative depth difference at which a neighbour's weight halves.

    Returns:
        ``(B, C, H, W)`` visibility; 1 where every neighbour is background.
    """
    _, _, height, width = depth.shape
    h, w = vis.shape[2:]
    y0, y1, fy = _neighbours(height, h, s, depth.device, depth.dtype)
    x0, x1, fx = _neighbours(width, w, s, depth.device, depth.dtype)
    fy, fx = fy.view(-1, 1), fx.view(1, -1)
    z = torch.where(valid, depth, torch.ones_like(depth))
    total = torch.zeros_like(depth)
    acc = torch.zeros(vis.shape[0], vis.shape[1], height, width, dtype=vis.dtype, device=vis.device)
    for ys, wy in ((y0, 1.0 - fy), (y1, fy)):
        for xs, wx in ((x0, 1.0 - fx), (x1, fx)):
            dz = (_pick(depth_small, ys, xs) - z) / (sigma * z)
            near = _pick(valid_small, ys, xs)
            weight = torch.where(near, wy * wx / (1.0 + dz * dz), torch.zeros_like(dz))  # (B, 1, H, W)
            acc = acc + weight * _pick(vis, ys, xs)
            total = total + weight
    seen = total > 0
    out = acc / torch.where(seen, total, torch.ones_like(total))
    return torch.where(seen & valid, out, torch.ones_like(out))
