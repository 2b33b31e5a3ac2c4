"""Deterministic per-pixel noise for rotating and jittering sample kernels.

Same seed, same pixel, same channel: same number, on every device and batch size
(the noise depends on pixel coordinates only, never on a random generator's state).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["pixel_noise", "interleaved_gradient_noise"]

_MASK32 = 0xFFFFFFFF


def _hash32(x: Tensor) -> Tensor:
    """A 32-bit integer mixing function (lowbias32, C. Wellons), on int64 tensors."""
    x = x & _MASK32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & _MASK32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & _MASK32
    x = x ^ (x >> 16)
    return x


def _row_range(height: int, rows: tuple[int, int] | None, device) -> Tensor:
    """``(h,)`` int64 row indices: all ``height`` rows, or ``rows = (start, stop)``."""
    start, stop = (0, height) if rows is None else rows
    if not 0 <= start < stop <= height:
        raise ValueError(f"rows must be (start, stop) with 0 <= start < stop <= {height}, got {rows}")
    return torch.arange(start, stop, device=device, dtype=torch.int64)


def pixel_noise(height: int, width: int, *, channels: int = 1, seed: int = 0,
                dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
                rows: tuple[int, int] | None = None) -> Tensor:
    """White noise, uniform in [0, 1), hashed from (seed, channel, row, column).

    ``rows = (start, stop)`` computes those rows of the image's noise only.

    Returns:
        ``(channels, H, W)`` (``H = stop - start`` with ``rows``).

    Example:
        >>> a = pixel_noise(4, 5, channels=2, seed=3)
        >>> bool(torch.equal(a, pixel_noise(4, 5, channels=2, seed=3))), tuple(a.shape)
        (True, (2, 4, 5))
        >>> bool((a >= 0).all() and (a < 1).all())
        True
    """
    c = torch.arange(channels, device=device, dtype=torch.int64).view(-1, 1, 1)
    v = _row_range(height, rows, device).view(1, -1, 1)
    u = torch.arange(width, device=device, dtype=torch.int64).view(1, 1, -1)
    key = _hash32(torch.full((), int(seed), dtype=torch.int64, device=device) * 0x9E3779B1 + c)
    key = _hash32(key ^ (v * 0x85EBCA6B))
    key = _hash32(key ^ (u * 0xC2B2AE35))
    return (key >> 8).to(dtype) / float(1 << 24)


def interleaved_gradient_noise(height: int, width: int, *, seed: int = 0,
                               dtype: torch.dtype = torch.float32,
                               device: torch.device | str | None = None,
                               rows: tuple[int, int] | None = None) -> Tensor:
    """Interleaved gradient noise (Jimenez 2014), the low-discrepancy noise of GTAO.

    ``frac(52.9829189 * frac(0.06711056 u + 0.00583715 v))`` with the pixel shifted by a
    seed-dependent offset. It spreads well under a small spatial filter. ``rows = (start,
    stop)`` computes those rows of the image's noise only.

    Returns:
        ``(1, H, W)`` in [0, 1) (``H = stop - start`` with ``rows``).
    """
    v = _row_range(height, rows, device).to(torch.float64).view(-1, 1)
    u = torch.arange(width, device=device, dtype=torch.float64).view(1, -1)
    u = u + 5.588238 * (seed % 4096)
    v = v + 5.588238 * (seed // 4096 % 4096)
    inner = torch.frac(0.06711056 * u + 0.00583715 * v)
    return torch.frac(52.9829189 * inner).to(dtype).unsqueeze(0)
