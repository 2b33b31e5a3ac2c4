"""Method "hbao" (Bavoil, Sainz, Dimitrov 2008; HBAO+, NVIDIA 2013): analytic cases and
slow per-pixel float64 loops of both forms."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from method_checks import bilinear_pixels, bumpy, check_background, check_module_matches_function, check_seed
from ssao_torch import ssao
from ssao_torch.frame import build_frame
from ssao_torch.methods.hbao import HBAOSettings
from ssao_torch.methods.slices import SliceSampling, slices
from ssao_torch.methods.taps import slice_taps, step_jitter, tap_image
from ssao_torch.noise import pixel_noise
from ssao_torch.ops import Ops


def arc(h: float, n: float) -> float:
    """int_0^h cos(t - n) sin(t) dt by Simpson's rule (independent of the closed form)."""
    m = 64
    f = [math.cos(k * h / m - n) * math.sin(k * h / m) for k in range(m + 1)]
    return h / (3 * m) * (f[0] + f[-1] + 4 * sum(f[1:-1:2]) + 2 * sum(f[2:-1:2]))


def slow_horizon(depth, K, radius: float, directions: int, steps: int, bias: float, falloff: float,
                 strength: float, power: float, seed: int, cosine: bool) -> torch.Tensor:
    """Per-pixel loop over the horizon form, hard mode.

    The slice frames and tap offsets come from :mod:`ssao_torch.methods.slices` and
    :mod:`ssao_torch.methods.taps` (tested there); the per-pixel horizon search, per-sample attenuation and arc measure are
    written out here.
    """
    frame = build_frame(depth, K.expand(depth.shape[0], 3, 3))
    b, _, h, w = depth.shape
    r = torch.full((b,), radius, dtype=depth.dtype)
    sampling = SliceSampling(slice_count=directions, step_count=steps, seed=seed)
    ops = Ops()
    out = torch.zeros_like(depth)
    occ = [[[0.0] * w for _ in range(h)] for _ in range(b)]
    image, jitter = tap_image(frame), step_jitter(frame, sampling)
    for s, sl in slices(frame, r, sampling, ops):
        chunks = list(slice_taps(frame, sl, s, r, sampling, ops, image, jitter))
        delta = torch.cat([torch.stack(c.parts, dim=-3) for c in chunks], dim=2)  # (2, B, 2k, 3, H, W), k = steps
        weight = torch.cat([c.weight for c in chunks], dim=2)
        for bi in range(b):
            for v in range(h):
                for u in range(w):
                    vd, dd = sl.view[bi, :, v, u].tolist(), sl.direction[bi, :, v, u].tolist()
                    n0, length = float(sl.normal_angle[bi, 0, v, u]), float(sl.normal_length[bi, 0, v, u])
                    for sign, first in ((1.0, 0), (-1.0, steps)):
                        n = sign * n0
                        tangent = n + math.pi / 2
                        hor, side = tangent - bias, 0.0
                        for i in range(first, first + steps):
                            best_theta, best_atten = -1e9, 1e9
                            for c in range(2):
                                x = delta[c, bi, i, :, v, u].tolist()
                                theta = abs(math.atan2(sum(a * e for a, e in zip(x, dd)),
                                                       sum(a * e for a, e in zip(x, vd))))
                                theta = tangent + float(weight[c, bi, i, v, u]) * (theta - tangent)
                                best_theta = max(best_theta, theta)
                                att = min(max((1 - sum(t * t for t in x) / radius ** 2) / falloff, 0.0), 1.0)
                                best_atten = min(best_atten, att)
                            new = min(hor, best_theta)
                            if cosine:
                                gain = 2 * length * (arc(hor, n) - arc(new, n))
                            else:
                                gain = math.cos(new) - math.cos(hor)
                            side += best_atten * gain
                            hor = new
                        occ[bi][v][u] += side
    for bi in range(b):
        for v in range(h):
            for u in range(w):
                out[bi, 0, v, u] = max(1 - strength * occ[bi][v][u] / (2 * directions), 0.0) ** power
    return out


def slow_per_sample(depth, K, radius: float, directions: int, steps: int, bias: float, falloff: float,
                    search: float, seed: int) -> torch.Tensor:
    """Per-pixel loop over HBAO+'s per-sample form, hard mode, strength 1, power 1."""
    frame = build_frame(depth, K.expand(depth.shape[0], 3, 3))
    b, _, h, w = depth.shape
    f = math.sqrt(float(K[0, 0] * K[1, 1]))
    rot, jit = pixel_noise(h, w, channels=2, seed=seed, dtype=torch.float64).tolist()
    out = torch.zeros_like(depth)
    for bi in range(b):
        pts = [frame.points[bi, c].tolist() for c in range(3)]
        nrm = [frame.normals[bi, c].tolist() for c in range(3)]
        for v in range(h):
            for u in range(w):
                p = [pts[k][v][u] for k in range(3)]
                n = [nrm[k][v][u] for k in range(3)]
                rpx = radius * f / p[2]
                total = 0.0
                for d in range(directions):
                    a = 2 * math.pi * (d + rot[v][u]) / directions
                    for j in range(steps):
                        dist = (j + jit[v][u]) / steps * search * rpx
                        x, y = u + dist * math.cos(a), v + dist * math.sin(a)
                        if not (-0.5 < x < w - 0.5 and -0.5 < y < h - 0.5):
                            continue
                        q = [bilinear_pixels(pts[k], x, y) - p[k] for k in range(3)]
                        qq = sum(t * t for t in q)
                        sine = sum(s * t for s, t in zip(q, n)) / math.sqrt(qq + 1e-8 * radius ** 2)
                        att = min(max((1 - qq / radius ** 2) / falloff, 0.0), 1.0)
                        total += 2 * max((sine - bias) / (1 - bias), 0.0) * att / steps
                out[bi, 0, v, u] = max(1 - total / directions, 0.0)
    return out


# fewer slices than the default keep the file fast; the sampling is the same at any count

FORMS = [dict(form="horizon", directions=2), dict(form="horizon", weighting="uniform", directions=2),
         dict(form="per_sample")]


class TestHBAO:
    @pytest.mark.parametrize("form", FORMS)
    def test_planes_are_unoccluded(self, form):
        for depth, K in (analytic.fronto_plane(24, 32), analytic.tilted_plane(24, 32)):
            vis = ssao(depth, K, method="hbao", radius=0.5, **form)
            assert float(vis[depth > 0].min()) > 0.99

    def test_float32_plane_unoccluded_at_defaults(self):
        # a tap on the pixel itself (step 0 at (0, 0), seed 0) is float32 rounding noise
        depth, K = analytic.fronto_plane(48, 64, dtype=torch.float32)
        assert float(ssao(depth, K, method="hbao", radius=0.5, denoise=0).min()) > 0.999

    @pytest.mark.parametrize("form", FORMS)
    def test_crease_darker_than_open_floor(self, form):
        depth, K, row = analytic.crease()
        vis = ssao(depth, K, method="hbao", radius=1.0, **form)
        near_crease = vis[0, 0, row - 2: row + 2, 16:48].mean()
        far_floor = vis[0, 0, -3:, 16:48].mean()
        assert float(near_crease) < float(far_floor) - 0.1

    @pytest.mark.parametrize("form", FORMS)
    def test_slot_darker_than_open_floor(self, form):
        slot, open_floor, K = analytic.slot()
        floor = ((slot - open_floor).abs() < 1e-9) & (torch.arange(48).view(1, 1, 48, 1) > 30)  # slot floor
        a = ssao(slot, K, method="hbao", radius=0.5, **form)
        b = ssao(open_floor, K, method="hbao", radius=0.5, **form)
        assert float(a[floor].mean()) < float(b[floor].mean()) - 0.05

    def test_crease_matches_the_exact_cosine_weighted_value(self):
        # Floor point at distance d from an infinite wall: V = 1 - (2 p0 - 2 (d/R)^2 tan p0) / (2 pi),
        # p0 = acos(d/R), the reference's cosine-weighted visibility. The uniform form must be darker.
        depth, K, row = analytic.crease(96, 128)
        depth, K = depth[..., 58:82, 52:76], K - torch.tensor([[0, 0, 52.0], [0, 0, 58.0], [0, 0, 0]], dtype=K.dtype)
        radius, row, u = 0.5, row - 58, 12
        cos_vis = ssao(depth, K, method="hbao", radius=radius, directions=6, steps=12)
        uni_vis = ssao(depth, K, method="hbao", radius=radius, directions=6, steps=12, weighting="uniform")
        for v in range(row + 2, row + 5):
            d = (4.0 - float(depth[0, 0, v, u])) / radius
            p0 = math.acos(min(d, 1.0))
            exact = 1 - (2 * p0 - 2 * d * d * math.tan(p0)) / (2 * math.pi)
            got = float(cos_vis[0, 0, v, u - 8: u + 8].mean())
            assert abs(got - exact) < 0.06, (v, got, exact)
            assert float(uni_vis[0, 0, v, u - 8: u + 8].mean()) < got

    @pytest.mark.parametrize("form", FORMS)
    def test_scale_invariance(self, form):
        depth, K = bumpy(1, 24, 32, seed=0)
        a = ssao(depth, K, method="hbao", radius=0.5, soft=True, **form)
        b = ssao(depth * 3.0, K, method="hbao", radius=1.5, soft=True, **form)
        torch.testing.assert_close(a, b)

    @pytest.mark.parametrize("form", FORMS[::2])
    def test_batch_invariance(self, form):
        depth, K = bumpy(3, 16, 20, seed=1)
        radius = torch.tensor([0.3, 0.5, 0.8], dtype=torch.float64)
        batched = ssao(depth, K, method="hbao", radius=radius, **form)
        for i in range(3):
            torch.testing.assert_close(batched[i: i + 1], ssao(depth[i: i + 1], K, method="hbao",
                                                                 radius=float(radius[i]), **form))

    @pytest.mark.parametrize("form", FORMS[::2])
    def test_soft_converges_to_hard(self, form):
        depth, K = bumpy(1, 16, 20, seed=2)
        hard = ssao(depth, K, method="hbao", radius=0.5, **form)
        errors = [float((ssao(depth, K, method="hbao", radius=0.5, soft=True, temperature=t, **form)
                         - hard).abs().mean()) for t in (1e-1, 1e-2, 1e-3, 1e-5)]
        assert errors == sorted(errors, reverse=True)
        assert errors[-1] < 2e-3 and errors[0] > 10 * errors[-1]

    @pytest.mark.parametrize("cosine", [True, False])
    def test_slow_reference_horizon(self, cosine):
        depth, K = bumpy(2, 8, 9, seed=3)
        depth = depth * torch.tensor([1.0, 1.3], dtype=torch.float64).view(2, 1, 1, 1)
        args = dict(directions=2, steps=3, bias=0.05, falloff=0.6, strength=1.2, power=1.5, seed=4)
        ref = slow_horizon(depth, K, 2.0, cosine=cosine, **args)
        out = ssao(depth, K, method="hbao", radius=2.0, weighting="cosine" if cosine else "uniform", denoise=0,
                   **args)
        assert float((ref - 1).abs().max()) > 0.1  # the scene exercises occlusion
        torch.testing.assert_close(out, ref, atol=1e-6, rtol=0)  # the loop's arc is Simpson's rule

    def test_slow_reference_per_sample(self):
        depth, K = bumpy(2, 7, 9, seed=3)
        depth = depth * torch.tensor([1.0, 1.3], dtype=torch.float64).view(2, 1, 1, 1)
        args = dict(directions=3, steps=3, bias=0.1, falloff=0.7, search=1.2, seed=5)
        ref = slow_per_sample(depth, K, 0.8, **args)
        out = ssao(depth, K, method="hbao", radius=0.8, form="per_sample", denoise=0, **args)
        assert float((ref - 1).abs().max()) > 0.1
        torch.testing.assert_close(out, ref, atol=1e-7, rtol=0)

    @pytest.mark.parametrize("form", FORMS[::2])
    def test_gradcheck_soft(self, form):
        depth, K = bumpy(1, 5, 6, seed=4)
        depth.requires_grad_(True)
        radius = torch.tensor([0.6], dtype=torch.float64, requires_grad=True)
        bias = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
        falloff = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)

        def f(d, r, bi, fo):
            return ssao(d, K, method="hbao", radius=r, soft=True, steps=3, bias=bi, falloff=fo,
                        temperature=0.1, **form)

        assert torch.autograd.gradcheck(f, (depth, radius, bias, falloff))

    @pytest.mark.parametrize("form", FORMS[::2])
    def test_background_is_one_with_finite_gradients(self, form):
        check_background("hbao", **form)

    def test_module_matches_function(self):
        check_module_matches_function("hbao")

    def test_seed_changes_the_noise_only(self):
        check_seed("hbao")

    @pytest.mark.parametrize("field,value", [("form", "x"), ("weighting", "x"), ("directions", 0), ("steps", 0),
                                             ("bias", 1.0), ("falloff", 0.0), ("strength", -1.0), ("power", 0.0),
                                             ("search", 0.0)])
    def test_bad_settings(self, field, value):
        with pytest.raises(ValueError, match=field):
            HBAOSettings(**{field: value})
