"""Depth MIP levels for the far taps of the slice methods (``mip=True``).

XeGTAO (Strugar and McCalla 2021, ``XeGTAO_PrefilterDepths16x16`` and the main pass of
``XeGTAO.hlsli``) and Scalable Ambient Obscurance (McGuire, Mara, Luebke 2012, section 3.1)
read taps far from the pixel from coarser levels of the depth buffer: a far tap stands for
a wide stretch of the slice's screen line, and on a GPU a coarse level keeps the reads of
neighbouring pixels in the cache. Read top to bottom:

1. level ``m + 1`` halves level ``m`` (odd sizes repeat their last row or column), each
   texel XeGTAO's depth-weighted average of its 2 x 2 block: with ``d_max`` the farthest
   depth of the block and ``r = MIP_DEPTH_RANGE * radius``, texel ``i`` weighs
   ``clamp((r - (d_max - d_i)) / (MIP_FADE * r), 0, 1)``: the farthest surface of the block
   and everything within ``(1 - MIP_FADE) r`` in front of it count fully, a surface ``r`` or
   more in front of it not at all, so a block straddling a silhouette becomes the far
   surface (it occludes less) instead of a skirt between the two. The foreground mask and
   any channel more (a per-pixel setting map) are averaged with the same weights;
2. the levels are laid out in one atlas, level 0 on top and the others side by side below
   it (:func:`atlas_layout`), so that every tap, whatever its level, is one bilinear read
   of one image (:func:`~ssao_torch.methods.point_taps.read_pixels`);
3. a tap ``t`` pixels from its pixel takes level ``x = clamp(log2 t - mip_offset, 0,
   mip_levels)`` (XeGTAO's ``mipLevel``, ``DepthMIPSamplingOffset`` 3.30): in hard mode
   the nearest level (as XeGTAO's point sampler), in soft mode the two levels around ``x``
   blended by a smooth step of its fraction that reaches exactly 0 and 1 at whole levels
   (:func:`snap_weight`), so the read is continuous in the radius. Inside a level the read
   is bilinear at the tap's position, clamped to the level's outermost texel centres.

Departures from XeGTAO, with reasons:

* the fade width ``MIP_FADE`` is XeGTAO's default falloff range, not this library's
  ``falloff`` setting: its default 0 (a hard cut) would make the weights a hard test;
* the levels hold depth (and the mask), not view-space points: a tap places its surface
  point on its own eye ray at the depth read (:mod:`~ssao_torch.methods.taps`), which stays
  exact on a plane at any level to first order, where a coarse texel's point would lie
  off the slice plane; SAO's rotated-grid point pyramid (:func:`~ssao_torch.methods.sao.point_pyramid`)
  serves ``"sao"``, whose taps are points;
* XeGTAO reads a coarse level with a point sampler at the tap's texel; here the read is
  bilinear (differentiable in the tap's position, as every other tap read);
* the nearest-texel candidate (``nearest_texel``) still reads level 0: it exists to find
  the real surface across a depth edge, which a coarse level has blended.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from ..ops import Ops
from ..settings import setting
from .common import CommonSettings
from .point_taps import read_pixels

__all__ = ["MIP_DEPTH_RANGE", "MIP_FADE", "MipSettings", "atlas_layout", "depth_atlas", "read_levels",
           "snap_weight", "tap_level"]

#: depth range of the prefilter in units of the radius: XeGTAO's ``depthRangeScaleFactor``
#: ("found empirically"); a block's texels more than this in front of its farthest one are left out
MIP_DEPTH_RANGE = 0.75
#: fraction of that range over which a texel's weight fades from 1 to 0: XeGTAO's default
#: ``EffectFalloffRange``
MIP_FADE = 0.615


@dataclass(frozen=True)
class MipSettings(CommonSettings):
    """The MIP settings of the slice methods ``"gtao"``, ``"bitmask"`` and ``"hbao"`` (plus
    :class:`~ssao_torch.methods.common.CommonSettings`).

    Attributes:
        mip: True: taps far from the pixel read coarser, prefiltered levels of the depth
            (this module). Default False: every tap reads full resolution (on a CPU a coarse
            read costs what a fine one does; docs/MIP.md measures the accuracy and the time).
        mip_levels: highest level, an int in [1, 8]. Default 4 (XeGTAO's five MIP levels
            0 to 4).
        mip_offset: octaves subtracted from ``log2`` of a tap's distance in pixels to give
            its level, in [0, 16]. Default 3.3 (XeGTAO's ``DepthMIPSamplingOffset``: taps
            within about 14 pixels read level 0, within 28 level 1, and so on; larger
            values keep more taps at full resolution).
    """

    mip: bool = setting(False, kind=bool, doc="far taps read coarser depth levels")
    mip_levels: int = setting(4, kind=int, range=(1, 8), doc="highest MIP level")
    mip_offset: float = setting(3.3, kind=float, range=(0.0, 16.0), doc="octaves from log2 tap pixels to level")


def atlas_layout(height: int, width: int, levels: int) -> tuple[list[tuple[int, int, int, int]], tuple[int, int]]:
    """Where each level lies in the atlas of :func:`depth_atlas`.

    Level ``m`` is ``ceil(H / 2^m) x ceil(W / 2^m)`` texels; level 0 fills the top rows, the
    others follow side by side in the rows below it, left to right.

    Args:
        height, width: the image's size in pixels (>= 1); levels: the highest level (>= 0).

    Returns:
        ``(row, column, rows, columns)`` of levels ``0 .. levels`` and the atlas' ``(rows,
        columns)``.

    Example:
        >>> atlas_layout(5, 8, 2)
        ([(0, 0, 5, 8), (5, 0, 3, 4), (5, 4, 2, 2)], (8, 8))
    """
    place = [(0, 0, height, width)]
    column, h, w = 0, height, width
    for _ in range(levels):
        h, w = -(-h // 2), -(-w // 2)
        place.append((height, column, h, w))
        column += w
    below = place[1][2] if levels else 0
    return place, (height + below, max(width, column))


def _halve(level: Tensor, radius: Tensor) -> Tensor:
    """``(B, C, h, w)`` level (channel 0 depth) -> ``(B, C, ceil(h/2), ceil(w/2))``: each
    texel the depth-weighted average of its 2 x 2 block (step 1 of the module)."""
    h, w = level.shape[-2:]
    padded = F.pad(level, (0, w % 2, 0, h % 2), mode="replicate")  # odd sizes repeat their edge
    blocks = padded.unfold(2, 2, 2).unfold(3, 2, 2).flatten(-2)  # (B, C, h', w', 4)
    depth = blocks[:, :1]  # (B, 1, h', w', 4)
    far = depth.amax(dim=-1, keepdim=True)
    reach = MIP_DEPTH_RANGE * radius.view(-1, 1, 1, 1, 1)  # (B, 1, 1, 1, 1) scene units
    weight = ((reach - (far - depth)) / (MIP_FADE * reach)).clamp(0.0, 1.0)  # the farthest texel weighs 1
    return (weight * blocks).sum(dim=-1) / weight.sum(dim=-1)


def depth_atlas(image: Tensor, radius: Tensor, levels: int) -> Tensor:
    """The tap image's MIP levels ``0 .. levels`` in one atlas (:func:`atlas_layout`).

    Args:
        image: ``(B, C, H, W)`` the depth (channel 0, scene units, background filled far),
            the foreground mask and ``C - 2`` channels more
            (:func:`~ssao_torch.methods.taps.tap_image`).
        radius: ``(B,)`` world radius (scene units, > 0): the prefilter's depth range.
        levels: highest level, >= 1.

    Returns:
        ``(B, C, H', W')``: level 0 (``image`` itself) at rows ``[0, H)``, columns ``[0,
        W)``; texels outside every level are 0 and never read.
    """
    _, _, h, w = image.shape
    place, (rows, columns) = atlas_layout(h, w, levels)
    coarse, level = [], image
    below = place[1][2]
    for _ in range(levels):
        level = _halve(level, radius)
        coarse.append(F.pad(level, (0, 0, 0, below - level.shape[2])))  # (B, C, below, w_m)
    strip = torch.cat(coarse, dim=3)  # (B, C, below, sum w_m)
    return torch.cat((F.pad(image, (0, columns - w)), F.pad(strip, (0, columns - strip.shape[3]))), dim=2)


def snap_weight(frac: Tensor, ops: Ops) -> Tensor:
    """Weight of the upper of two neighbours at fraction ``frac`` in [0, 1) between them.

    Hard mode: ``frac > 1/2`` (a bool tensor: rounding to the nearest; the hard step's ends
    are exactly 0 and 1, and the comparison is exact); soft mode: a smooth
    step of ``frac - 1/2`` rescaled to go exactly from 0 at ``frac = 0`` to 1 at ``frac =
    1``, so that a blend of neighbours is continuous where the pair changes.

    Args:
        frac: any shape, in [0, 1] (pixels or levels; the step's scale is 1).

    Returns:
        ``frac``'s shape, in [0, 1].
    """
    if not ops.soft:
        return frac > 0.5
    ends = ops.step(torch.tensor([-0.5, 0.5], dtype=frac.dtype, device=frac.device))
    return (ops.step(frac - 0.5) - ends[0]) / (ends[1] - ends[0])


def tap_level(reach: Tensor, offset: float, levels: int) -> Tensor:
    """``clamp(log2 reach - offset, 0, levels)``: a tap's continuous MIP level (XeGTAO).

    Args:
        reach: any shape, the tap's distance from its pixel in pixels (>= 0).
        offset: ``mip_offset``, in octaves; levels: the highest level.
    """
    return (torch.log2(reach.clamp_min(1e-6)) - offset).clamp(0.0, float(levels))


def _read_level(atlas: Tensor, tables: Tensor, u: Tensor, v: Tensor, level: Tensor) -> Tensor:
    """Bilinear reads of level ``level`` (whole numbers) at full-resolution pixel ``(u, v)``,
    clamped to the level's outermost texel centres; ``tables``: ``(4, L + 1)`` each level's
    row, column, rows and columns (:func:`atlas_layout`). Returns ``(B, T, C, h, W)``."""
    row, column, rows, columns = tables[:, level.long()]  # (B, T, h, W) each
    scale = torch.exp2(-level)  # level texels per pixel
    lu = torch.minimum(((u + 0.5) * scale - 0.5).clamp_min(0.0), columns - 1.0)  # level texel coordinates
    lv = torch.minimum(((v + 0.5) * scale - 0.5).clamp_min(0.0), rows - 1.0)
    return read_pixels(atlas, lu + column, lv + row)


def read_levels(atlas: Tensor, size: tuple[int, int], levels: int, offset: float, u: Tensor, v: Tensor,
                reach: Tensor, ops: Ops) -> Tensor:
    """The taps' reads, each from the level its distance picks (step 3 of the module).

    Args:
        atlas: ``(B, C, H', W')`` :func:`depth_atlas` of an ``(H, W) = size`` image.
        levels: its highest level; offset: ``mip_offset`` (octaves).
        u, v: ``(B, T, h, W)`` the taps' full-resolution pixel coordinates (column, row).
        reach: ``(B, T, h, W)`` their distance from their pixel in pixels.
        ops: hard mode reads the nearest level, soft mode blends the two around it.

    Returns:
        ``(B, T, C, h, W)``, as :func:`~ssao_torch.sampling.sample_lines`.
    """
    place, _ = atlas_layout(*size, levels)
    tables = torch.tensor(place, dtype=u.dtype, device=u.device).T  # (4, L + 1)
    x = tap_level(reach, offset, levels)  # (B, T, h, W)
    low = torch.floor(x).detach()
    upper = snap_weight(x - low, ops)
    if not ops.soft:
        return _read_level(atlas, tables, u, v, low + upper)
    near = _read_level(atlas, tables, u, v, low)
    far = _read_level(atlas, tables, u, v, (low + 1.0).clamp_max(float(levels)))
    return torch.lerp(near, far, upper.unsqueeze(2))
