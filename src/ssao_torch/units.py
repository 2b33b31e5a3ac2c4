"""The unit the methods compute in: depth and radius divided by a per-view scale.

Ambient occlusion is invariant to scaling the scene (depth) and the radius together. The
methods compute in a unit where that invariance holds numerically too: :func:`unit_scale`
picks per batch item the power of two nearest the radius (or, without a radius, nearest the
median valid depth), and :func:`to_units` divides depth and radius by it and multiplies an
orthographic camera's ``fx, fy`` (pixels per scene unit) by it. A power of two divides
exactly, so a radius of 1 (or of any power of two) computes as before; a scene of scale
``1e20`` or ``1e-20`` computes on values of order 1 and neither overflows nor underflows.

Depths far outside the scale are background (:func:`usable`): in the methods' unit a valid
depth lies in ``[2**-DEPTH_EXPONENT, 2**DEPTH_EXPONENT]`` (about ``2.3e-10`` to ``4.3e9``
radii). Beyond the upper bound a radius covers far less than a pixel and squared distances
would overflow float32; below the lower bound (subnormal depths among them) the pixel
footprint ``f / z`` overflows. A sky stored as a huge finite constant (``FLT_MAX``,
``1e30``) is therefore background without ``max_depth``; so is, at any radius, a depth
within a factor :data:`SKY_FACTOR` of its dtype's largest finite value (a sky written as
``FLT_MAX`` beside a scene whose radius is itself huge, where ``2**DEPTH_EXPONENT`` radii
reach past it).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .camera import valid_mask

__all__ = ["DEPTH_EXPONENT", "SKY_FACTOR", "unit_scale", "usable", "to_units"]

#: a depth is valid within ``2**-DEPTH_EXPONENT .. 2**DEPTH_EXPONENT`` times the view's scale.
DEPTH_EXPONENT = 32

#: a depth above its dtype's largest finite value over this factor is background (a sky sentinel)
SKY_FACTOR = 2.0


def _nearest_power_of_two(x: Tensor) -> Tensor:
    """``2**round(log2 x)`` of positive finite ``x`` (no gradient), computed in float64."""
    e = torch.round(torch.log2(x.detach().to(torch.float64)))
    return torch.exp2(e).to(x.dtype)


def unit_scale(depth: Tensor, valid: Tensor, radius: Tensor | None) -> Tensor:
    """The per-view scale of the methods' unit (a constant: no gradient).

    Args:
        depth: ``(B, 1, H, W)``; valid: ``(B, 1, H, W)`` bool (finite, > 0, under max_depth).
        radius: ``(B,)`` positive finite radius, or None.

    Returns:
        ``(B,)`` powers of two: nearest the radius; without a radius nearest the median
        valid depth of the view (1 for a view without valid pixels).

    Example:
        >>> unit_scale(torch.ones(1, 1, 2, 2), torch.ones(1, 1, 2, 2, dtype=torch.bool), torch.tensor([0.3])).tolist()
        [0.25]
    """
    if radius is not None:
        return _nearest_power_of_two(radius)
    d = torch.where(valid, depth.detach(), torch.full((), float("nan"), dtype=depth.dtype, device=depth.device))
    med = torch.nanmedian(d.flatten(1), dim=1).values  # (B,), NaN where nothing is valid
    med = torch.where(torch.isfinite(med) & (med > 0), med, torch.ones_like(med))
    return _nearest_power_of_two(med)


def usable(depth_in_units: Tensor) -> Tensor:
    """``(B, 1, H, W)`` bool: finite and within ``2**-DEPTH_EXPONENT .. 2**DEPTH_EXPONENT``
    (two comparisons: NaN fails both, an infinity one).

    Example:
        >>> usable(torch.tensor([1.0, 0.0, -1.0, float("nan"), float("inf"), 2.0 ** 40])).tolist()
        [True, False, False, False, False, False]
    """
    lo, hi = 2.0 ** -DEPTH_EXPONENT, 2.0 ** DEPTH_EXPONENT
    return (depth_in_units >= lo) & (depth_in_units <= hi)


def to_units(depth: Tensor, K: Tensor | None, radius: Tensor | None, *, max_depth: float | None = None,
             orthographic: bool = False) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor]:
    """Depth, K and radius in the methods' unit, background set to 0.

    Args:
        depth: ``(B, 1, H, W)`` scene units, any values; K: ``(B, 3, 3)`` pixels (None
            for a caller without a camera: returned as is);
        radius: ``(B,)`` scene units or None; max_depth: depths above it are background.
        orthographic: scale ``fx, fy`` (pixels per scene unit) with the unit.

    Returns:
        ``depth, K, radius, scale``: depth ``(B, 1, H, W)`` with background exactly 0 (and
        no gradient into it), K ``(B, 3, 3)``, radius ``(B,)`` or None, scale ``(B,)``.
        Gradients flow to the inputs through every returned value.
    """
    valid = valid_mask(depth) & (depth <= torch.finfo(depth.dtype).max / SKY_FACTOR)
    if max_depth is not None:
        valid = valid & (depth <= max_depth)
    scale = unit_scale(depth, valid, radius)
    s = scale.view(-1, 1, 1, 1)
    safe = torch.where(valid, depth, torch.ones((), dtype=depth.dtype, device=depth.device)) / s
    keep = valid & usable(safe)
    out = torch.where(keep, safe, torch.zeros((), dtype=depth.dtype, device=depth.device))
    r = None if radius is None else radius / scale
    if orthographic and K is not None:
        factor = torch.ones_like(K.detach())
        factor[:, 0, 0] = scale
        factor[:, 1, 1] = scale
        K = K * factor  # fx * scale, fy * scale: pixels per unit; cx, cy stay in pixels
    return out, K, r, scale
