"""Method "hemisphere" (Chapman 2011): analytic cases and a slow per-pixel float64 loop."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from method_checks import (bilinear_pixels, bumpy, check_background, check_crease_darker, check_gradcheck,
                           check_module_matches_function, check_planes_unoccluded, check_row_chunks,
                           check_scale_invariance, check_slot_darker, check_soft_converges_to_hard, pixels, project,
                           sigmoid, soft_clamp01)
from ssao_torch import ssao
from ssao_torch.frame import build_frame
from ssao_torch.methods.hemisphere import HemisphereSettings, hemisphere_kernel
from ssao_torch.noise import pixel_noise


def slow_hemisphere(depth: torch.Tensor, K: torch.Tensor, radius: float, samples: int, kernel: str,
                    lengths: str, bias: float, strength: float, power: float, seed: int,
                    tau: float | None) -> torch.Tensor:
    """Per-pixel loop of the module docstring's steps (valid depth everywhere)."""
    kern = hemisphere_kernel(samples, kernel, lengths, dtype=torch.float64).tolist()
    h, w = depth.shape[-2:]
    angles = (2 * math.pi * pixel_noise(h, w, seed=seed, dtype=torch.float64))[0].tolist()
    normals = build_frame(depth, K.expand(depth.shape[0], 3, 3)).normals  # an input of the method
    Kl = K.tolist()
    out = torch.zeros_like(depth)
    for bi, v, u, z, p, img in pixels(depth, K):
        n = normals[bi, :, v, u].tolist()
        # Duff et al. 2017's basis around n, then turned by the pixel's angle
        sign = 1.0 if n[2] >= 0 else -1.0
        a = -1.0 / (sign + n[2])
        c = n[0] * n[1] * a
        t0 = [1 + sign * n[0] * n[0] * a, sign * c, -sign * n[0]]
        b0 = [c, sign + n[1] * n[1] * a, -n[1]]
        ca, sa = math.cos(angles[v][u]), math.sin(angles[v][u])
        t = [ca * t0[i] + sa * b0[i] for i in range(3)]
        b = [ca * b0[i] - sa * t0[i] for i in range(3)]
        occ = 0.0
        for s in kern:
            q = [p[i] + radius * (s[0] * t[i] + s[1] * b[i] + s[2] * n[i]) for i in range(3)]
            zb = bilinear_pixels(img, *project(Kl, q, z))
            x = q[2] - zb - bias * radius
            excess = abs(z - zb) - radius
            if tau is None:
                hit, excess = float(x > 0), max(excess, 0.0)
            else:
                hit = sigmoid(x / (tau * radius))
                excess = tau * radius * math.log1p(math.exp(excess / (tau * radius)))
            y = radius / (radius + excess)
            occ += hit * y * y * (3 - 2 * y)
        vis = 1 - strength * occ / samples
        vis = min(max(vis, 0.0), 1.0) if tau is None else soft_clamp01(vis, tau)
        out[bi, 0, v, u] = max(vis, 1e-12) ** power
    return out


class TestHemisphere:
    @pytest.mark.parametrize("kernel", ["uniform", "cosine"])
    def test_planes_are_unoccluded(self, kernel):
        check_planes_unoccluded("hemisphere", kernel=kernel)

    def test_crease_darker_than_open_floor(self):
        check_crease_darker("hemisphere")

    def test_slot_darker_than_open_floor(self):
        check_slot_darker("hemisphere", margin=0.15)

    def test_scale_invariance(self):
        check_scale_invariance("hemisphere")

    def test_soft_converges_to_hard(self):
        check_soft_converges_to_hard("hemisphere")

    @pytest.mark.parametrize("kernel,lengths,tau", [("uniform", "volume", None), ("cosine", "centre", None),
                                                    ("uniform", "volume", 0.05)])
    def test_slow_reference(self, kernel, lengths, tau):
        depth, K = bumpy(2, 7, 9, seed=3)
        depth = depth * torch.tensor([1.0, 1.3], dtype=torch.float64).view(2, 1, 1, 1)
        settings = dict(samples=8, kernel=kernel, lengths=lengths, bias=0.03, strength=1.5, power=1.3, seed=5)
        ref = slow_hemisphere(depth, K, 0.7, tau=tau, **settings)
        out = ssao(depth, K, method="hemisphere", radius=0.7, soft=tau is not None, temperature=tau, denoise=0,
                   **settings)  # the reference has no blur
        assert float((ref - 1).abs().max()) > 0.1  # the scene exercises occlusion
        # soft: torch's softplus switches to the identity beyond 20, the loop does not (~1e-8)
        torch.testing.assert_close(out, ref, atol=1e-9 if tau is None else 1e-7, rtol=0)

    def test_gradcheck_soft(self):
        check_gradcheck("hemisphere", bias=0.02, strength=1.2, power=1.5)

    def test_background_is_one_with_finite_gradients(self):
        check_background("hemisphere", power=2.0)

    def test_strong_occlusion_has_finite_gradients(self):
        """strength > 1 drives the hard clamp to 0, where pow(0, power < 1) has no slope."""
        depth, K = bumpy(1, 12, 12, seed=6)
        power = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
        vis = ssao(depth.requires_grad_(True), K, method="hemisphere", radius=1.0, strength=20.0, power=power)
        assert float(vis.detach().min()) < 1e-5
        vis.sum().backward()
        assert torch.isfinite(depth.grad).all() and torch.isfinite(power.grad).all()

    def test_input_normals_are_used(self):
        depth, K = analytic.fronto_plane(16, 16)
        tilted = torch.tensor([0.0, 0.8, -0.6], dtype=torch.float64).view(1, 3, 1, 1).expand(1, 3, 16, 16)
        # a hemisphere tipped into the wall finds the wall behind half of its samples
        vis = ssao(depth, K, method="hemisphere", radius=0.5, normals=tilted.contiguous())
        assert float(vis.mean()) < 0.9

    def test_module_matches_function(self):
        check_module_matches_function("hemisphere")

    def test_row_chunks(self):
        check_row_chunks("hemisphere")

    @pytest.mark.parametrize("kernel", ["uniform", "cosine"])
    def test_kernel_in_unit_hemisphere(self, kernel):
        k = hemisphere_kernel(32, kernel, dtype=torch.float64)
        assert bool((k[:, 2] > 0).all()) and float(k.norm(dim=1).max()) <= 1.0 + 1e-12
        mean_cos = float((k[:, 2] / k.norm(dim=1)).mean())
        assert abs(mean_cos - (2 / 3 if kernel == "cosine" else 1 / 2)) < 0.02  # E[cos] of the pdf

    @pytest.mark.parametrize("field,value", [("samples", 0), ("kernel", "box"), ("lengths", "far"),
                                             ("bias", -0.1), ("power", 0.0), ("strength", -1.0)])
    def test_bad_settings(self, field, value):
        with pytest.raises(ValueError, match=field):
            HemisphereSettings(**{field: value})
