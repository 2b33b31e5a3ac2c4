"""Inverse rendering with differentiable SSAO: depth from an ambient-visibility image.

Soft mode (:mod:`ssao_torch.ops`) makes every method differentiable in depth, so a depth map
can be fitted to a target visibility image by gradient descent, in the spirit of
differentiable rendering (Loper & Black, "OpenDR", ECCV 2014; Kato et al., "Neural 3D Mesh
Renderer", CVPR 2018). Ambient occlusion alone leaves depth ambiguous (a plane, a global
offset and a tilt all look unoccluded), so :func:`recover_depth` adds a smoothness prior
on the discrete Laplacian (:mod:`ssao_torch.inverse.priors`: the thin plate or its
edge-preserving Huber form), may match the target at several radii
(:mod:`ssao_torch.inverse.targets`), and optimises only the pixels it is told are unknown.

* :func:`recover_depth`: Adam (Kingma & Ba, 2015) on a depth map, loss
  ``mean_r mean((ssao(depth, r) - target_r)^2) + smoothness * prior(laplacian(depth))``, and
  optionally a one-sided penalty on depth behind the start or in front of it.
* :class:`DepthRefiner`: a few convolutions that refine a noisy depth map; trained with
  :func:`visibility_loss` so that the refined map's AO matches a target (notebook 03).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..api import ssao
from ..camera import valid_mask
from .priors import PRIORS, behind_energy, front_energy, pixel_footprint, prior_energy
from .targets import paired_targets

__all__ = ["DepthRecovery", "recover_depth", "visibility_loss", "DepthRefiner"]

def visibility_loss(vis: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Mean squared visibility error over valid pixels.

    Args:
        vis, target: ``(B, 1, H, W)`` visibility; valid: ``(B, 1, H, W)`` bool.

    Returns:
        ``()`` the loss (0 when no pixel is valid).

    Example:
        >>> vis = torch.tensor([[[[0.5, 1.0]]]])
        >>> float(visibility_loss(vis, torch.ones_like(vis), torch.tensor([[[[True, False]]]])))
        0.25
    """
    err = torch.where(valid, vis - target, torch.zeros_like(vis))  # (B, 1, H, W)
    return (err * err).sum() / valid.sum().clamp_min(1)


@dataclass(frozen=True)
class DepthRecovery:
    """The result of :func:`recover_depth`.

    Attributes:
        depth: ``(B, 1, H, W)`` the recovered depth (detached).
        losses: ``(iterations,)`` total loss before each step (data + prior).
        data_losses: ``(iterations,)`` the visibility term alone.
    """

    depth: Tensor
    losses: Tensor
    data_losses: Tensor


def _check_weight(name: str, value: Any, positive: bool = False) -> None:
    """``value`` is a real number (a Python number or a one-element tensor), finite, and
    ``> 0`` (``positive``) or ``>= 0``; else TypeError / ValueError naming ``name``."""
    bound = "> 0" if positive else ">= 0"
    if isinstance(value, Tensor) and value.numel() == 1 and not value.is_complex():
        number = float(value)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        number = float(value)
    else:
        shown = f"tensor of shape {tuple(value.shape)}" if isinstance(value, Tensor) else f"{type(value).__name__} {value!r}"
        raise TypeError(f"{name} must be a real number {bound}, got {shown}")
    if not (number > 0 if positive else number >= 0) or number == float("inf"):
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")


def recover_depth(target: Tensor | Sequence[Tensor], init_depth: Tensor, K: Tensor, *, method: str,
                  radius: float | Tensor | Sequence[float], iterations: int = 200, lr: float = 0.02,
                  smoothness: float = 1.0, prior: str = "thin_plate", free: Tensor | None = None, scale: int = 1,
                  behind: float = 0.0, front: float = 0.0, **settings: Any) -> DepthRecovery:
    """Fit a depth map to a target visibility image by gradient descent (soft mode).

    Minimises ``mean_r visibility_loss(ssao(depth, radius=r), target_r) + smoothness * prior(depth)``
    (``+ behind * behind_energy(depth, init_depth)`` where ``behind > 0``, ``+ front *
    front_energy(depth, init_depth)`` where ``front > 0``) over
    ``depth = init_depth + delta * free`` with Adam, starting from ``delta = 0``.

    One radius's AO image leaves a shape's height loosely pinned (near the half height,
    depth maps that fit the target about as well as the truth exist; docs/RECOVERY_NULLSPACE.md),
    so the target may be given at several radii: a large radius sees the height of a wide
    shape, a small one its creases, and the data term is the mean of the per-radius losses.
    ``python -m benchmarks.recovery --sections multi`` measures it (docs/RECOVERY_MULTI.md).
    The prior's weight trades against the data term in squared scene units: for a sharp-edged
    shape the prior of the truth can exceed the whole data term at the start, and then the
    objective itself ranks a rounded shape above the truth. ``--sections pinning`` measures
    lighter weights, and where each method's image carries a shape's height (its concave foot
    and the plane around it, not a convex cap or a plateau; docs/RECOVERY_PINNING.md).

    With ``scale > 1`` the unknown ``delta`` lives on a grid ``scale`` times coarser and is
    bilinearly upsampled to the image (a multi-resolution parameterisation): each step then
    moves depth smoothly over about ``scale`` pixels. Adam normalises each unknown's step, so
    at ``scale = 1`` a pixel whose gradient is only sampling noise (a random kernel, a
    rotated slice) still moves by about ``lr`` per step and the surface roughens; pooling
    the gradient over ``scale x scale`` pixels averages that noise out. The shape can then
    be no finer than ``scale`` pixels. ``python -m benchmarks.recovery`` measures both (see
    docs/RECOVERY.md).

    ``behind > 0`` adds ``behind * mean over free of max(0, depth - init_depth)^2``
    (:func:`~ssao_torch.inverse.priors.behind_energy`), a one-sided penalty on a surface
    moving behind its start. For the methods that read normals, the image carries a shape's
    height at its concave foot and the plane around it, and raising the foot's occlusion by
    digging a shallow trench around the shape fits the image about as well as raising the
    shape; from a flattened start the descent takes the trench and settles there although the
    objective prefers the truth. Where the start is known to lie at or behind the truth (the
    bare ground a shape stands on, or a flattened estimate of the shape), the penalty rules
    the trench out and the shape rises instead; where the truth lies behind the start (a
    hole) it pulls the fit away from the truth. ``python -m benchmarks.recovery --sections
    behind`` measures it against continuation in scale, radius and temperature, and the
    configuration that recovers the most shapes with the most methods there (``behind=3``
    with ``smoothness=0.1``, targets at three radii, ``prior="huber"``, ``scale=2``; which
    methods and shapes reach the bar, and which do not, are in docs/RECOVERY_BEHIND.md).
    :func:`~ssao_torch.inverse.recipes.recipe` returns that configuration per method, with the
    wider soft temperature that ``auerbach``, ``hemisphere``, ``sao`` and ``gtao`` need there (the
    target rendered at it too) and the longer descent ``hbao`` needs.

    ``front > 0`` is the mirror, ``front * mean over free of max(0, init_depth - depth)^2``
    (:func:`~ssao_torch.inverse.priors.front_energy`), a one-sided penalty on a surface
    moving in front of (towards the camera) its start. Which to use follows from where the
    truth lies against the start: a shape standing out of the start (a bump, a box on the
    ground a fit starts from): ``behind``; a shape sunk into it (a hole, a dent): ``front``.
    From a start in front of a hole the methods that read normals raise a lip around the rim
    (the foot of a deeper hole is as occluded), the mirror image of the trench, and ``front``
    rules the lip out as ``behind`` rules out the trench; ``behind`` there holds the hole at
    its start. The two may be combined (a band around a known start). ``python -m
    benchmarks.recovery --sections hole`` measures it (docs/RECOVERY_HOLE.md), and
    ``recipe(method, sunk=True)`` returns the recipe for a sunk shape.

    Args:
        target: the visibility to match, in [0, 1]: ``(B, 1, H, W)`` for one radius;
            ``(B, R, H, W)`` or a list of ``R`` ``(B, 1, H, W)`` tensors for ``R`` radii.
        init_depth: ``(B, 1, H, W)`` starting depth (e.g. the bare floor); its background
            pixels stay background.
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics in pixels.
        method, **settings: as :func:`ssao_torch.ssao` (always ``soft=True``).
        radius: as :func:`ssao_torch.ssao` (a float or tensor, scene units), or a tuple or
            list of ``R`` positive floats, one per target image, e.g. ``(0.25, 0.5, 1.0)``.
        iterations: optimisation steps, >= 1. lr: Adam's learning rate in scene units, > 0.
        smoothness: weight of the prior, >= 0.
        prior: one of :data:`~ssao_torch.inverse.priors.PRIORS`: ``"thin_plate"`` (the
            squared Laplacian) or ``"huber"`` (its Huber penalty at the pixel footprint,
            mean valid depth / fx: edge-preserving, so a box's sharp edges cost less).
        free: optional ``(B, 1, H, W)`` bool, the pixels that may change (default: every
            valid pixel); fixing a known border removes the offset ambiguity.
        scale: an int >= 1, the coarsening factor of the unknown depth change (1 = one
            unknown per pixel; 4 = one per 4 x 4 pixels, bilinearly upsampled).
        behind: weight of the one-sided penalty on depth behind ``init_depth``, >= 0
            (default 0: none); the penalty is in squared scene units, as the priors are.
        front: weight of the one-sided penalty on depth in front of ``init_depth``, >= 0
            (default 0: none), in the same units.

    Returns:
        :class:`DepthRecovery` with the depth and the per-step loss histories.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> K = intrinsics_from_fov(60.0, 12, 12)
        >>> floor = torch.full((1, 1, 12, 12), 3.0)
        >>> out = recover_depth(torch.ones_like(floor), floor, K, method="auerbach", radius=1.0, iterations=2)
        >>> tuple(out.depth.shape), tuple(out.losses.shape)
        ((1, 1, 12, 12), (2,))
        >>> two = recover_depth(torch.ones(1, 2, 12, 12), floor, K, method="crytek", radius=(0.5, 1.0), iterations=2)
        >>> tuple(two.depth.shape)
        (1, 1, 12, 12)
    """
    if not isinstance(init_depth, Tensor):
        raise TypeError(f"init_depth must be a tensor, got {type(init_depth).__name__}")
    if init_depth.dim() != 4 or init_depth.shape[1] != 1:
        raise ValueError(f"init_depth must have shape (B, 1, H, W), got {tuple(init_depth.shape)}")
    radii, targets = paired_targets(target, radius, tuple(init_depth.shape))
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    _check_weight("lr", lr, positive=True)
    _check_weight("smoothness", smoothness)
    _check_weight("behind", behind)
    _check_weight("front", front)
    if prior not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
    valid = valid_mask(init_depth)
    if free is None:
        free = valid
    elif free.shape != init_depth.shape or free.dtype != torch.bool:
        raise ValueError(f"free must be a bool tensor of shape {tuple(init_depth.shape)}, "
                         f"got {free.dtype} {tuple(free.shape)}")
    if isinstance(scale, bool) or not isinstance(scale, int) or scale < 1:
        raise ValueError(f"scale must be an int >= 1, got {scale!r}")
    free = free & valid
    base = init_depth.detach()
    b, _, h, w = base.shape
    footprint = pixel_footprint(base, valid, K)
    delta = base.new_zeros(b, 1, -(-h // scale), -(-w // scale)).requires_grad_(True)  # (B, 1, H/s, W/s)
    optimizer = torch.optim.Adam([delta], lr=float(lr))
    losses, data_losses = [], []
    for _ in range(iterations):
        depth = torch.where(free, base + _upsample(delta, h, w), base)
        data = sum(visibility_loss(ssao(depth, K, method=method, radius=r, soft=True, **settings), t, valid)
                   for r, t in zip(radii, targets)) / len(radii)
        loss = data + smoothness * prior_energy(prior, depth, valid, footprint)
        if behind:
            loss = loss + behind * behind_energy(depth, base, free)
        if front:
            loss = loss + front * front_energy(depth, base, free)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.detach())
        data_losses.append(data.detach())
    depth = torch.where(free, base + _upsample(delta.detach(), h, w), base)
    return DepthRecovery(depth=depth, losses=torch.stack(losses), data_losses=torch.stack(data_losses))


def _upsample(delta: Tensor, h: int, w: int) -> Tensor:
    """``(B, 1, h', w')`` -> ``(B, 1, h, w)``, bilinear (the identity when the sizes match)."""
    if delta.shape[-2:] == (h, w):
        return delta
    return F.interpolate(delta, size=(h, w), mode="bilinear", align_corners=False)


class DepthRefiner(nn.Module):
    """A small residual CNN that refines a depth map (e.g. a noisy sensor's).

    The input is normalised by each image's mean valid depth (so the network is scale
    invariant); the output changes each valid pixel by a bounded relative amount,
    ``depth * (1 + max_change * tanh(net(x)))``, and leaves background pixels as they are.

    Args:
        channels: feature channels of the hidden layers, >= 1 (default 16).
        layers: number of 3x3 convolutions, >= 2 (default 4).
        max_change: largest relative depth change, in (0, 1) (default 0.1 = 10 %).

    Example:
        >>> net = DepthRefiner(channels=4, layers=2)
        >>> depth = torch.full((2, 1, 8, 8), 3.0)
        >>> tuple(net(depth).shape)
        (2, 1, 8, 8)
    """

    def __init__(self, channels: int = 16, layers: int = 4, max_change: float = 0.1) -> None:
        super().__init__()
        if channels < 1 or layers < 2:
            raise ValueError(f"channels must be >= 1 and layers >= 2, got channels={channels}, layers={layers}")
        if not 0.0 < max_change < 1.0:
            raise ValueError(f"max_change must be in (0, 1), got {max_change}")
        widths = [2] + [channels] * (layers - 1) + [1]
        convs: list[nn.Module] = []
        for i in range(layers):
            convs.append(nn.Conv2d(widths[i], widths[i + 1], 3, padding=1, padding_mode="replicate"))
            if i < layers - 1:
                convs.append(nn.SiLU())
        self.net = nn.Sequential(*convs)
        nn.init.zeros_(self.net[-1].weight)  # starts as the identity map
        nn.init.zeros_(self.net[-1].bias)
        self.max_change = max_change

    def forward(self, depth: Tensor) -> Tensor:
        """``(B, 1, H, W)`` depth -> ``(B, 1, H, W)`` refined depth (background unchanged)."""
        valid = valid_mask(depth)
        safe = torch.where(valid, depth, torch.zeros_like(depth))
        mean = safe.sum(dim=(2, 3), keepdim=True) / valid.sum(dim=(2, 3), keepdim=True).clamp_min(1)
        x = torch.where(valid, safe / mean.clamp_min(1e-12) - 1.0, torch.zeros_like(safe))  # (B, 1, H, W)
        features = torch.cat((x, valid.to(x.dtype)), dim=1)  # (B, 2, H, W)
        change = self.max_change * torch.tanh(self.net(features))  # (B, 1, H, W)
        return torch.where(valid, safe * (1.0 + change), depth)
