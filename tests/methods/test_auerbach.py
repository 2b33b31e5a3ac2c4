"""The seed kernel (Auerbach 2008) against a slow float64 loop written from CONVENTIONS.md."""

from __future__ import annotations

import math

import pytest
import torch

import analytic
from ssao_torch import auerbach_occlusion, ssao

LO, HI, GAIN = 0.001, 0.05, 30.0


def _bilinear_clamped(img: list[list[float]], tx: float, ty: float) -> float:
    """D(t): bilinear, texel centres at ((i + 1/2)/W, (j + 1/2)/H), clamp-to-edge."""
    h, w = len(img), len(img[0])
    x = min(max(tx * w - 0.5, 0.0), w - 1.0)
    y = min(max(ty * h - 0.5, 0.0), h - 1.0)
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    top = img[y0][x0] * (1 - fx) + img[y0][x1] * fx
    bottom = img[y1][x0] * (1 - fx) + img[y1][x1] * fx
    return top * (1 - fy) + bottom * fy


def reference_occlusion(buffer: torch.Tensor, angles: str = "original", tau: float | None = None):
    """Per-pixel loop of the kernel in words. Returns (occ, r-values) as float64 lists."""
    out = torch.zeros(buffer.shape, dtype=torch.float64)
    rs = []
    degrees = [0.0, 45.0, 90.0, 135.0]
    angle_values = degrees if angles == "original" else [math.radians(a) for a in degrees]
    for b in range(buffer.shape[0]):
        img = buffer[b, 0].double().tolist()
        h, w = len(img), len(img[0])
        for y in range(h):
            for x in range(w):
                t = ((x + 0.5) / w, (y + 0.5) / h)
                p = math.sqrt(_bilinear_clamped(img, *t))
                d = ((x + 0.5) % 8) + ((y + 0.5) % 8) + 1
                occ = 0.0
                for j in (1, 2):
                    for a in angle_values:
                        o = (math.cos(a) * j * d / w, math.sin(a) * j * d / h)
                        qp = math.sqrt(_bilinear_clamped(img, t[0] + o[0], t[1] + o[1]))
                        qm = math.sqrt(_bilinear_clamped(img, t[0] - o[0], t[1] - o[1]))
                        r = p / qp - qm / p
                        rs.append(r)
                        if tau is None:
                            occ += GAIN * r if LO < r < HI else 0.0
                        else:
                            s = 1 / (1 + math.exp(-(r - LO) / tau)) / (1 + math.exp(-(HI - r) / tau))
                            occ += GAIN * r * s
                out[b, 0, y, x] = occ
    return out, torch.tensor(rs)


def _buffer(b: int, h: int, w: int, seed: int) -> torch.Tensor:
    """Depth-like buffers with smooth slopes, steps and noise: many r values inside the window."""
    g = torch.Generator().manual_seed(seed)
    v = torch.linspace(0, 1, h).view(h, 1)
    u = torch.linspace(0, 1, w).view(1, w)
    smooth = 1.0 + 0.5 * v + 0.2 * torch.sin(6 * u)
    step = 0.3 * (u > 0.6)
    noise = 0.05 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    return (smooth + step + noise).to(torch.float64)


def _near_threshold(rs: torch.Tensor, margin: float) -> bool:
    return bool(((rs - LO).abs() < margin).any() or ((rs - HI).abs() < margin).any())


class TestAuerbachOcclusion:
    @pytest.mark.parametrize("b,h,w", [(1, 9, 13), (2, 12, 7), (1, 17, 17), (3, 5, 21)])
    @pytest.mark.parametrize("angles", ["original", "even"])
    def test_golden_float64(self, b, h, w, angles):
        buf = _buffer(b, h, w, seed=h * w)
        ref, _ = reference_occlusion(buf, angles)
        out = auerbach_occlusion(buf, angles=angles)
        assert out.dtype == torch.float64 and out.shape == (b, 1, h, w)
        assert (ref > 0).float().mean() > 0.2  # the test exercises the window
        torch.testing.assert_close(out, ref, atol=1e-9, rtol=1e-9)

    @pytest.mark.parametrize("b,h,w", [(2, 11, 16), (1, 24, 9)])
    def test_golden_float32(self, b, h, w):
        buf = _buffer(b, h, w, seed=7 + h)
        ref, _ = reference_occlusion(buf)
        out = auerbach_occlusion(buf.float())
        # float32 rounding may flip a tap whose r lies within ~1e-6 of a threshold: each such
        # flip changes occ by at most 30 * 0.05; all other pixels agree to float32 rounding.
        diff = (out.double() - ref).abs()
        assert float((diff > 1e-4).float().mean()) < 0.01
        assert float(diff[diff <= 1e-4].max()) < 1e-4

    def test_soft_converges_to_hard(self):
        buf = _buffer(1, 10, 12, seed=3)
        hard = auerbach_occlusion(buf)
        errors = [float((auerbach_occlusion(buf, soft=True, temperature=t) - hard).abs().mean())
                  for t in (1e-2, 1e-3, 1e-4, 1e-6)]
        assert errors == sorted(errors, reverse=True)
        assert errors[-1] < 1e-3 and errors[0] > 10 * errors[-1]

    def test_soft_matches_reference(self):
        buf = _buffer(1, 6, 7, seed=5)
        ref, _ = reference_occlusion(buf, tau=0.004)
        assert float(ref.min()) < 0.0  # the soft window lets negative ratios through, a little
        # auerbach_occlusion returns occ in [0, 24]: the reference clamped the same way
        torch.testing.assert_close(auerbach_occlusion(buf, soft=True, temperature=0.004), ref.clamp(0.0, 24.0))

    def test_gradcheck_soft(self):
        buf = _buffer(1, 5, 6, seed=11).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda x: auerbach_occlusion(x, soft=True, temperature=0.01), (buf,))

    def test_plane_is_unoccluded(self):
        assert float(auerbach_occlusion(torch.full((1, 1, 16, 16), 3.0)).abs().max()) == 0.0

    def test_background_never_occludes(self):
        buf = _buffer(1, 12, 12, seed=1).float()
        buf[0, 0, :, :3] = 0.0
        buf[0, 0, 5, 5] = float("nan")
        buf[0, 0, 6, 6] = float("inf")
        buf[0, 0, 7, 7] = -1.0
        buf.requires_grad_(True)
        occ = auerbach_occlusion(buf, soft=True)
        assert torch.isfinite(occ).all()
        assert float(occ.detach()[0, 0, :, :3].abs().max()) == 0.0 and float(occ.detach()[0, 0, 5, 5]) == 0.0
        occ.sum().backward()
        assert torch.isfinite(buf.grad).all()
        assert float(buf.grad[0, 0, :, :3].abs().max()) == 0.0

    def test_half_precision_returns_input_dtype(self):
        buf = _buffer(1, 8, 8, seed=2)
        for dtype in (torch.float16, torch.bfloat16):
            out = auerbach_occlusion(buf.to(dtype))
            assert out.dtype == dtype
            torch.testing.assert_close(out.float(), auerbach_occlusion(buf.to(dtype).float()).to(dtype).float())

    def test_noncontiguous_and_channels_last(self):
        buf = _buffer(2, 10, 14, seed=4)
        expected = auerbach_occlusion(buf)
        cl = buf.contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(auerbach_occlusion(cl), expected)
        wide = torch.cat((buf, buf), dim=3)[..., ::2]  # a strided view
        torch.testing.assert_close(auerbach_occlusion(wide), auerbach_occlusion(wide.contiguous()))


class TestAuerbachMethod:
    def test_radius_none_is_the_raw_kernel(self):
        depth, K, _ = analytic.crease(32, 40)
        occ = auerbach_occlusion(depth)
        vis = ssao(depth, K, method="auerbach", radius=None, denoise=0)  # the kernel alone, unblurred
        torch.testing.assert_close(vis, (1 - occ / 16).clamp(0, 1))

    def test_radius_sets_the_pixel_radii(self):
        """A larger world radius reaches further: more of the floor sees the crease."""
        depth, K, row = analytic.crease(48, 64)
        small = ssao(depth, K, method="auerbach", radius=0.2)
        large = ssao(depth, K, method="auerbach", radius=1.0)
        assert float(large.mean()) < float(small.mean()) < 1.0

    def test_crease_darker_than_open_floor(self):
        depth, K, row = analytic.crease(48, 64)
        vis = ssao(depth, K, method="auerbach", radius=0.5)
        near_crease = vis[0, 0, row + 1 : row + 3, 20:44].mean()
        far_floor = vis[0, 0, -3:, 20:44].mean()
        assert float(near_crease) < float(far_floor) - 0.05


class TestSoftTapSum:
    """The soft taps' sum under autograd runs a hand-written backward pass
    (``auerbach._SoftTapSum``); a tensor temperature takes the op-by-op autograd graph, the
    reference here. Same values; gradients within float64 rounding."""

    def _taps(self):
        g = torch.Generator().manual_seed(4)
        # stored depths around 4 units with a spread that puts ratios inside, below and above the window
        taps = 4.0 + 0.4 * torch.rand(2, 16, 5, 7, generator=g, dtype=torch.float64)
        root = torch.sqrt(4.0 + 0.4 * torch.rand(2, 1, 5, 7, generator=g, dtype=torch.float64))
        weight = torch.rand(2, 1, 5, 7, generator=g, dtype=torch.float64)
        return taps, root, weight

    def test_values_and_gradients_equal_autograd(self):
        from ssao_torch.methods.auerbach import _tap_sum
        from ssao_torch.ops import Ops

        taps, root, weight = self._taps()
        tau = 0.02  # wide enough that most taps have a non-zero window derivative
        results = []
        for temperature in (tau, torch.tensor(tau, dtype=torch.float64)):
            t, p = taps.clone().requires_grad_(True), root.clone().requires_grad_(True)
            occ = _tap_sum(t, p, Ops(soft=True, temperature=temperature))
            (occ * weight).sum().backward()
            results.append((occ.detach(), t.grad, p.grad, type(occ.grad_fn).__name__))
        (occ, g_taps, g_root, node), (ref, ref_taps, ref_root, ref_node) = results
        assert node == "_SoftTapSumBackward" and ref_node != node
        assert torch.equal(occ, ref)
        assert float(ref_taps.abs().max()) > 1.0 and float(ref_root.abs().max()) > 1.0
        torch.testing.assert_close(g_taps, ref_taps, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(g_root, ref_root, rtol=1e-10, atol=1e-10)
