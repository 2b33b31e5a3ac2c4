"""Deterministic per-pixel noise for rotating and jittering sample kernels.

Same seed, same pixel, same channel: same number, on every device and batch size
(the noise depends on pixel coordinates only, never on a random generator's state).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Callable, Hashable

import torch
from torch import Tensor

__all__ = ["pixel_noise", "interleaved_gradient_noise", "remembered"]

_MASK32 = 0xFFFFFFFF

#: elements (all kept tensors together) :func:`remembered` keeps, about 16 MiB of float32:
#: every frame size up to about 1024 x 1024 a method calls repeatedly
REMEMBERED_ELEMENTS = 2 ** 22

_kept: OrderedDict[Hashable, Tensor] = OrderedDict()
_kept_lock = threading.Lock()


def remembered(key: Hashable, make: Callable[[], Tensor]) -> Tensor:
    """``make()``, computed once per ``key`` and kept (least recently used first out, at most
    :data:`REMEMBERED_ELEMENTS` elements in all); a copy is returned, so that a caller may
    change it in place. For a deterministic tensor that depends only on ``key`` (which must
    name its shape, dtype and device) and no gradient: the per-pixel noise every call of a
    method recomputes otherwise, whose hashes cost as much as a small frame's taps."""
    with _kept_lock:
        if key in _kept:
            _kept.move_to_end(key)
            return _kept[key].clone()
    value = make()
    if value.numel() <= REMEMBERED_ELEMENTS and not value.requires_grad:
        with _kept_lock:
            _kept[key] = value
            while sum(t.numel() for t in _kept.values()) > REMEMBERED_ELEMENTS:
                _kept.popitem(last=False)
        return value.clone()
    return value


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
    v = _row_range(height, rows, device)  # checks rows

    def make() -> Tensor:
        c = torch.arange(channels, device=device, dtype=torch.int64).view(-1, 1, 1)
        u = torch.arange(width, device=device, dtype=torch.int64).view(1, 1, -1)
        key = _hash32(torch.full((), int(seed), dtype=torch.int64, device=device) * 0x9E3779B1 + c)
        key = _hash32(key ^ (v.view(1, -1, 1) * 0x85EBCA6B))
        key = _hash32(key ^ (u * 0xC2B2AE35))
        return (key >> 8).to(dtype) / float(1 << 24)

    return remembered(("pixel_noise", height, width, channels, int(seed), dtype, str(v.device), rows), make)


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
