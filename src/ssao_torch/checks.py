"""Checks of user input shared by every entry point: depth, K, radius, normals, max_depth.

Each check raises a ``TypeError`` (wrong kind of object or dtype) or a ``ValueError`` (wrong
shape or value) that names the argument, what was expected and what was given, and returns
the input in the form the methods use. :mod:`ssao_torch.api` and the ground truth
(:mod:`ssao_torch.truth.reference`) read their arguments through these, so both reject the
same mistakes with the same words.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

__all__ = ["LOW_PRECISION", "K_TOLERANCE", "FOCAL_RANGE", "shape_of", "check_image", "check_depth", "check_K",
           "check_focal", "check_radius", "check_max_depth", "check_normals"]

#: Input dtypes computed in float32 (the result is cast back).
LOW_PRECISION = (torch.float16, torch.bfloat16)

#: K's off-pattern entries within this (times max(fx, fy) for K[0, 1] and K[1, 0]) are
#: round-off (an optimiser step, a finite difference) and read as the pattern's 0 and 1.
K_TOLERANCE = 1e-5

#: fx, fy accepted, in pixels (perspective) or pixels per radius (orthographic, in the
#: methods' unit of :mod:`ssao_torch.units`): a field of view from a fraction of a degree
#: up to nearly 180 degrees over thousands of pixels; beyond it the pixel rays overflow.
FOCAL_RANGE = (1e-3, 1e7)


def shape_of(x: Tensor) -> str:
    """``x``'s shape written as in error messages, e.g. ``(2, 1, 48, 64)``."""
    return "(" + ", ".join(str(s) for s in x.shape) + ")"


def check_image(name: str, x: Any, channels: int) -> None:
    """A ``(B, channels, H, W)`` floating tensor, or a TypeError/ValueError naming ``name``."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B, {channels}, H, W), got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(
            f"{name} must be a floating-point tensor (float32, float64, float16 or bfloat16), got {x.dtype}"
        )
    if x.dim() != 4 or x.shape[1] != channels:
        raise ValueError(f"{name} must have shape (B, {channels}, H, W), got {shape_of(x)}")
    if x.shape[0] < 1 or x.shape[2] < 1 or x.shape[3] < 1:
        raise ValueError(f"{name} must have B, H, W >= 1, got shape {shape_of(x)}")


def check_depth(depth: Any, name: str = "depth") -> torch.dtype:
    """Checks ``depth``; returns the dtype the computation runs in."""
    check_image(name, depth, 1)
    return torch.float32 if depth.dtype in LOW_PRECISION else depth.dtype


def check_K(K: Any, batch: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``(3, 3)``, ``(1, 3, 3)`` or ``(B, 3, 3)`` -> ``(B, 3, 3)`` in ``dtype``."""
    if not isinstance(K, Tensor):
        raise TypeError(f"K must be a torch.Tensor of shape (3, 3) or (B, 3, 3), got {type(K).__name__}")
    if not K.is_floating_point():
        raise TypeError(f"K must be a floating-point tensor, got {K.dtype}")
    if K.shape[-2:] != (3, 3) or K.dim() not in (2, 3):
        raise ValueError(f"K must have shape (3, 3) or (B, 3, 3) with B = {batch}, got {shape_of(K)}")
    if K.dim() == 3 and K.shape[0] not in (1, batch):
        raise ValueError(f"K must have shape (3, 3) or ({batch}, 3, 3) to match depth's batch, got {shape_of(K)}")
    if K.device != device:
        raise ValueError(f"K must be on depth's device {device}, got {K.device}")
    K = K.to(dtype)
    if K.dim() == 2:
        K = K.unsqueeze(0)
    K = K.expand(batch, 3, 3)
    kd = K.detach()
    if not bool(torch.isfinite(kd).all()):
        raise ValueError("K must be finite, got NaN or inf entries")
    if not bool(((kd[:, 0, 0] > 0) & (kd[:, 1, 1] > 0)).all()):
        raise ValueError(f"K must have fx > 0 and fy > 0, got fx = {kd[:, 0, 0].tolist()}, fy = {kd[:, 1, 1].tolist()}")
    f = torch.maximum(kd[:, 0, 0], kd[:, 1, 1])
    pattern = [((0, 1), 0.0, f), ((1, 0), 0.0, f), ((2, 0), 0.0, None), ((2, 1), 0.0, None), ((2, 2), 1.0, None)]
    for (i, j), want, relative in pattern:
        tol = K_TOLERANCE * (relative if relative is not None else 1.0)
        off = (kd[:, i, j] - want).abs()
        if not bool((off <= tol).all()):
            raise ValueError(f"K[{i}, {j}] must be {want} (an intrinsics matrix [[fx, 0, cx], [0, fy, cy], "
                             f"[0, 0, 1]], skew unsupported; round-off up to {K_TOLERANCE:g} relative allowed), "
                             f"got {kd[:, i, j].tolist()}")
    # The pattern's entries are set exactly: within round-off the output does not depend on
    # them at all (their gradient is 0, and a finite difference sees no change either).
    zero, one = torch.zeros_like(K[:, 0, 0]), torch.ones_like(K[:, 0, 0])
    rows = (K[:, 0, 0], zero, K[:, 0, 2], zero, K[:, 1, 1], K[:, 1, 2], zero, zero, one)
    return torch.stack(rows, dim=1).view(batch, 3, 3)


def check_focal(K: Tensor, orthographic: bool) -> None:
    """fx, fy of K in the methods' unit (:mod:`ssao_torch.units`) within :data:`FOCAL_RANGE`."""
    lo, hi = FOCAL_RANGE
    kd = K.detach()
    for name, x in (("fx", kd[:, 0, 0]), ("fy", kd[:, 1, 1])):
        if not bool(((x >= lo) & (x <= hi)).all()):
            unit = "pixels per radius (orthographic: fx, fy times the radius)" if orthographic else "pixels"
            raise ValueError(f"K's {name} must be in [{lo:g}, {hi:g}] {unit}, got {x.tolist()}")


def check_radius(radius: Any, batch: int, dtype: torch.dtype, device: torch.device, optional: bool,
                  method: str) -> Tensor | None:
    """A positive float or a tensor of shape (), (1,) or (B,) -> ``(B,)`` (or None)."""
    if radius is None:
        if optional:
            return None
        raise ValueError(f"radius must be a positive number or tensor for method {method!r}, got None")
    if isinstance(radius, bool) or not isinstance(radius, (int, float, Tensor)):
        raise TypeError(f"radius must be a float or a tensor, got {type(radius).__name__}")
    r = radius if isinstance(radius, Tensor) else torch.tensor(float(radius))
    if r.dim() > 1 or (r.dim() == 1 and r.shape[0] not in (1, batch)):
        raise ValueError(f"radius must be a scalar or have shape ({batch},), got shape {shape_of(r)}")
    if isinstance(radius, Tensor) and r.device != device:
        raise ValueError(f"radius must be on depth's device {device}, got {r.device}")
    r = r.to(dtype=dtype, device=device)
    if not bool((torch.isfinite(r.detach()) & (r.detach() > 0)).all()):
        raise ValueError(f"radius must be finite and > 0, got {r.detach().tolist()}")
    return r.reshape(-1).expand(batch)


def check_max_depth(max_depth: Any) -> float | None:
    """None, or a positive number (inf = no limit): depths above it are background."""
    if max_depth is None:
        return None
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, float)):
        raise TypeError(f"max_depth must be a positive float or None, got {type(max_depth).__name__}")
    value = float(max_depth)
    if not value > 0:  # NaN fails too
        raise ValueError(f"max_depth must be > 0 (or None), got {value}")
    return None if math.isinf(value) else value


def check_normals(normals: Any, depth: Tensor) -> None:
    """None, or ``(B, 3, H, W)`` floating normals matching depth's batch, size and device."""
    if normals is None:
        return
    check_image("normals", normals, 3)
    b, _, h, w = depth.shape
    if normals.shape[0] != b or normals.shape[2:] != depth.shape[2:]:
        raise ValueError(f"normals must have shape ({b}, 3, {h}, {w}) to match depth, got {shape_of(normals)}")
    if normals.device != depth.device:
        raise ValueError(f"normals must be on depth's device {depth.device}, got {normals.device}")
