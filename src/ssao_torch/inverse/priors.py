"""Smoothness priors on a depth map for :func:`ssao_torch.inverse.recover_depth`.

Ambient occlusion alone leaves depth ambiguous, so the fit adds a prior on the depth's
curvature, measured by the 5-point discrete Laplacian where all five taps are valid:

* ``"thin_plate"``: the mean squared Laplacian (Terzopoulos, "Regularization of inverse
  visual problems involving discontinuities", PAMI 1986). Planes of any tilt cost nothing;
  its cost grows with the square of the curvature, so it pulls hard on sharp edges.
* ``"huber"``: the mean Huber penalty of the Laplacian (Huber, "Robust estimation of a
  location parameter", 1964), quadratic up to ``delta`` and linear beyond, an
  edge-preserving prior in the sense of robust regularisation (Charbonnier et al.,
  "Deterministic edge-preserving regularization in computed imaging", IEEE TIP 1997).
  ``delta`` is the pixel footprint, mean valid depth / fx (scene units): the Laplacian a
  crease of about 45 degrees leaves, so small ripples cost as under the thin plate and a
  box's edge costs in proportion to its height, not its square.

Besides the curvature priors, :func:`behind_energy` is a one-sided penalty on a surface
moving behind (away from the camera) its starting depth: a bound for a start known to lie at
or behind the truth, such as the bare ground a shape stands on; :func:`front_energy` is its
mirror, a penalty on a surface moving in front of (towards the camera) its start: a bound
for a start known to lie at or in front of the truth, such as the rim around a hole.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["PRIORS", "laplacian", "smoothness_energy", "huber_energy", "prior_energy", "pixel_footprint",
           "behind_energy", "front_energy"]

#: the names :func:`prior_energy` accepts
PRIORS = ("thin_plate", "huber")

_LAPLACIAN = ((0.0, 1.0, 0.0), (1.0, -4.0, 1.0), (0.0, 1.0, 0.0))


def laplacian(depth: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """The 5-point Laplacian of depth and where all 5 taps are valid.

    Args:
        depth: ``(B, 1, H, W)`` finite depth; valid: ``(B, 1, H, W)`` bool.

    Returns:
        ``(B, 1, H-2, W-2)`` the Laplacian (scene units, 0 where a tap is invalid) and
        ``(B, 1, H-2, W-2)`` bool, where all taps are valid.
    """
    kernel = torch.tensor(_LAPLACIAN, dtype=depth.dtype, device=depth.device).view(1, 1, 3, 3)
    safe = torch.where(valid, depth, torch.zeros_like(depth))
    lap = F.conv2d(safe, kernel)  # (B, 1, H-2, W-2)
    inside = F.conv2d(valid.to(depth.dtype), kernel.abs()) > 7.5  # all 5 taps valid
    return torch.where(inside, lap, torch.zeros_like(lap)), inside


def smoothness_energy(depth: Tensor, valid: Tensor) -> Tensor:
    """Thin-plate prior: mean squared 5-point Laplacian of depth where all 5 taps are valid.

    Planes (any tilt) cost nothing; curvature does.

    Args:
        depth: ``(B, 1, H, W)`` finite depth; valid: ``(B, 1, H, W)`` bool.

    Returns:
        ``()`` the energy in squared scene units.

    Example:
        >>> x = torch.arange(5.0).view(1, 1, 1, 5).expand(1, 1, 5, 5)  # a tilted plane
        >>> float(smoothness_energy(x, torch.ones(1, 1, 5, 5, dtype=torch.bool)))
        0.0
    """
    lap, inside = laplacian(depth, valid)
    return (lap * lap).sum() / inside.sum().clamp_min(1)


def huber_energy(depth: Tensor, valid: Tensor, delta: float | Tensor) -> Tensor:
    """Edge-preserving prior: mean Huber penalty of the Laplacian where all 5 taps are valid.

    Per pixel ``x^2`` for ``|x| <= delta`` and ``2 delta |x| - delta^2`` beyond (continuous,
    with a continuous derivative), so it equals :func:`smoothness_energy` on gentle shapes.

    Args:
        depth: ``(B, 1, H, W)`` finite depth; valid: ``(B, 1, H, W)`` bool.
        delta: the threshold in scene units, > 0.

    Returns:
        ``()`` the energy in squared scene units.

    Example:
        >>> x = torch.zeros(1, 1, 3, 3)
        >>> x[..., 1, 1] = 1.0  # a spike: Laplacian -4 at the centre
        >>> float(huber_energy(x, torch.ones(1, 1, 3, 3, dtype=torch.bool), 0.5))
        3.75
    """
    lap, inside = laplacian(depth, valid)
    a = lap.abs()
    pen = torch.where(a <= delta, lap * lap, 2.0 * delta * a - delta * delta)  # (B, 1, H-2, W-2)
    return torch.where(inside, pen, torch.zeros_like(pen)).sum() / inside.sum().clamp_min(1)


def pixel_footprint(depth: Tensor, valid: Tensor, K: Tensor) -> Tensor:
    """The width of a pixel at the mean valid depth: mean valid depth / mean fx (Huber's ``delta``).

    Args:
        depth: ``(B, 1, H, W)`` depth; valid: ``(B, 1, H, W)`` bool; K: ``(B, 3, 3)`` or
            ``(3, 3)`` intrinsics in pixels.

    Returns:
        ``()`` scene units.

    Example:
        >>> K = torch.tensor([[50.0, 0.0, 4.0], [0.0, 50.0, 4.0], [0.0, 0.0, 1.0]])
        >>> round(float(pixel_footprint(torch.full((1, 1, 8, 8), 2.0), torch.ones(1, 1, 8, 8, dtype=torch.bool), K)), 6)
        0.04
    """
    mean = torch.where(valid, depth, torch.zeros_like(depth)).sum() / valid.sum().clamp_min(1)
    return mean / K[..., 0, 0].to(depth).mean()


def prior_energy(name: str, depth: Tensor, valid: Tensor, footprint: float | Tensor) -> Tensor:
    """The prior ``name`` of :data:`PRIORS`; ``footprint`` (scene units) is Huber's ``delta``."""
    if name == "thin_plate":
        return smoothness_energy(depth, valid)
    return huber_energy(depth, valid, footprint)


def behind_energy(depth: Tensor, start: Tensor, free: Tensor) -> Tensor:
    """One-sided penalty on depth behind its start: mean over ``free`` of ``max(0, depth - start)^2``.

    A barrier in the sense of a bound-constrained fit (a quadratic penalty on violating
    ``depth <= start``; Nocedal & Wright, "Numerical Optimization", 2006, ch. 17): it costs
    nothing where the surface stays at or in front of its start and grows with the square of
    how far it moved behind it.

    Args:
        depth, start: ``(B, 1, H, W)`` finite depth (scene units); free: ``(B, 1, H, W)``
            bool, the pixels that count.

    Returns:
        ``()`` the energy in squared scene units (0 when no pixel is free).

    Example:
        >>> start = torch.full((1, 1, 1, 3), 2.0)
        >>> depth = torch.tensor([[[[1.5, 2.0, 2.5]]]])  # in front, on, behind the start
        >>> float(behind_energy(depth, start, torch.ones(1, 1, 1, 3, dtype=torch.bool)))
        0.0833333358168602
    """
    recede = torch.where(free, (depth - start).clamp_min(0.0), torch.zeros_like(depth))  # (B, 1, H, W)
    return (recede * recede).sum() / free.sum().clamp_min(1)


def front_energy(depth: Tensor, start: Tensor, free: Tensor) -> Tensor:
    """One-sided penalty on depth in front of its start: mean over ``free`` of ``max(0, start - depth)^2``.

    The mirror of :func:`behind_energy` (it is ``behind_energy(-depth, -start, free)``, with
    the same arguments, shapes and units): it costs nothing where the surface stays at or
    behind its start, so it bounds a fit whose start lies at or in front of the truth (a
    shape sunk into it: a hole, a dent).

    Example:
        >>> start = torch.full((1, 1, 1, 2), 2.0)
        >>> float(front_energy(torch.tensor([[[[1.0, 2.5]]]]), start, torch.ones(1, 1, 1, 2, dtype=torch.bool)))
        0.5
    """
    return behind_energy(-depth, -start, free)
