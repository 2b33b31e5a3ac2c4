"""Method "sao" (Alchemy AO, McGuire et al. 2011; SAO, McGuire, Mara, Luebke 2012):
analytic cases, the mip pyramid and a slow per-pixel float64 loop."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from method_checks import bilinear_pixels, bumpy, check_background, check_module_matches_function, check_seed
from ssao_torch import ssao
from ssao_torch.methods.sao import SAOSettings, point_pyramid
from ssao_torch.noise import pixel_noise


def softplus(t: float) -> float:
    return max(t, 0.0) + math.log1p(math.exp(-abs(t)))


def slow_sao(depth: torch.Tensor, K: torch.Tensor, radius: float, samples: int, turns: int, intensity: float,
             bias: float, epsilon: float, power: float, seed: int, tau: float | None) -> torch.Tensor:
    """Per-pixel loop of the module docstring's steps, level 0 only (valid depth everywhere).

    Points are bilinear reads of the unprojected depth (clamp-to-edge), normals given by the
    caller as the library reconstructs them (their reconstruction has its own tests).
    """
    from ssao_torch.frame import build_frame

    frame = build_frame(depth, K.expand(depth.shape[0], 3, 3))
    h, w = depth.shape[-2:]
    f = math.sqrt(float(K[0, 0] * K[1, 1]))
    rot = pixel_noise(h, w, seed=seed, dtype=torch.float64).tolist()[0]
    out = torch.zeros_like(depth)
    for bi in range(depth.shape[0]):
        pts = [frame.points[bi, c].tolist() for c in range(3)]
        nrm = [frame.normals[bi, c].tolist() for c in range(3)]
        for v in range(h):
            for u in range(w):
                z = pts[2][v][u]
                c = [pts[k][v][u] for k in range(3)]
                n = [nrm[k][v][u] for k in range(3)]
                total = 0.0
                for i in range(samples):
                    alpha = (i + 0.5) / samples
                    theta = 2 * math.pi * alpha * turns + 2 * math.pi * rot[v][u]
                    hp = alpha * radius * f / z
                    x, y = u + hp * math.cos(theta), v + hp * math.sin(theta)
                    if not (-0.5 < x < w - 0.5 and -0.5 < y < h - 0.5):
                        continue
                    q = [bilinear_pixels(pts[k], x, y) for k in range(3)]
                    d = [q[k] - c[k] for k in range(3)]
                    vv = sum(t * t for t in d)
                    vn = sum(a * b for a, b in zip(d, n)) - bias * z
                    if tau is None:
                        term = max(vn, 0.0) * float(radius * radius - vv > 0)
                    else:
                        tr = tau * radius
                        rng = 1.0 / (1.0 + math.exp(-(radius * radius - vv) / (tau * radius * radius)))
                        term = tr * softplus(vn / tr) * rng
                    total += term * radius / (vv + epsilon * radius * radius)
                a = 1 - 2 * intensity / samples * total
                a = max(a, 0.0) if tau is None else tau * softplus(a / tau)
                out[bi, 0, v, u] = a ** power
    return out


class TestSAO:
    def test_planes_are_unoccluded(self):
        for depth, K in (analytic.fronto_plane(), analytic.tilted_plane()):
            for mip in (False, True):
                vis = ssao(depth, K, method="sao", radius=0.5, mip=mip)
                assert float(vis[depth > 0].min()) > 1 - 1e-9

    def test_crease_darker_than_open_floor(self):
        depth, K, row = analytic.crease()
        vis = ssao(depth, K, method="sao", radius=1.0)
        near_crease = vis[0, 0, row - 2: row + 2, 16:48].mean()
        far_floor = vis[0, 0, -3:, 16:48].mean()
        assert float(near_crease) < float(far_floor) - 0.1

    def test_slot_darker_than_open_floor(self):
        slot, open_floor, K = analytic.slot()
        floor = ((slot - open_floor).abs() < 1e-9) & (torch.arange(48).view(1, 1, 48, 1) > 30)  # slot floor
        a = ssao(slot, K, method="sao", radius=0.5)
        b = ssao(open_floor, K, method="sao", radius=0.5)
        assert float(a[floor].mean()) < float(b[floor].mean()) - 0.05

    @pytest.mark.parametrize("mip", [False, True])
    def test_scale_invariance(self, mip):
        depth, K = bumpy(1, 24, 32, seed=0)
        a = ssao(depth, K, method="sao", radius=0.5, soft=True, mip=mip)
        b = ssao(depth * 3.0, K, method="sao", radius=1.5, soft=True, mip=mip)
        torch.testing.assert_close(a, b)

    def test_batch_invariance(self):
        depth, K = bumpy(3, 16, 20, seed=1)
        radius = torch.tensor([0.3, 0.5, 0.8], dtype=torch.float64)
        batched = ssao(depth, K, method="sao", radius=radius, mip=True, log_max_offset=0)
        for i in range(3):
            single = ssao(depth[i: i + 1], K, method="sao", radius=float(radius[i]), mip=True, log_max_offset=0)
            torch.testing.assert_close(batched[i: i + 1], single)

    @pytest.mark.parametrize("mip", [False, True])
    def test_soft_converges_to_hard(self, mip):
        depth, K = bumpy(1, 16, 20, seed=2)
        hard = ssao(depth, K, method="sao", radius=0.5, mip=mip, log_max_offset=0)
        errors = [float((ssao(depth, K, method="sao", radius=0.5, mip=mip, log_max_offset=0, soft=True,
                              temperature=t) - hard).abs().mean()) for t in (1e-1, 1e-2, 1e-3, 1e-5)]
        assert errors == sorted(errors, reverse=True)
        assert errors[-1] < 2e-3 and errors[0] > 10 * errors[-1]

    @pytest.mark.parametrize("tau", [None, 0.05])
    def test_slow_reference(self, tau):
        depth, K = bumpy(2, 7, 9, seed=3)
        depth = depth * torch.tensor([1.0, 1.3], dtype=torch.float64).view(2, 1, 1, 1)
        args = dict(samples=6, turns=5, intensity=0.7, bias=0.01, epsilon=0.02, power=1.5, seed=4)
        ref = slow_sao(depth, K, 0.8, tau=tau, **args)
        out = ssao(depth, K, method="sao", radius=0.8, soft=tau is not None, temperature=tau, denoise=0, **args)
        assert float((ref - 1).abs().max()) > 0.1  # the scene exercises occlusion
        torch.testing.assert_close(out, ref, atol=1e-7, rtol=0)

    def test_gradcheck_soft(self):
        depth, K = bumpy(1, 5, 6, seed=4)
        depth.requires_grad_(True)
        radius = torch.tensor([0.6], dtype=torch.float64, requires_grad=True)
        intensity = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
        power = torch.tensor(1.2, dtype=torch.float64, requires_grad=True)

        def f(d, r, i, p):
            return ssao(d, K, method="sao", radius=r, soft=True, samples=6, intensity=i, power=p, temperature=0.1)

        assert torch.autograd.gradcheck(f, (depth, radius, intensity, power))

    def test_gradcheck_soft_mip(self):
        depth, K = bumpy(1, 6, 6, seed=5)
        depth.requires_grad_(True)
        radius = torch.tensor([0.9], dtype=torch.float64, requires_grad=True)

        def f(d, r):
            return ssao(d, K, method="sao", radius=r, soft=True, samples=5, mip=True, mip_levels=2,
                        log_max_offset=0, temperature=0.1)

        assert torch.autograd.gradcheck(f, (depth, radius))

    def test_background_is_one_with_finite_gradients(self):
        check_background("sao", mip=True)

    def test_pyramid_is_the_rotated_grid(self):
        h, w = 8, 12
        pts = torch.arange(3 * h * w, dtype=torch.float64).view(1, 3, h, w)
        pyr = point_pyramid(pts, 2)  # (1, 3, 3, H, W)
        torch.testing.assert_close(pyr[:, 0], pts)
        for y in range(h):
            for x in range(w):
                # level 1 texel (x >> 1, y >> 1) = level 0 texel (2X + (Y&1 ^ 1), 2Y + (X&1 ^ 1))
                bx, by = x >> 1, y >> 1
                sx, sy = 2 * bx + ((by & 1) ^ 1), 2 * by + ((bx & 1) ^ 1)
                assert torch.equal(pyr[0, 1, :, y, x], pts[0, :, sy, sx])
                # level 2 from level 1 (4 x 6 texels)
                cx, cy = x >> 2, y >> 2
                lx, ly = 2 * cx + ((cy & 1) ^ 1), 2 * cy + ((cx & 1) ^ 1)
                l1x, l1y = 2 * lx + ((ly & 1) ^ 1), 2 * ly + ((lx & 1) ^ 1)
                assert torch.equal(pyr[0, 2, :, y, x], pts[0, :, l1y, l1x])

    def test_mip_changes_only_far_taps(self):
        depth, K = bumpy(1, 24, 32, seed=6)
        base = ssao(depth, K, method="sao", radius=0.5)
        # taps below 2^(q+1) = 2^7 pixels all read level 0: identical to mip=False
        torch.testing.assert_close(ssao(depth, K, method="sao", radius=0.5, mip=True, log_max_offset=6), base)
        coarse = ssao(depth, K, method="sao", radius=0.5, mip=True, log_max_offset=0)
        assert not torch.allclose(coarse, base)

    def test_module_matches_function(self):
        check_module_matches_function("sao")

    def test_seed_changes_the_noise_only(self):
        check_seed("sao")

    @pytest.mark.parametrize("field,value", [("samples", 0), ("turns", 0), ("intensity", -1.0), ("bias", -0.1),
                                             ("epsilon", 0.0), ("power", 0.0), ("mip_levels", 0)])
    def test_bad_settings(self, field, value):
        with pytest.raises(ValueError, match=field):
            SAOSettings(**{field: value})
