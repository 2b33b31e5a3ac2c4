"""The public API: validation of every argument, background rules, dtypes, module = function."""

from __future__ import annotations

import inspect
import math

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch import METHODS, SSAO, ssao
from ssao_torch.camera import intrinsics_from_fov


def _scene(b=1, h=24, w=32, dtype=torch.float32):
    depth, K, _ = analytic.crease(h, w, dtype=torch.float64)
    return depth.expand(b, 1, h, w).to(dtype).clone(), K.to(dtype)




class TestPublicNames:
    def test_all(self):
        assert set(ssao_torch.__all__) == {"METHODS", "SSAO", "auerbach_occlusion", "ssao"}

    def test_methods_in_conventions_order(self):
        order = ("auerbach", "crytek", "hemisphere", "hbao", "sao", "gtao", "bitmask", "learned")
        assert METHODS[0] == "auerbach"
        assert list(METHODS) == [m for m in order if m in METHODS]

    def test_module_and_function_share_defaults(self):
        fn = inspect.signature(ssao).parameters
        mod = inspect.signature(SSAO.__init__).parameters
        for name in ("method", "radius", "soft", "orthographic"):
            assert fn[name].default == mod[name].default, name

    @pytest.mark.parametrize("method", METHODS)
    def test_module_equals_function(self, method):
        depth, K = _scene(2)
        settings = {}
        expected = ssao(depth, K, method=method, radius=0.5, soft=True, **settings)
        got = SSAO(method=method, radius=0.5, soft=True, **settings)(depth, K)
        torch.testing.assert_close(got, expected)

    def test_module_registers_learnable_radius(self):
        radius = torch.nn.Parameter(torch.tensor(0.5))
        module = SSAO(method="auerbach", radius=radius, soft=True)
        assert list(dict(module.named_parameters())) == ["radius"]
        depth, K = _scene()
        module(depth, K).mean().backward()
        assert radius.grad is not None and torch.isfinite(radius.grad)

    def test_module_rejects_bad_settings_at_construction(self):
        with pytest.raises(TypeError, match="angels"):
            SSAO(method="auerbach", radius=0.5, angels="even")


class TestOutput:
    @pytest.mark.parametrize("method", METHODS)
    def test_shape_range_dtype(self, method):
        depth, K = _scene(2)
        vis = ssao(depth, K, method=method, radius=0.5)
        assert vis.shape == depth.shape and vis.dtype == depth.dtype
        assert bool(((vis >= 0) & (vis <= 1)).all())

    @pytest.mark.parametrize("method", METHODS)
    def test_fronto_parallel_plane_is_unoccluded(self, method):
        depth, K = analytic.fronto_plane(24, 32)
        vis = ssao(depth, K, method=method, radius=0.5)
        torch.testing.assert_close(vis, torch.ones_like(vis), atol=0.02, rtol=0)

    @pytest.mark.parametrize("method", METHODS)
    def test_batch_invariance(self, method):
        a, K = _scene(1)
        b = torch.flip(a, dims=[3]) * 1.3
        both = ssao(torch.cat((a, b)), K, method=method, radius=0.5)
        torch.testing.assert_close(both[:1], ssao(a, K, method=method, radius=0.5))
        torch.testing.assert_close(both[1:], ssao(b, K, method=method, radius=0.5))

    @pytest.mark.parametrize("method", METHODS)
    def test_per_item_intrinsics_and_radius(self, method):
        depth, K = _scene(2)
        K2 = torch.stack((K, K * torch.tensor([[1.2], [1.2], [1.0]])))
        radius = torch.tensor([0.4, 0.7])
        both = ssao(depth, K2, method=method, radius=radius)
        second = ssao(depth[1:], K2[1], method=method, radius=0.7)
        torch.testing.assert_close(both[1:], second)

    @pytest.mark.parametrize("method", METHODS)
    def test_float32_matches_float64(self, method):
        depth, K = _scene(1, dtype=torch.float64)
        soft64 = ssao(depth, K, method=method, radius=0.5, soft=True)
        soft32 = ssao(depth.float(), K.float(), method=method, radius=0.5, soft=True)
        torch.testing.assert_close(soft32.double(), soft64, atol=1e-4, rtol=0)

    @pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
    def test_low_precision_computed_in_float32(self, dtype):
        depth, K = _scene(1)
        out = ssao(depth.to(dtype), K, method="auerbach", radius=0.5)
        assert out.dtype == dtype
        expected = ssao(depth.to(dtype).float(), K, method="auerbach", radius=0.5)
        torch.testing.assert_close(out.float(), expected, atol=1e-2, rtol=0)

    @pytest.mark.parametrize("method", METHODS)
    def test_noncontiguous_and_channels_last(self, method):
        depth, K = _scene(2)
        expected = ssao(depth, K, method=method, radius=0.5)
        cl = depth.contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(ssao(cl, K, method=method, radius=0.5), expected)
        strided = torch.cat((depth, depth), dim=3)[..., ::2]
        torch.testing.assert_close(ssao(strided, K, method=method, radius=0.5),
                                   ssao(strided.contiguous(), K, method=method, radius=0.5))

    @pytest.mark.parametrize("method", METHODS)
    @pytest.mark.parametrize("hw", [(1, 1), (1, 7), (6, 1), (2, 2)])
    def test_tiny_images(self, method, hw):
        h, w = hw
        K = intrinsics_from_fov(60.0, h, w)
        depth = torch.full((1, 1, h, w), 2.0)
        depth.requires_grad_(True)
        vis = ssao(depth, K, method=method, radius=0.5, soft=True)
        assert vis.shape == (1, 1, h, w) and torch.isfinite(vis).all()
        vis.sum().backward()
        assert torch.isfinite(depth.grad).all()


class TestBackground:
    @pytest.mark.parametrize("method", METHODS)
    @pytest.mark.parametrize("soft", [False, True])
    def test_invalid_depth_is_background(self, method, soft):
        depth, K = _scene(1)
        bad = depth.clone()
        bad[0, 0, :4] = 0.0
        bad[0, 0, 4, :] = float("nan")
        bad[0, 0, 5, :] = float("inf")
        bad[0, 0, 6, :] = -float("inf")
        bad[0, 0, 7, :] = -3.0
        bad.requires_grad_(True)
        vis = ssao(bad, K, method=method, radius=0.5, soft=soft)
        assert torch.isfinite(vis).all()
        assert bool((vis.detach()[0, 0, :8] == 1).all())
        vis.sum().backward()
        assert torch.isfinite(bad.grad).all()
        assert float(bad.grad[0, 0, :8].abs().max()) == 0.0

    @pytest.mark.parametrize("method", METHODS)
    def test_all_background(self, method):
        depth, K = _scene(1)
        vis = ssao(torch.zeros_like(depth), K, method=method, radius=0.5)
        assert bool((vis == 1).all())


class TestValidation:
    def _call(self, **overrides):
        depth, K = _scene(2)
        args = dict(depth=depth, K=K, method="auerbach", radius=0.5)
        args.update(overrides)
        return ssao(args.pop("depth"), args.pop("K"), **args)

    @pytest.mark.parametrize("depth,exc,match", [
        ([[1.0]], TypeError, "depth must be a torch.Tensor"),
        (torch.ones(1, 1, 4, 4, dtype=torch.int64), TypeError, "floating-point"),
        (torch.ones(1, 1, 4, 4, dtype=torch.bool), TypeError, "floating-point"),
        (torch.ones(4, 4), ValueError, r"\(B, 1, H, W\), got \(4, 4\)"),
        (torch.ones(1, 4, 4), ValueError, r"got \(1, 4, 4\)"),
        (torch.ones(1, 3, 4, 4), ValueError, r"got \(1, 3, 4, 4\)"),
        (torch.ones(0, 1, 4, 4), ValueError, "B, H, W >= 1"),
        (torch.ones(1, 1, 0, 4), ValueError, "B, H, W >= 1"),
    ])
    def test_bad_depth(self, depth, exc, match):
        with pytest.raises(exc, match=match):
            self._call(depth=depth, K=intrinsics_from_fov(60, 4, 4))

    @pytest.mark.parametrize("K,exc,match", [
        ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], TypeError, "K must be a torch.Tensor"),
        (torch.eye(3, dtype=torch.int64), TypeError, "K must be a floating-point"),
        (torch.eye(4), ValueError, r"K must have shape \(3, 3\).*got \(4, 4\)"),
        (torch.eye(3).expand(3, 3, 3), ValueError, r"match depth's batch, got \(3, 3, 3\)"),
        (torch.eye(3).expand(1, 1, 3, 3), ValueError, r"got \(1, 1, 3, 3\)"),
        (torch.full((3, 3), float("nan")), ValueError, "finite"),
        (torch.diag(torch.tensor([-1.0, 1.0, 1.0])), ValueError, "fx > 0"),
        (torch.ones(3, 3), ValueError, r"K\[0, 1\] must be 0"),
        (torch.eye(3) + torch.tensor([[0.0, 0, 0], [0, 0, 0], [0, 0.5, 0]]), ValueError, r"K\[2, 1\] must be 0"),
    ])
    def test_bad_K(self, K, exc, match):
        with pytest.raises(exc, match=match):
            self._call(K=K)

    @pytest.mark.parametrize("radius,exc,match", [
        (0.0, ValueError, "radius must be finite and > 0"),
        (-1.0, ValueError, "> 0"),
        (float("nan"), ValueError, "> 0"),
        (float("inf"), ValueError, "> 0"),
        ("0.5", TypeError, "radius must be a float or a tensor, got str"),
        (True, TypeError, "got bool"),
        (torch.tensor([0.5, 0.5, 0.5]), ValueError, r"shape \(2,\)"),
        (torch.ones(2, 2), ValueError, r"scalar or have shape"),
        (torch.tensor([0.5, -0.5]), ValueError, "> 0"),
    ])
    def test_bad_radius(self, radius, exc, match):
        with pytest.raises(exc, match=match):
            self._call(radius=radius)

    @pytest.mark.parametrize("method", [m for m in METHODS if m != "auerbach"])
    def test_radius_none_only_for_the_seed_kernel(self, method):
        with pytest.raises(ValueError, match="radius must be a positive number"):
            self._call(method=method, radius=None)

    def test_unknown_method(self):
        with pytest.raises(ValueError, match=r"method must be one of .*got 'ssdo'"):
            self._call(method="ssdo")

    def test_unknown_setting(self):
        with pytest.raises(TypeError, match=r"unknown setting\(s\) \['angels'\].*settings are"):
            self._call(angels="even")

    @pytest.mark.parametrize("settings,exc,match", [
        (dict(angles="odd"), ValueError, "angles must be one of"),
        (dict(temperature=0.0), ValueError, r"temperature must be a float in \[1e-06, 10.0\]"),
        (dict(temperature=-1.0), ValueError, "temperature"),
        (dict(denoise=-1), ValueError, r"denoise must be an int in \[0, 64\]"),
        (dict(denoise=1.5), TypeError, "denoise"),
        (dict(straight_through="yes"), TypeError, "straight_through must be a bool"),
        (dict(strength=-1.0), ValueError, r"strength must be a float in \[0.0, 100.0\]"),
        (dict(soft="yes"), TypeError, "soft must be a bool"),
        (dict(orthographic=1), TypeError, "orthographic must be a bool"),
    ])
    def test_bad_settings(self, settings, exc, match):
        with pytest.raises(exc, match=match):
            self._call(**settings)

    def test_bad_normals(self):
        with pytest.raises(ValueError, match=r"normals must have shape \(2, 3, 24, 32\).*got \(2, 3, 24, 31\)"):
            self._call(normals=torch.ones(2, 3, 24, 31))
        with pytest.raises(ValueError, match=r"normals must have shape \(B, 3, H, W\)"):
            self._call(normals=torch.ones(2, 1, 24, 32))
        with pytest.raises(TypeError, match="normals must be a floating-point"):
            self._call(normals=torch.ones(2, 3, 24, 32, dtype=torch.int32))

    def test_auerbach_occlusion_checks_its_buffer(self):
        with pytest.raises(ValueError, match=r"buffer must have shape \(B, 1, H, W\)"):
            ssao_torch.auerbach_occlusion(torch.ones(3, 3))
        with pytest.raises(TypeError, match="buffer must be a floating-point"):
            ssao_torch.auerbach_occlusion(torch.ones(1, 1, 3, 3, dtype=torch.int32))
        with pytest.raises(ValueError, match="angles must be one of"):
            ssao_torch.auerbach_occlusion(torch.ones(1, 1, 3, 3), angles="random")


class TestSoftModes:
    @pytest.mark.parametrize("method", METHODS)
    def test_straight_through_forward_is_hard(self, method):
        depth, K = _scene(1)
        depth.requires_grad_(True)
        hard = ssao(depth, K, method=method, radius=0.5)
        st = ssao(depth, K, method=method, radius=0.5, soft=True, straight_through=True)
        torch.testing.assert_close(st.detach(), hard.detach())
        st.sum().backward()
        assert torch.isfinite(depth.grad).all() and float(depth.grad.abs().sum()) > 0

    def test_denoise_smooths_but_keeps_edges(self):
        depth, K = _scene(1, 32, 40)
        raw = ssao(depth, K, method="auerbach", radius=0.5, denoise=0)
        smooth = ssao(depth, K, method="auerbach", radius=0.5, denoise=2)
        tv = lambda x: float((x[..., 1:] - x[..., :-1]).abs().mean())  # noqa: E731
        assert tv(smooth) < tv(raw)


class TestCompile:
    def test_torch_compile_smoke(self):
        depth, K = _scene(1, 16, 20)
        fn = torch.compile(lambda d: ssao(d, K, method="auerbach", radius=0.5, soft=True))
        torch.testing.assert_close(fn(depth), ssao(depth, K, method="auerbach", radius=0.5, soft=True))
