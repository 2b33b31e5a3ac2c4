"""Gradients see every dependency: float64 gradcheck of every method next to background.

The background is filled at a depth derived from the largest valid depth; a tap blending a
silhouette with the background depends on that pixel, so the fill keeps its gradient. The
check covers depth, the intrinsics (fx, fy, cx, cy) and the radius, in soft mode.
"""

from __future__ import annotations

import pytest
import torch

from ssao_torch.api import ssao
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.methods import REGISTRY

H, W = 8, 10


def _depth() -> torch.Tensor:
    g = torch.Generator().manual_seed(3)
    d = 2.0 + 0.3 * torch.rand(1, 1, H, W, generator=g, dtype=torch.float64)
    d[..., :3, :4] = 0.0  # background next to a silhouette
    d[..., 5:, 7:] = float("nan")
    return d


#: depth pixels checked (a full 8 x 10 Jacobian is too slow for every method): the largest
#: valid depth (the background fill follows it), pixels on both sides of each silhouette.
PIXELS = [(3, 0), (3, 3), (2, 4), (4, 6), (5, 6), (4, 8)]


@pytest.mark.parametrize("method", sorted(REGISTRY))
def test_gradcheck_depth_intrinsics_radius_with_background(method):
    base = _depth()
    valid = torch.isfinite(base) & (base > 0)
    top = int(torch.where(valid, base, torch.zeros(())).flatten().argmax())
    pixels = PIXELS + [(top // W, top % W)]
    rows, cols = torch.tensor([p[0] for p in pixels]), torch.tensor([p[1] for p in pixels])
    picked = base[0, 0, rows, cols].clone().requires_grad_(True)
    k0 = intrinsics_from_fov(60.0, H, W, dtype=torch.float64)
    fxfycxcy = torch.stack((k0[0, 0], k0[1, 1], k0[0, 2], k0[1, 2])).clone().requires_grad_(True)
    radius = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)

    def fn(values, p, r):
        d = base.clone()
        d[0, 0, rows, cols] = values
        zero, one = torch.zeros_like(p[0]), torch.ones_like(p[0])
        K = torch.stack((p[0], zero, p[2], zero, p[1], p[3], zero, zero, one)).view(3, 3)
        return ssao(d, K, method=method, radius=r, soft=True)

    assert torch.autograd.gradcheck(fn, (picked, fxfycxcy, radius), eps=1e-6, atol=1e-5, rtol=1e-3)
