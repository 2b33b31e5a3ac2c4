"""The depth-recovery test cases: shapes on a plane, their footprints and the two starts.

Every shape is an offset added to a fronto-parallel plane at ``z = 2`` (scene units),
negative = towards the camera. Sizes are in pixels of the ``48 x 64``, ``fx = 60`` camera
of :mod:`benchmarks.recovery` and scale with the image, so a smaller image (``--quick``)
holds the same scene at a coarser sampling.

* ``bump``: a Gaussian bump, depth -0.35, sigma 1/8 of the height;
* ``ridge``: a Gaussian ridge across the middle half of the rows, depth -0.3;
* ``box``: a box with sharp edges, depth -0.3 (a quarter of the height by a third of the width);
* ``hole``: the same rectangle pushed back, depth +0.3;
* ``step``: the right half of the middle rows raised by 0.25 (one edge inside the image);
* ``contact``: two boxes side by side, depths -0.2 and -0.4, touching along one column.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["PLANE_Z", "SHAPES", "Case", "make_case", "intrinsics", "footprint_error"]

PLANE_Z = 2.0
SHAPES = ("bump", "ridge", "box", "hole", "step", "contact")
BORDER = 4  # pixels of known plane around the image (removes the offset ambiguity)


def intrinsics(h: int, w: int) -> Tensor:
    """``(3, 3)`` pinhole intrinsics with ``fx = fy = 60 * h / 48`` and the centre in the middle."""
    f = 60.0 * h / 48.0
    return torch.tensor([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def _offset(shape: str, h: int, w: int) -> Tensor:
    """``(H, W)`` depth offset of ``shape`` in scene units (0 off the shape)."""
    v = torch.arange(h, dtype=torch.float64).view(h, 1) + 0.5
    u = torch.arange(w, dtype=torch.float64).view(1, w) + 0.5
    cu, cv, s = w / 2.0, h / 2.0, h / 8.0
    rows = (v > h / 4) & (v < 3 * h / 4)
    rect = ((u - cu).abs() < w / 6) & ((v - cv).abs() < h / 8)
    zero = torch.zeros(h, w, dtype=torch.float64)
    if shape == "bump":
        return -0.35 * torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * s * s))
    if shape == "ridge":
        return torch.where(rows, -0.3 * torch.exp(-((u - cu) ** 2) / (2 * (s / 1.5) ** 2)), zero)
    if shape == "box":
        return torch.where(rect, torch.full_like(zero, -0.3), zero)
    if shape == "hole":
        return torch.where(rect, torch.full_like(zero, 0.3), zero)
    if shape == "step":
        return torch.where(rows & (u > cu), torch.full_like(zero, -0.25), zero)
    if shape == "contact":
        left = rect & (u <= cu)
        return torch.where(left, torch.full_like(zero, -0.2), torch.where(rect, torch.full_like(zero, -0.4), zero))
    raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")


@dataclass(frozen=True)
class Case:
    """One recovery problem.

    The two starts, ``plane`` and ``half``, equal ``true`` outside ``free``: a known border
    is known truth, so a shape that reaches the image's edge (the step, the bump's tail) is
    not pinned at a wrong height there.

    Attributes:
        true: ``(1, 1, H, W)`` the true depth;
        plane: ``(1, 1, H, W)`` the bare plane inside ``free``, ``true`` outside it;
        half: ``(1, 1, H, W)`` the plane plus half the shape's offset inside ``free``,
            ``true`` outside it;
        footprint: ``(1, 1, H, W)`` bool, where the shape differs from the plane;
        free: ``(1, 1, H, W)`` bool, all but a known border; K: ``(3, 3)`` intrinsics.
    """

    true: Tensor
    plane: Tensor
    half: Tensor
    footprint: Tensor
    free: Tensor
    K: Tensor


def make_case(shape: str, h: int = 48, w: int = 64) -> Case:
    """The :class:`Case` of ``shape`` at ``h x w`` (float32)."""
    off = _offset(shape, h, w).to(torch.float32).view(1, 1, h, w)
    plane = torch.full((1, 1, h, w), PLANE_Z)
    free = torch.zeros_like(plane, dtype=torch.bool)
    b = max(1, BORDER * h // 48)
    free[..., b:-b, b:-b] = True
    true = plane + off
    # the border is known, so both starts hold the truth there
    return Case(true=true, plane=torch.where(free, plane, true), half=torch.where(free, plane + 0.5 * off, true),
                footprint=off.abs() > 1e-3 * float(off.abs().max()), free=free, K=intrinsics(h, w))


def footprint_error(depth: Tensor, case: Case) -> float:
    """Mean absolute depth error (scene units) inside the shape's footprint."""
    return float((depth - case.true).abs()[case.footprint].mean())
