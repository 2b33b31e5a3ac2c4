"""The shaped intermediates every method receives (cf. pytorch3d's ``Fragments``).

``api.py`` validates the user's tensors and builds one :class:`Frame`; methods read it and
never re-validate. All tensors share one floating dtype (float32 or float64) and device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .camera import (
    depth_to_points,
    fill_background,
    normals_from_depth,
    orient_normals,
    pixels_per_unit,
    valid_mask,
    view_directions,
)
from . import native, normals_native
from .sampling import fast_row_chunks

__all__ = ["Frame", "build_frame"]


@dataclass(frozen=True)
class Frame:
    """One batch of views, ready for a method.

    Attributes:
        depth: ``(B, 1, H, W)`` linear depth, background filled far behind the scene
            (finite everywhere, no gradient into background pixels).
        valid: ``(B, 1, H, W)`` bool, True on foreground pixels.
        points: ``(B, 3, H, W)`` view-space positions.
        normals: ``(B, 3, H, W)`` unit normals facing the camera (given or reconstructed),
            or None for a method that does not use normals (nothing is computed for it).
        K: ``(B, 3, 3)`` intrinsics in pixels.
        k_inv: ``(B, 3, 3)`` their inverse (computed once: methods that work in bands of rows
            need it per band, and a value cached lazily inside a checkpointed band would not
            be recomputed with it).
        pixels_per_unit: ``(B, 1, H, W)`` pixels spanned by one scene unit at each pixel.
        orthographic: the camera is orthographic.
    """

    depth: Tensor
    valid: Tensor
    points: Tensor
    normals: Tensor | None
    K: Tensor
    k_inv: Tensor
    pixels_per_unit: Tensor
    orthographic: bool = False

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """``(B, 1, H, W)``."""
        return tuple(self.depth.shape)


_NORMAL_FLOATS = 64  # floats per pixel normals_from_depth holds at its peak (about a dozen 3-vectors)


def _normals_in_bands(points: Tensor, valid: Tensor, orthographic: bool) -> Tensor:
    """:func:`~ssao_torch.camera.normals_from_depth` in bands of rows (:func:`~ssao_torch.sampling.fast_row_chunks`).

    Each band is computed with two rows of its neighbours on either side (the choice of a
    one-sided difference reads two rows each way), so the result is the whole image's, with
    the temporaries of one band at a time. Without a gradient the native kernel computes
    them where it applies (:mod:`ssao_torch.normals_native`: the same normals, to float rounding).

    Args:
        points: ``(B, 3, H, W)``; valid: ``(B, 1, H, W)`` bool.

    Returns:
        ``(B, 3, H, W)`` unit normals.
    """
    b, _, h, w = points.shape
    far = points.detach().abs().amax() * 1e3 + 1.0
    if native.wanted() and normals_native.applies(points, valid):
        n = normals_native.native_normals(points, valid, orthographic, far)
        if n is not None:
            return n
    bands = fast_row_chunks(h, b * w * _NORMAL_FLOATS * points.element_size())
    parts = []
    for start, stop in bands:
        lo, hi = max(0, start - 2), min(h, stop + 2)
        n = normals_from_depth(points[:, :, lo:hi], valid[:, :, lo:hi], orthographic=orthographic, far=far)
        parts.append(n[:, :, start - lo:stop - lo])
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)


def build_frame(depth: Tensor, K: Tensor, normals: Tensor | None = None, *,
                orthographic: bool = False, with_normals: bool = True, valid: Tensor | None = None) -> Frame:
    """Mask, fill, unproject and (if not given) reconstruct normals.

    Args:
        depth: ``(B, 1, H, W)`` float32/float64, any values (background = <= 0, NaN, inf).
        K: ``(B, 3, 3)`` same dtype and device.
        normals: optional ``(B, 3, H, W)``; renormalised and flipped towards the camera.
        with_normals: False leaves ``Frame.normals`` None (given normals are ignored): the
            normals are a dozen full-frame temporaries that a method without them need not pay.
        valid: ``(B, 1, H, W)`` bool, :func:`~ssao_torch.camera.valid_mask` of ``depth``
            where the caller has it already (None: computed here).

    Returns:
        A :class:`Frame`.
    """
    valid = valid_mask(depth) if valid is None else valid
    filled = fill_background(depth, valid)
    points = depth_to_points(filled, K, orthographic=orthographic)
    if not with_normals:
        n = None
    elif normals is None:
        n = _normals_in_bands(points, valid, orthographic)
    else:
        safe = torch.where(torch.isfinite(normals), normals, torch.zeros_like(normals))
        n = orient_normals(safe, view_directions(points, orthographic))
    return Frame(
        depth=filled,
        valid=valid,
        points=points,
        normals=n,
        K=K,
        k_inv=torch.linalg.inv(K),
        pixels_per_unit=pixels_per_unit(filled, K, orthographic=orthographic),
        orthographic=orthographic,
    )
