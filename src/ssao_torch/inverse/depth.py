"""Inverse rendering with differentiable SSAO: depth from an ambient-visibility image.

Soft mode (:mod:`ssao_torch.ops`) makes every method differentiable in depth, so a depth map
can be fitted to a target visibility image by gradient descent, in the spirit of
differentiable rendering (Loper & Black, "OpenDR", ECCV 2014; Kato et al., "Neural 3D Mesh
Renderer", CVPR 2018). Ambient occlusion alone leaves depth ambiguous (a plane, a global
offset and a tilt all look unoccluded), so :func:`recover_depth` adds a thin-plate
smoothness prior, the squared discrete Laplacian (Terzopoulos, "Regularization of inverse
visual problems involving discontinuities", PAMI 1986), and optimises only the pixels it
is told are unknown.

* :func:`recover_depth`: Adam (Kingma & Ba, 2015) on a depth map, loss
  ``mean((ssao(depth) - target)^2) + smoothness * mean(laplacian(depth)^2)``.
* :class:`DepthRefiner`: a few convolutions that refine a noisy depth map; trained with
  :func:`visibility_loss` so that the refined map's AO matches a target (notebook 03).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..api import ssao
from ..camera import valid_mask

__all__ = ["DepthRecovery", "recover_depth", "smoothness_energy", "visibility_loss", "DepthRefiner"]

_LAPLACIAN = ((0.0, 1.0, 0.0), (1.0, -4.0, 1.0), (0.0, 1.0, 0.0))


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
    kernel = torch.tensor(_LAPLACIAN, dtype=depth.dtype, device=depth.device).view(1, 1, 3, 3)
    safe = torch.where(valid, depth, torch.zeros_like(depth))
    lap = F.conv2d(safe, kernel)  # (B, 1, H-2, W-2)
    inside = F.conv2d(valid.to(depth.dtype), kernel.abs()) > 7.5  # all 5 taps valid
    lap = torch.where(inside, lap, torch.zeros_like(lap))
    return (lap * lap).sum() / inside.sum().clamp_min(1)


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


def recover_depth(target: Tensor, init_depth: Tensor, K: Tensor, *, method: str, radius: float | Tensor,
                  iterations: int = 200, lr: float = 0.02, smoothness: float = 1.0, free: Tensor | None = None,
                  scale: int = 1, **settings: Any) -> DepthRecovery:
    """Fit a depth map to a target visibility image by gradient descent (soft mode).

    Minimises ``visibility_loss(ssao(depth), target) + smoothness * smoothness_energy(depth)``
    over ``depth = init_depth + delta * free`` with Adam, starting from ``delta = 0``.

    With ``scale > 1`` the unknown ``delta`` lives on a grid ``scale`` times coarser and is
    bilinearly upsampled to the image (a multi-resolution parameterisation): each step then
    moves depth smoothly over about ``scale`` pixels. Adam normalises each unknown's step, so
    at ``scale = 1`` a pixel whose gradient is only sampling noise (a random kernel, a
    rotated slice) still moves by about ``lr`` per step and the surface roughens; pooling
    the gradient over ``scale x scale`` pixels averages that noise out. The shape can then
    be no finer than ``scale`` pixels. ``python -m benchmarks.recovery`` measures both (see
    docs/RECOVERY.md).

    Args:
        target: ``(B, 1, H, W)`` the visibility to match, in [0, 1].
        init_depth: ``(B, 1, H, W)`` starting depth (e.g. the bare floor); its background
            pixels stay background.
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics in pixels.
        method, radius, **settings: as :func:`ssao_torch.ssao` (always ``soft=True``).
        iterations: optimisation steps, >= 1. lr: Adam's learning rate in scene units, > 0.
        smoothness: weight of the prior, >= 0.
        free: optional ``(B, 1, H, W)`` bool, the pixels that may change (default: every
            valid pixel); fixing a known border removes the offset ambiguity.
        scale: an int >= 1, the coarsening factor of the unknown depth change (1 = one
            unknown per pixel; 4 = one per 4 x 4 pixels, bilinearly upsampled).

    Returns:
        :class:`DepthRecovery` with the depth and the per-step loss histories.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> K = intrinsics_from_fov(60.0, 12, 12)
        >>> floor = torch.full((1, 1, 12, 12), 3.0)
        >>> out = recover_depth(torch.ones_like(floor), floor, K, method="auerbach", radius=1.0, iterations=2)
        >>> tuple(out.depth.shape), tuple(out.losses.shape)
        ((1, 1, 12, 12), (2,))
    """
    if not isinstance(init_depth, Tensor) or not isinstance(target, Tensor):
        raise TypeError(f"target and init_depth must be tensors, got {type(target).__name__} and "
                        f"{type(init_depth).__name__}")
    if target.shape != init_depth.shape:
        raise ValueError(f"target must have init_depth's shape {tuple(init_depth.shape)}, got {tuple(target.shape)}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    if not float(lr) > 0:
        raise ValueError(f"lr must be > 0, got {lr!r}")
    if not float(smoothness) >= 0:
        raise ValueError(f"smoothness must be >= 0, got {smoothness!r}")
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
    delta = base.new_zeros(b, 1, -(-h // scale), -(-w // scale)).requires_grad_(True)  # (B, 1, H/s, W/s)
    optimizer = torch.optim.Adam([delta], lr=float(lr))
    losses, data_losses = [], []
    for _ in range(iterations):
        depth = torch.where(free, base + _upsample(delta, h, w), base)
        vis = ssao(depth, K, method=method, radius=radius, soft=True, **settings)
        data = visibility_loss(vis, target, valid)
        loss = data + smoothness * smoothness_energy(depth, valid)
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
