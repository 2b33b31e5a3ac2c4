"""Point taps: view-space sample points projected with ``K`` and read from the depth buffer.

Shared by the sphere kernel of ``"crytek"`` (Mittring 2007) and the normal-oriented
hemisphere kernel of ``"hemisphere"`` (Filion and McNaughton 2008): both place a fixed kernel
of 3-D offsets around each pixel's point, read the buffer's depth where each offset projects,
and compare. This module sizes their chunks (samples and rows) under the memory budget and
reads the buffer.

It also holds what the fused path of the point-tap methods (``auerbach``, ``crytek``,
``hemisphere``, ``sao``, ``learned``) shares. Each method runs its per-chunk kernel through
:func:`ssao_torch.sampling.fused` (``torch.compile``, forward and, through AOTAutograd,
backward; eager with one warning where compilation fails) when
:func:`ssao_torch.sampling.get_compile` is on; :func:`read_pixels` (through :func:`depth_at`)
read the buffer without the host synchronisation of the eager band search, so that a kernel
traces as one graph.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ..frame import Frame
from ..sampling import _safe_grid, equal_row_chunks, row_chunks, sample_offsets

__all__ = ["CHUNK", "VALUES_PER_TAP", "KERNEL_SEED", "sample_chunks", "pixel_rows", "depth_at", "read_pixels",
           "read_interleaved"]

#: samples per chunk: the taps of one chunk are read in one grid_sample call per chunk of
#: rows (:func:`pixel_rows`), and their votes summed before the next chunk
CHUNK = 8

#: values held per tap and pixel while a chunk is computed (sample point 3, offsets 2,
#: grid 2, the read depth, the comparisons, and what autograd keeps): an estimate that
#: sizes the row chunks under the memory budget
VALUES_PER_TAP = 24

#: the fixed seed of every kernel (the per-pixel rotation has its own ``seed`` setting)
KERNEL_SEED = 2007


def sample_chunks(samples: int) -> list[slice]:
    """Slices of at most :data:`CHUNK` samples covering ``range(samples)``."""
    return [slice(i, min(i + CHUNK, samples)) for i in range(0, samples, CHUNK)]


def pixel_rows(frame: Frame, samples: int, equal: bool = False) -> list[tuple[int, int]]:
    """Chunks of output rows whose intermediates, for one chunk of samples, fit the budget.

    The budget is :func:`ssao_torch.sampling.get_memory_budget`; a tap of a pixel holds some
    :data:`VALUES_PER_TAP` values at once (forward and what autograd keeps).

    Args:
        frame: the views; samples: the kernel's sample count.
        equal: chunks of one height (:func:`~ssao_torch.sampling.equal_row_chunks`, the last
            overlapping the one before), for the fused path, whose static shapes would
            compile a shorter last chunk a second time; join the chunks' results with
            :func:`~ssao_torch.sampling.join_rows`.

    Returns:
        ``(start, stop)`` row ranges covering the image (see :func:`~ssao_torch.sampling.row_chunks`).
    """
    b, _, h, w = frame.shape
    taps = min(CHUNK, samples)
    chunks = equal_row_chunks if equal else row_chunks
    return chunks(h, b * taps * w * VALUES_PER_TAP * frame.depth.element_size())


def depth_at(depth: Tensor, K: Tensor, orthographic: bool, points: Tensor, z_p: Tensor,
             rows: tuple[int, int] | None) -> Tensor:
    """Project view-space sample points with ``K`` and read the depth buffer there.

    Args:
        depth: ``(B, 1, H, W)`` the buffer; K: ``(B, 3, 3)``; points: ``(B, C, 3, h, W)``
            sample points of the pixels of some output rows; z_p: ``(B, 1, h, W)`` those
            pixels' depth.
        rows: ``(start, stop)``, those rows, for the eager path (it reads only the band of
            input rows the taps reach); None for the fused path (:func:`read_pixels` of the
            whole buffer, no host read-back; equal within float rounding).

    Returns:
        ``(B, C, h, W)`` buffer depth at each point's projection (bilinear, clamp-to-edge).
        A point with ``z <= 0`` is projected through a denominator guarded at 1e-3 of its
        pixel's depth (a finite offset; its own depth is in front of every surface anyway).
    """
    b, c, _, h, w = points.shape
    K = K.view(b, 1, 3, 3, 1, 1)
    x, y, z = points[:, :, 0], points[:, :, 1], points[:, :, 2]  # (B, C, h, W)
    if orthographic:
        inv_z = torch.ones_like(z)
    else:
        inv_z = 1.0 / torch.clamp_min(z, 1e-3 * z_p.detach())  # numerical guard, not a model clamp
    u = (K[:, :, 0, 0] * x + K[:, :, 0, 1] * y) * inv_z + K[:, :, 0, 2]  # (B, C, h, W) pixels
    v = K[:, :, 1, 1] * y * inv_z + K[:, :, 1, 2]
    if rows is None:
        return read_pixels(depth, u, v)[:, :, 0]
    start, stop = rows
    grid_v, grid_u = torch.meshgrid(torch.arange(start, stop, dtype=z.dtype, device=z.device),
                                    torch.arange(w, dtype=z.dtype, device=z.device), indexing="ij")
    offsets = torch.stack((u - grid_u, v - grid_v), dim=-1)  # (B, C, h, W, 2)
    return sample_offsets(depth, offsets, rows=rows)[:, :, 0]


def read_pixels(image: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """Bilinear reads of the whole image at absolute pixel coordinates (clamp-to-edge).

    The convention of :func:`ssao_torch.sampling.sample_offsets` (centres at integers) over
    the full image: no band of input rows is searched, so there is no host synchronisation
    and the read traces into a compiled graph. Coordinates that are NaN or far off the image
    read the edge texel, as the samplers' safe grid does.

    Eager, it is one ``grid_sample`` call. Inside a compiled graph without autograd (the
    fused forward of :func:`ssao_torch.sampling.fused` under ``torch.no_grad()``) it is the
    same bilinear read written as four gathers (:func:`_gather_bilinear`): inductor fuses
    those with the arithmetic around them, where its ``grid_sample`` stores the normalised
    grid interleaved first and then reads it in a loop that does not vectorise. A graph with
    a backward pass keeps ``grid_sample`` (inductor's code for the gathers' backward, a
    scatter, failed to compile in this torch). The two agree within float rounding
    (tests/test_point_taps.py, tests/test_compile_points.py).

    Args:
        image: ``(B, C, H, W)``; u, v: ``(B, S, h, W)`` pixel coordinates (column, row).

    Returns:
        ``(B, S, C, h, W)``.
    """
    if torch.compiler.is_compiling() and not torch.is_grad_enabled():
        return _gather_bilinear(image, u, v)
    b, c, height, width = image.shape
    s, h, w = u.shape[1:]
    gu = (2.0 * u + 1.0) / width - 1.0
    gv = (2.0 * v + 1.0) / height - 1.0
    grid = torch.stack((gu, gv), dim=-1).reshape(b, s * h, w, 2)  # a temporary of this call
    grid = _safe_grid(grid, fresh=True)
    out = F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out.view(b, c, s, h, w).transpose(1, 2)


def _gather_bilinear(image: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """:func:`read_pixels` as ``grid_sample(padding_mode="border")`` computes it, in gathers.

    Each coordinate is clamped to the outermost texel centres (border padding: no gradient
    in the coordinate beyond them; NaN reads the last texel, as :func:`read_pixels`' grid
    maps it off the image), then the four texels around it are weighted as ``grid_sample``
    weighs them (north-west, north-east, south-west, south-east).

    Args:
        image: ``(B, C, H, W)``; u, v: ``(B, S, h, W)`` pixel coordinates (column, row).

    Returns:
        ``(B, S, C, h, W)``.
    """
    b, c, height, width = image.shape
    s, h, w = u.shape[1:]
    x, y, x0, y0, (ix0, ix1, iy0, iy1) = _texel_corners(u, v, height, width)
    wx0, wy0 = (x0 + 1.0) - x, (y0 + 1.0) - y  # weights of column x0 and of row y0
    wx1, wy1 = x - x0, y - y0  # of column x0 + 1 and of row y0 + 1 (0 at the last texel)
    flat = image.reshape(b, c, height * width)

    def texel(iy: Tensor, ix: Tensor, weight: Tensor) -> Tensor:  # (B, C, S h W)
        index = (iy * width + ix).reshape(b, 1, s * h * w).expand(b, c, s * h * w)
        return torch.gather(flat, 2, index) * weight.reshape(b, 1, s * h * w)

    out = (texel(iy0, ix0, wx0 * wy0) + texel(iy0, ix1, wx1 * wy0)
           + texel(iy1, ix0, wx0 * wy1) + texel(iy1, ix1, wx1 * wy1))
    return out.view(b, c, s, h, w).transpose(1, 2)


def _texel_corners(u: Tensor, v: Tensor, height: int, width: int):
    """The clamp-to-edge bilinear read's coordinates, shared by :func:`_gather_bilinear` and
    :func:`read_interleaved`: ``u, v`` clamped to the outermost texel centres (NaN to the
    last texel) as ``x, y``; their floors ``x0, y0`` (no gradient); and the four texels'
    columns and rows ``(ix0, ix1, iy0, iy1)`` as int64, the second of each clamped to the
    image. Every tensor has ``u``'s shape."""
    x = torch.nan_to_num(u, nan=float(width)).clamp(0.0, width - 1.0)
    y = torch.nan_to_num(v, nan=float(height)).clamp(0.0, height - 1.0)
    x0, y0 = torch.floor(x).detach(), torch.floor(y).detach()
    ix0, iy0 = x0.long(), y0.long()
    return x, y, x0, y0, (ix0, (ix0 + 1).clamp_max(width - 1), iy0, (iy0 + 1).clamp_max(height - 1))


def read_interleaved(texels: Tensor, u: Tensor, v: Tensor) -> tuple[Tensor, ...]:
    """:func:`read_pixels` of a multi-channel image stored with its channels interleaved, one
    tensor per channel: the form of the read that inductor fuses into one loop over the taps.

    For a compiled graph without autograd (a gather's backward does not compile, see
    :func:`read_pixels`). A tap's ``C`` channels are neighbours in memory, so one index per
    texel serves them all; the index is computed inside the loop (no tap-sized index tensor
    is stored) and every result is ``(B, S, h, W)``, the taps' own shape, so the arithmetic
    that follows fuses with the reads. Where :func:`_gather_bilinear` gathers a channel
    dimension and inductor then stores the indices and weights of every texel between loops,
    this stores none of them. Clamp-to-edge as :func:`read_pixels` (coordinates clamped to
    the outermost texel centres, NaN read as the last texel), and the bilinear blend as two
    linear interpolations along ``u`` and one along ``v``: equal to :func:`read_pixels`
    within float rounding (tests/test_point_taps.py).

    Args:
        texels: ``(B, H, W, C)`` contiguous (``image.permute(0, 2, 3, 1).contiguous()``);
            u, v: ``(B, S, h, W)`` pixel coordinates (column, row).

    Returns:
        ``C`` tensors ``(B, S, h, W)``, the channels in order.
    """
    b, height, width, c = texels.shape
    flat = texels.reshape(b, height * width * c)
    x, y, x0, y0, (ix0, ix1, iy0, iy1) = _texel_corners(u, v, height, width)
    fx, fy = x - x0, y - y0  # in [0, 1): the weights of column x0 + 1 and of row y0 + 1
    row0, row1 = iy0 * width, iy1 * width
    corners = [((row + ix) * c).reshape(b, -1) for row, ix in ((row0, ix0), (row0, ix1), (row1, ix0), (row1, ix1))]
    out = []
    for k in range(c):
        nw, ne, sw, se = (torch.gather(flat, 1, corner + k).view(u.shape) for corner in corners)
        north, south = nw * (1.0 - fx) + ne * fx, sw * (1.0 - fx) + se * fx
        out.append(north * (1.0 - fy) + south * fy)
    return tuple(out)
