"""Occluders: the part of each tap's occluder that lies inside the ball of the radius.

A tap's occluder is the segment behind its surface point along its eye ray, of a given
view-space thickness (the visibility bitmask's thick depth buffer; Therrien, Levesque, Gilet
2023) or unbounded (the infinite-thickness height field). Shared by ``"gtao"`` (its
``solid_behind`` rule) and ``"bitmask"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..ops import Ops
from .slices import Slice, projections
from .taps import SliceTaps

__all__ = ["OccluderSpan", "occluder_in_ball"]


def _smooth_min(a: Tensor, b: Tensor, ops: Ops, scale: Tensor) -> Tensor:
    """``min(a, b) = a - relu(a - b)``: smooth in soft mode (``scale`` in scene units)."""
    return a - ops.relu(a - b, scale=scale)


@dataclass(frozen=True)
class OccluderSpan:
    """The part inside the ball of each tap's occluder (:func:`occluder_in_ball`), by its
    projections on the slice's ``d`` and ``v``; every tensor ``(C, B, T, H, W)``.

    Attributes:
        front_d, front_v: ``front . d`` and ``front . v``, with ``front`` the offset from the
            point to the first point of the occluder inside the ball (outside it: near the
            occluder's nearest point).
        back_d, back_v: the same for the last point inside the ball.
        front_dist2: ``|front|^2``.
        near: the distance from the point to the occluder (``>= radius``: it misses the ball).
    """

    front_d: Tensor
    front_v: Tensor
    back_d: Tensor
    back_v: Tensor
    front_dist2: Tensor
    near: Tensor


def occluder_in_ball(sl: Slice, taps: SliceTaps, radius: Tensor, ops: Ops,
                     thickness: Tensor | None) -> OccluderSpan:
    """The part inside the ball of ``radius`` of each tap's occluder: the segment from the
    tap's surface point along its own eye ray, ``thickness`` deep in view-space z (the solid
    a depth buffer with that thickness describes), or unbounded (``thickness=None``, the
    infinite-thickness height field's solid).

    With the segment ``surface + t ray`` (``ray`` the unit eye ray, :attr:`SliceTaps.ray`),
    ``t`` in ``[0, length]``, and ``entry, exit = -along -+ root`` where it crosses the
    sphere, the part inside is ``t`` in ``[max(0, entry), min(length, exit)]``; the nearest
    point to the pixel's point is at ``t = clamp(-along, 0, length)``. Minima and maxima are
    smooth in soft mode. Everything is computed from projections (``delta . ray``,
    ``delta . d``, ``ray . d``, ...), not from the 3-vectors.

    Args:
        sl: the slice (its band's frame); taps: a chunk of its taps; radius: ``(B,)``; ops:
            the operator set.
        thickness: ``(B, 1, 1, 1)`` scene units of view-space z, or ``(C, B, T, H, W)`` one
            per tap candidate (a thickness map read at the taps), or None (unbounded).

    Returns:
        An :class:`OccluderSpan`.
    """
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    dx, dy, dz = taps.parts  # (C, B, T, H, W) each
    ux, uy, uz = taps.ray  # (B, T, H, W) each, or numbers
    along = dz if taps.rays is None else torch.addcmul(torch.addcmul(dx * ux, dy, uy), dz, uz)  # delta . ray
    dist2 = taps.dist2  # (C, B, T, H, W)
    disc = ops.relu(along * along - dist2 + r * r, scale=r * r)
    root = torch.sqrt(disc.clamp_min(1e-30))  # (C, B, T, H, W)
    end_t = ops.relu(root - along, scale=r)  # the exit, >= 0
    near_t = ops.relu(-along, scale=r)
    if thickness is not None:
        length = thickness * taps.ray_length  # (B, T, H, W): the segment's length along the ray
        end_t = _smooth_min(length, end_t, ops, r)  # min(length, exit)
        near_t = _smooth_min(length, near_t, ops, r)
    begin_t = _smooth_min(end_t, ops.relu(-along - root, scale=r), ops, r)  # max(0, entry), <= end
    delta_d, delta_v = projections(taps.parts, sl.direction, sl.view)  # (C, B, T, H, W)
    if taps.rays is None:  # orthographic: the ray is +z
        ray_d, ray_v = sl.direction[:, 2:3], sl.view[:, 2:3]  # (B, 1, H, W)
    else:
        ray_d, ray_v = projections(taps.ray, sl.direction, sl.view)  # (B, T, H, W)
    return OccluderSpan(
        front_d=torch.addcmul(delta_d, begin_t, ray_d), front_v=torch.addcmul(delta_v, begin_t, ray_v),
        back_d=torch.addcmul(delta_d, end_t, ray_d), back_v=torch.addcmul(delta_v, end_t, ray_v),
        front_dist2=dist2 + begin_t * (2.0 * along + begin_t),
        near=torch.sqrt((dist2 + near_t * (2.0 * along + near_t)).clamp_min(1e-30)),
    )
