"""Point taps: view-space sample points projected with ``K`` and read from the depth buffer.

Shared by the sphere kernel of ``"crytek"`` (Mittring 2007) and the normal-oriented
hemisphere kernel of ``"hemisphere"`` (Filion and McNaughton 2008): both place a fixed kernel
of 3-D offsets around each pixel's point, read the buffer's depth where each offset projects,
and compare. This module sizes their chunks (samples and rows) under the memory budget and
reads the buffer.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..frame import Frame
from ..sampling import row_chunks, sample_offsets

__all__ = ["CHUNK", "VALUES_PER_TAP", "KERNEL_SEED", "sample_chunks", "pixel_rows", "buffer_depth_at"]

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


def pixel_rows(frame: Frame, samples: int) -> list[tuple[int, int]]:
    """Chunks of output rows whose intermediates, for one chunk of samples, fit the budget.

    The budget is :func:`ssao_torch.sampling.get_memory_budget`; a tap of a pixel holds some
    :data:`VALUES_PER_TAP` values at once (forward and what autograd keeps).

    Returns:
        ``(start, stop)`` row ranges covering the image (see :func:`~ssao_torch.sampling.row_chunks`).
    """
    b, _, h, w = frame.shape
    taps = min(CHUNK, samples)
    return row_chunks(h, b * taps * w * VALUES_PER_TAP * frame.depth.element_size())


def buffer_depth_at(frame: Frame, points: Tensor, rows: tuple[int, int]) -> Tensor:
    """Project view-space sample points with ``K`` and read the depth buffer there.

    Args:
        frame: the views; points: ``(B, C, 3, h, W)`` sample points of the pixels of output
            rows ``rows = (start, stop)``, ``h = stop - start``.

    Returns:
        ``(B, C, h, W)`` buffer depth at each point's projection (bilinear, clamp-to-edge).
        A point with ``z <= 0`` is projected through a denominator guarded at 1e-3 of its
        pixel's depth (a finite offset; its own depth is in front of every surface anyway).
    """
    b, c, _, h, w = points.shape
    start, stop = rows
    K = frame.K.view(b, 1, 3, 3, 1, 1)
    x, y, z = points[:, :, 0], points[:, :, 1], points[:, :, 2]  # (B, C, h, W)
    if frame.orthographic:
        inv_z = torch.ones_like(z)
    else:
        guard = 1e-3 * frame.depth[:, :, start:stop].detach()  # (B, 1, h, W)
        inv_z = 1.0 / torch.clamp_min(z, guard)  # numerical guard, not a model clamp
    u = (K[:, :, 0, 0] * x + K[:, :, 0, 1] * y) * inv_z + K[:, :, 0, 2]  # (B, C, h, W) pixels
    v = K[:, :, 1, 1] * y * inv_z + K[:, :, 1, 2]
    grid_v, grid_u = torch.meshgrid(torch.arange(start, stop, dtype=z.dtype, device=z.device),
                                    torch.arange(w, dtype=z.dtype, device=z.device), indexing="ij")
    offsets = torch.stack((u - grid_u, v - grid_v), dim=-1)  # (B, C, h, W, 2)
    return sample_offsets(frame.depth, offsets, rows=rows)[:, :, 0]
