"""The depth-aware separable cross-bilateral blur (ssao_torch.denoise)."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from ssao_torch import ssao
from ssao_torch.camera import fill_background, valid_mask
from ssao_torch.denoise import depth_aware_blur


def slow_pass(values, depth, valid, radius, sigma, horizontal):
    """One 1-D pass of the module docstring, per pixel, with clamped (replicated) edges."""
    b, c, h, w = values.shape
    out = values.clone()
    spatial_sigma = max(radius / 2.0, 0.5)
    for bi in range(b):
        for y in range(h):
            for x in range(w):
                num, den = [0.0] * c, 0.0
                for k in range(-radius, radius + 1):
                    xx, yy = (min(max(x + k, 0), w - 1), y) if horizontal else (x, min(max(y + k, 0), h - 1))
                    z0, zk = float(depth[bi, 0, y, x]), float(depth[bi, 0, yy, xx])
                    rel = (zk - z0) / (sigma * z0)
                    wgt = math.exp(-0.5 * (k / spatial_sigma) ** 2 - 0.5 * rel * rel) * float(valid[bi, 0, yy, xx])
                    den += wgt
                    for ci in range(c):
                        num[ci] += wgt * float(values[bi, ci, yy, xx])
                if valid[bi, 0, y, x]:
                    for ci in range(c):
                        out[bi, ci, y, x] = num[ci] / den
    return out


def scene(seed: int, b: int = 1, h: int = 9, w: int = 11):
    """A crease with a background strip and noisy visibility."""
    depth, _, _ = analytic.crease(h, w)
    depth = depth.expand(b, 1, h, w).clone()
    depth[..., :, :2] = 0.0
    valid = valid_mask(depth)
    g = torch.Generator().manual_seed(seed)
    vis = torch.rand(b, 2, h, w, generator=g, dtype=torch.float64)
    return vis, fill_background(depth, valid), valid


class TestDepthAwareBlur:
    @pytest.mark.parametrize("radius", [1, 3])
    def test_slow_reference(self, radius):
        vis, depth, valid = scene(0, b=2)
        ref = slow_pass(slow_pass(vis, depth, valid, radius, 0.02, True), depth, valid, radius, 0.02, False)
        torch.testing.assert_close(depth_aware_blur(vis, depth, valid, radius), ref)

    def test_radius_zero_is_identity(self):
        vis, depth, valid = scene(1)
        assert depth_aware_blur(vis, depth, valid, 0) is vis

    def test_constant_stays_constant(self):
        _, depth, valid = scene(2)
        ones = torch.full((1, 1) + depth.shape[2:], 0.7, dtype=torch.float64)
        torch.testing.assert_close(depth_aware_blur(ones, depth, valid, 3), ones)  # background kept too

    def test_no_mixing_across_depth_edges(self):
        depth = torch.ones(1, 1, 8, 8, dtype=torch.float64)
        depth[..., 4:] = 2.0  # a 100 % depth step between columns 3 and 4
        vis = (depth == 1).to(torch.float64)
        out = depth_aware_blur(vis, depth, depth > 0, 3)
        torch.testing.assert_close(out, vis, atol=1e-12, rtol=0)

    def test_reduces_noise_on_a_plane(self):
        K = analytic.camera(32, 32)
        depth = analytic.planes_depth([((0.3, 0.2, 1.0), 3.0)], K, 32, 32)  # a wall turned from the camera
        g = torch.Generator().manual_seed(3)
        noisy = 0.8 + 0.1 * torch.randn(1, 1, 32, 32, generator=g, dtype=torch.float64)
        out = depth_aware_blur(noisy, depth, depth > 0, 3)
        assert float(out[..., 4:-4, 4:-4].std()) < 0.4 * float(noisy[..., 4:-4, 4:-4].std())

    def test_background_neither_gives_nor_takes(self):
        vis, depth, valid = scene(4)
        changed = vis.clone()
        changed[..., :, :2] = 1e6  # background values must not leak into the foreground
        out = depth_aware_blur(changed, depth, valid, 2)
        torch.testing.assert_close(out[..., :, 2:], depth_aware_blur(vis, depth, valid, 2)[..., :, 2:])
        torch.testing.assert_close(out[..., :, :2], changed[..., :, :2])  # and keep their own values

    def test_gradcheck(self):
        vis, depth, valid = scene(5, h=4, w=5)
        vis = vis[:, :1].clone().requires_grad_(True)
        depth = depth.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda v, d: depth_aware_blur(v, d, valid, 2), (vis, depth))

    @pytest.mark.parametrize("method", ["crytek", "hemisphere"])
    def test_denoise_setting_smooths_method_output(self, method):
        depth, K, _ = analytic.crease(32, 40)
        raw = ssao(depth, K, method=method, radius=1.0, samples=8, denoise=0)
        smooth = ssao(depth, K, method=method, radius=1.0, samples=8, denoise=2)
        assert torch.isfinite(smooth).all() and float((smooth - raw).abs().max()) > 0.01
        # neighbouring differences shrink: the per-pixel noise is averaged away
        rough = lambda x: float((x[..., 1:] - x[..., :-1]).abs().mean())  # noqa: E731
        assert rough(smooth) < 0.7 * rough(raw)
