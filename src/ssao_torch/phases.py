"""Periodic taps as contiguous reads: an image split into its phase planes.

A kernel whose tap offsets depend on ``(v mod P, u mod P)`` only (an interleaved jitter
pattern, such as the 2008 depth-ratio kernel of Auerbach) reads, for all pixels of one
phase ``(v mod P, u mod P)``, the same tap offsets. Split the image into its ``P x P`` phase planes (plane ``(a, c)`` holds
the pixels ``(P I + a, P J + c)``, a "pixel unshuffle") and one tap of one phase reads
each bilinear corner from a single plane at a single whole shift: for consecutive output
pixels ``j`` the reads are consecutive, so a compiled loop loads them as SIMD vectors
instead of gathering them one by one.

Used inside ``torch.compile`` kernels (:func:`ssao_torch.sampling.compiled`):

1. ``layout = PhaseLayout(h, w, period, reach)``; ``flat = layout.split(image)``;
2. ``corner, frac = layout.tables(tile)`` for the ``(S, P, P, 2)`` tile of pixel offsets;
3. inside the kernel, ``win = windows(flat, layout.hi, layout.wi, layout.row_stride)`` and
   ``bilinear(win, corner, frac, k, whole[k])`` for tap ``k``: ``(B, P P, hi, wi)``, where
   ``whole = whole_axes(frac)`` (taken outside the kernel) lets a tap whose offsets are
   whole pixels in an axis skip that axis's interpolation;
4. ``layout.merge(out)`` back to ``(B, 1, H, W)``.

The planes are cut from the image replicate-padded by at least ``floor(reach) + 1`` pixels,
so bilinear reads up to ``reach`` pixels away equal the clamp-to-edge reads of the texture
convention (a replicated border and a clamped coordinate give the same value); no index
is clamped in the kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["PhaseLayout", "windows", "bilinear", "whole_axes"]


@dataclass(frozen=True)
class PhaseLayout:
    """Where the phase planes of an ``H x W`` image lie in one flat buffer per batch item.

    Attributes:
        height, width: the image size ``H, W`` in pixels.
        period: ``P``, the period of the tap pattern in both axes (pixels).
        reach: the largest ``|offset|`` of any tap, in pixels, in either axis.

    The image is padded to ``P hi x P wi`` (``hi = ceil(H / P)``, ``wi = ceil(W / P)``)
    plus ``margin`` plane texels (``margin P > reach`` pixels) on every side, then
    split into ``P^2`` planes of ``(hi + 2 margin) x (wi + 2 margin)`` texels, plane
    ``a P + c`` after plane ``a P + c - 1``.
    """

    height: int
    width: int
    period: int
    reach: float

    def __post_init__(self) -> None:
        for name in ("height", "width", "period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not (isinstance(self.reach, (int, float)) and 0 <= self.reach < math.inf):
            raise ValueError(f"reach must be a finite number >= 0 (pixels), got {self.reach!r}")

    @property
    def hi(self) -> int:
        """Rows of output per phase plane, ``ceil(H / P)``."""
        return -(-self.height // self.period)

    @property
    def wi(self) -> int:
        """Columns of output per phase plane, ``ceil(W / P)``."""
        return -(-self.width // self.period)

    @property
    def margin(self) -> int:
        """Padding on each side, in plane texels: the least with ``margin P >= floor(reach) + 1``
        (a bilinear read at ``+reach`` also reads the texel after it)."""
        return -(-(math.floor(self.reach) + 1) // self.period)

    @property
    def row_stride(self) -> int:
        """Elements per plane row, ``wi + 2 margin``."""
        return self.wi + 2 * self.margin

    @property
    def plane_size(self) -> int:
        """Elements per plane, ``(hi + 2 margin) (wi + 2 margin)``."""
        return (self.hi + 2 * self.margin) * self.row_stride

    def split(self, image: Tensor) -> Tensor:
        """``(B, 1, H, W)`` image -> ``(B, P^2 plane_size)`` its padded phase planes, flat."""
        b = image.shape[0]
        p, m = self.period, self.margin * self.period
        padded = F.pad(image, (m, m + p * self.wi - self.width, m, m + p * self.hi - self.height), mode="replicate")
        rows, cols = self.hi + 2 * self.margin, self.row_stride
        return padded.view(b, rows, p, cols, p).permute(0, 2, 4, 1, 3).reshape(b, -1)

    def merge(self, out: Tensor) -> Tensor:
        """``(B, P^2, hi, wi)`` per-phase output -> ``(B, 1, H, W)`` the image of it."""
        b, p = out.shape[0], self.period
        full = out.view(b, p, p, self.hi, self.wi).permute(0, 3, 1, 4, 2).reshape(b, 1, p * self.hi, p * self.wi)
        return full[:, :, : self.height, : self.width]

    def tables(self, tile: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """The reads of every tap of every phase.

        Args:
            tile: ``(S, P, P, 2)`` pixel offsets ``(du, dv)`` of tap ``s`` at phase
                ``(v mod P, u mod P)``, ``|du|, |dv| <= reach`` (float64 for exact floors).
            dtype: dtype of the returned fractions (the image's).

        Returns:
            ``corner``: ``(P^2, S, 4)`` int64, where in :func:`windows` tap ``s`` of phase
            ``a P + c`` reads its corners (top-left, top-right, bottom-left, bottom-right);
            ``frac``: ``(P^2, S, 2)`` the bilinear fractions ``(du - floor du, dv - floor dv)``.
        """
        s, p = tile.shape[0], self.period
        if tile.shape != (s, p, p, 2):
            raise ValueError(f"tile must have shape (S, {p}, {p}, 2), got {tuple(tile.shape)}")
        largest = float(tile.abs().max())
        if not largest <= self.reach:  # NaN included: the kernels read without bounds checks
            raise ValueError(f"tile offsets must be finite and within reach {self.reach}, got {largest}")
        tile = tile.to(torch.float64).permute(1, 2, 0, 3).reshape(p * p, s, 2)  # (P^2, S, 2)
        whole = torch.floor(tile)
        phase = torch.arange(p * p, dtype=torch.int64)
        row = (phase // p).view(-1, 1, 1) + whole[..., 1:].long() + torch.tensor([0, 0, 1, 1])  # (P^2, S, 4)
        col = (phase % p).view(-1, 1, 1) + whole[..., :1].long() + torch.tensor([0, 1, 0, 1])
        plane = (row % p) * p + col % p
        corner = (plane * (self.hi + 2 * self.margin) + self.margin + row // p) * self.row_stride
        corner = corner + self.margin + col // p
        return corner, (tile - whole).to(dtype)


def windows(flat: Tensor, hi: int, wi: int, row_stride: int) -> Tensor:
    """Every ``hi x wi`` window of the flat planes, as one overlapping view.

    Args:
        flat: ``(B, L)`` from :meth:`PhaseLayout.split`.
        hi, wi, row_stride: the layout's.

    Returns:
        ``(B, L - (hi - 1) row_stride - (wi - 1), hi, wi)``: ``[b, n, i, j]`` is
        ``flat[b, n + i row_stride + j]``, so indexing dim 1 with a corner of
        :meth:`PhaseLayout.tables` reads one tap of every phase with a whole shift.
    """
    flat = flat.contiguous()  # the windows index its storage from offset 0
    b, length = flat.shape
    return flat.as_strided((b, length - (hi - 1) * row_stride - (wi - 1), hi, wi), (length, 1, row_stride, 1))


def whole_axes(frac: Tensor) -> tuple[tuple[bool, bool], ...]:
    """For each tap, whether its fraction in u and in v is 0 at every phase.

    Args:
        frac: ``(P^2, S, 2)`` the fractions of :meth:`PhaseLayout.tables`.

    Returns:
        ``S`` pairs ``(u whole, v whole)`` of Python bools, for :func:`bilinear` (plain values,
        so a compiled kernel specialises on them instead of branching on tensor data).

    Example:
        >>> whole_axes(torch.tensor([[[0.0, 0.5], [0.0, 0.0]]]))
        ((True, False), (True, True))
    """
    zero = (frac == 0).all(dim=0)  # (S, 2)
    return tuple((bool(u), bool(v)) for u, v in zero.tolist())


def bilinear(win: Tensor, corner: Tensor, frac: Tensor, tap: int,
             whole: tuple[bool, bool] = (False, False)) -> Tensor:
    """Tap ``tap`` of every phase, read bilinearly: ``(B, P^2, hi, wi)``.

    Args:
        win: :func:`windows` of the planes; ``corner``, ``frac``: :meth:`PhaseLayout.tables`.
        whole: the tap's ``(u whole, v whole)`` of :func:`whole_axes`: an axis whose fraction
            is 0 at every phase is not interpolated, which gives the same values
            (``a + 0 (b - a) = a`` for finite texels) from fewer reads.

    The result is a new tensor (never a view of ``win``): callers may change it in place.
    """
    n = corner.shape[0]
    wu, wv = frac[:, tap, 0].view(1, n, 1, 1), frac[:, tap, 1].view(1, n, 1, 1)
    whole_u, whole_v = whole
    a = win[:, corner[:, tap, 0]]
    if whole_u and whole_v:
        return a
    if whole_u:
        return (win[:, corner[:, tap, 2]] - a).mul_(wv).add_(a)
    top = (win[:, corner[:, tap, 1]] - a).mul_(wu).add_(a)  # a + wu (b - a)
    if whole_v:
        return top
    c = win[:, corner[:, tap, 2]]
    bottom = (win[:, corner[:, tap, 3]] - c).mul_(wu).add_(c)
    return bottom.sub_(top).mul_(wv).add_(top)  # top + wv (bottom - top)
