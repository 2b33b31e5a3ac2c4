"""Depth maps of plane arrangements with closed-form depth, for method tests.

Camera: OpenCV at the origin, x right, y down, z forward. A plane is ``n . X = c``; the
depth of pixel (u, v) is ``z = c / (n . K^-1 [u, v, 1])``. An arrangement of planes seen from
inside (a room, a crease, a slot) is the nearest positive hit over its planes.
"""

from __future__ import annotations

import torch

from ssao_torch.camera import intrinsics_from_fov


def rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(3, H, W) directions K^-1 [u, v, 1] (z = 1)."""
    v, u = torch.meshgrid(torch.arange(height, dtype=K.dtype), torch.arange(width, dtype=K.dtype), indexing="ij")
    pix = torch.stack((u, v, torch.ones_like(u))).reshape(3, -1)
    return (torch.linalg.inv(K) @ pix).reshape(3, height, width)


def planes_depth(planes, K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(1, 1, H, W) depth: nearest positive hit over planes [(normal, c), ...]; 0 = no hit."""
    d = rays(K, height, width)
    best = torch.full((height, width), float("inf"), dtype=K.dtype)
    for normal, c in planes:
        n = torch.tensor(normal, dtype=K.dtype).view(3, 1, 1)
        denom = (n * d).sum(0)
        z = torch.where(denom.abs() > 1e-12, c / denom, torch.full_like(denom, -1.0))
        best = torch.where((z > 0) & (z < best), z, best)
    return torch.where(torch.isfinite(best), best, torch.zeros_like(best)).view(1, 1, height, width)


def camera(height: int = 48, width: int = 64, fov: float = 70.0, dtype=torch.float64) -> torch.Tensor:
    return intrinsics_from_fov(fov, height, width, dtype=dtype)


def fronto_plane(height=48, width=64, z=3.0, dtype=torch.float64):
    """A wall facing the camera at depth z: unoccluded everywhere."""
    K = camera(height, width, dtype=dtype)
    return planes_depth([((0.0, 0.0, 1.0), z)], K, height, width), K


def tilted_plane(height=48, width=64, dtype=torch.float64):
    """A single floor plane y = 1 seen at an angle: unoccluded everywhere (a plane)."""
    K = camera(height, width, dtype=dtype)
    return planes_depth([((0.0, 1.0, 0.0), 1.0)], K, height, width), K


def crease(height=48, width=64, dtype=torch.float64):
    """Floor y = 1 meeting a back wall z = 4 in a 90-degree concave crease.

    Returns depth, K, the row of the crease (bottom of the wall) and a floor row far from it.
    """
    K = camera(height, width, dtype=dtype)
    depth = planes_depth([((0.0, 1.0, 0.0), 1.0), ((0.0, 0.0, 1.0), 4.0)], K, height, width)
    crease_row = int(round(float(K[1, 2] + K[1, 1] * 1.0 / 4.0)))  # v of (0, 1, 4)
    return depth, K, crease_row


def slot(height=48, width=64, half_width=0.25, dtype=torch.float64):
    """A narrow slot: floor y = 1, side walls x = +-half_width, back wall z = 6.

    Also returns the open floor (floor plus back wall, no side walls) for comparison.
    """
    K = camera(height, width, dtype=dtype)
    floor, back = ((0.0, 1.0, 0.0), 1.0), ((0.0, 0.0, 1.0), 6.0)
    walls = [((1.0, 0.0, 0.0), half_width), ((-1.0, 0.0, 0.0), half_width)]
    return (planes_depth([floor, back, *walls], K, height, width),
            planes_depth([floor, back], K, height, width), K)


def block_before_wall(height=24, width=32, dtype=torch.float64):
    """A wall at z = 3 with a block face at z = 2.3 over its left third: a depth edge. The
    block's surface is more than R = 0.5 from the wall beside it, but the solid behind it is
    not. Returns depth ``(1, 1, H, W)`` and K ``(1, 3, 3)``."""
    K = camera(height, width, dtype=dtype)
    depth = torch.full((1, 1, height, width), 3.0, dtype=dtype)
    depth[..., : width // 3] = 2.3
    return depth, K.unsqueeze(0)
