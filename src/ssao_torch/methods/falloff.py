"""Tap weights: the falloff with distance (XeGTAO's "EffectFalloffRange", Strugar and McCalla
2021) times each tap's on-screen and foreground terms. Shared by ``"gtao"`` and ``"bitmask"``.
"""

from __future__ import annotations

from torch import Tensor

from ..ops import Ops
from ..settings import is_plain
from .taps import SliceTaps

__all__ = ["falloff_weight", "tap_weight"]


def falloff_weight(distance: Tensor, radius: Tensor, falloff: float | Tensor, ops: Ops) -> Tensor:
    """Weight of a tap at view-space ``distance``: 1 within ``(1 - falloff) radius``, linear to
    0 at ``radius`` (XeGTAO's "EffectFalloffRange"), a step at ``radius`` for falloff 0.

    Args:
        distance: ``(..., B, T, H, W)`` scene units; radius: ``(B,)``.

    Returns:
        ``(..., B, T, H, W)`` in [0, 1] (soft mode: smooth, about it).
    """
    inside = 1.0 - distance / radius.view(-1, 1, 1, 1)  # (..., B, T, H, W): 1 at the point, 0 at radius
    f = falloff
    if is_plain(f, 0.0):
        return ops.step(inside)
    return ops.clamp(inside, 0.0, f) / f


def tap_weight(taps: SliceTaps, distance: Tensor, radius: Tensor, falloff: float | Tensor, ops: Ops) -> Tensor:
    """``falloff_weight(distance, ...) * taps.weight``: ``(C, B, T, H, W)``.

    With ``falloff`` 0 the falloff is the step ``[distance < radius]`` (soft:
    ``sigmoid((radius - distance) / (tau radius))``, the same function as
    :func:`falloff_weight`'s), made in hard mode with the taps' own steps as one mask.
    """
    if is_plain(falloff, 0.0):
        r = radius.view(-1, 1, 1, 1)
        return taps.weight_with((r, distance, r))
    return falloff_weight(distance, radius, falloff, ops) * taps.weight
