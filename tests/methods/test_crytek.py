"""Method "crytek" (Mittring 2007): analytic cases and a slow per-pixel float64 loop."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from method_checks import (bilinear_pixels, bumpy, check_background, check_crease_darker, check_gradcheck,
                           check_module_matches_function, check_planes_unoccluded, check_row_chunks,
                           check_scale_invariance, check_seed, check_slot_darker, check_soft_converges_to_hard,
                           pixels, project, sigmoid, soft_clamp01)
from ssao_torch import ssao
from ssao_torch.methods.crytek import CrytekSettings, sphere_kernel
from ssao_torch.noise import pixel_noise


def slow_crytek(depth: torch.Tensor, K: torch.Tensor, radius: float, samples: int, bias: float,
                seed: int, tau: float | None) -> torch.Tensor:
    """Per-pixel loop of the module docstring's steps (valid depth everywhere)."""
    kernel = sphere_kernel(samples, dtype=torch.float64).tolist()
    h, w = depth.shape[-2:]
    noise = pixel_noise(h, w, channels=2, seed=seed, dtype=torch.float64).tolist()
    Kl = K.tolist()
    out = torch.zeros_like(depth)
    for bi, v, u, z, p, img in pixels(depth, K):
        mz = 2 * noise[0][v][u] - 1
        ring, phi = math.sqrt(max(1 - mz * mz, 0.0)), 2 * math.pi * noise[1][v][u]
        m = [ring * math.cos(phi), ring * math.sin(phi), mz]
        access = 0.0
        for s in kernel:
            d = sum(a * b for a, b in zip(s, m))
            q = [p[i] + radius * (s[i] - 2 * d * m[i]) for i in range(3)]
            zb = bilinear_pixels(img, *project(Kl, q, z))
            x, y = zb - q[2] + bias * radius, radius - (z - zb)
            if tau is None:
                free, near = float(x > 0), float(y > 0)
            else:
                free, near = sigmoid(x / (tau * radius)), sigmoid(y / (tau * radius))
            access += 0.5 + (free - 0.5) * near
        vis = 1 - (1 - 2 * access / samples)
        out[bi, 0, v, u] = min(max(vis, 0.0), 1.0) if tau is None else soft_clamp01(vis, tau)
    return out


class TestCrytek:
    def test_planes_are_unoccluded(self):
        check_planes_unoccluded("crytek")

    def test_plane_exactly_one_for_any_sample_count(self):
        depth, K = analytic.fronto_plane(24, 32)
        for samples in (2, 8, 32):
            vis = ssao(depth, K, method="crytek", radius=0.5, samples=samples, seed=samples)
            assert float(vis.min()) > 1 - 1e-9

    def test_crease_darker_than_open_floor(self):
        check_crease_darker("crytek")

    def test_slot_darker_than_open_floor(self):
        # Only by 0.04: the slot's side walls are seen at a grazing angle, so most samples
        # behind them read a wall far in front of the pixel and fail the range check.
        check_slot_darker("crytek", margin=0.03)

    def test_scale_invariance(self):
        check_scale_invariance("crytek")

    def test_soft_converges_to_hard(self):
        check_soft_converges_to_hard("crytek")

    @pytest.mark.parametrize("tau", [None, 0.05])
    def test_slow_reference(self, tau):
        depth, K = bumpy(2, 7, 9, seed=3)
        depth = depth * torch.tensor([1.0, 1.3], dtype=torch.float64).view(2, 1, 1, 1)
        ref = slow_crytek(depth, K, 0.7, 8, 0.02, 5, tau)
        out = ssao(depth, K, method="crytek", radius=0.7, samples=8, bias=0.02, seed=5,
                   soft=tau is not None, temperature=tau, denoise=0)  # the reference has no blur
        assert float((ref - 1).abs().max()) > 0.1  # the scene exercises occlusion
        # soft: torch's softplus switches to the identity beyond 20, the loop does not (~1e-8)
        torch.testing.assert_close(out, ref, atol=1e-9 if tau is None else 1e-7, rtol=0)

    def test_gradcheck_soft(self):
        check_gradcheck("crytek", bias=0.02, strength=1.2)

    def test_background_is_one_with_finite_gradients(self):
        check_background("crytek")

    def test_module_matches_function(self):
        check_module_matches_function("crytek")

    def test_row_chunks(self):
        check_row_chunks("crytek")

    def test_kernel_is_paired_and_inside_the_sphere(self):
        kernel = sphere_kernel(16, dtype=torch.float64)
        torch.testing.assert_close(kernel[:8], -kernel[8:])
        assert float(kernel.norm(dim=1).max()) <= 1.0 + 1e-12

    def test_seed_changes_the_noise_only(self):
        check_seed("crytek")

    @pytest.mark.parametrize("field,value", [("samples", 7), ("samples", 0), ("bias", -0.1), ("strength", -1.0)])
    def test_bad_settings(self, field, value):
        with pytest.raises(ValueError, match=field):
            CrytekSettings(**{field: value})
