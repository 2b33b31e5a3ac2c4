"""multi_bounce against the published fit (Jimenez et al. 2016, sec. 5), written out here in
another form: the cubic as a line in albedo, ``rho * p1(V) + p0(V)``, with

``p1(V) = 2.0404 V^3 - 4.7951 V^2 + 2.7552 V`` and ``p0(V) = -0.3324 V^3 + 0.6417 V^2 + 0.6903 V``,

and its properties: never darker than single bounce, increasing in albedo, 1 at V = 1."""

import numpy as np
import pytest
import torch

import ssao_torch
from ssao_torch.multibounce import multi_bounce


def published(v: np.ndarray, rho) -> np.ndarray:
    """The paper's fit in monomial form, float64, with the max against V and the clamp to 1."""
    p1 = 2.0404 * v ** 3 - 4.7951 * v ** 2 + 2.7552 * v
    p0 = -0.3324 * v ** 3 + 0.6417 * v ** 2 + 0.6903 * v
    return np.minimum(np.maximum(v, rho * p1 + p0), 1.0)


V = np.linspace(0.0, 1.0, 21)


class TestMultiBounce:
    @pytest.mark.parametrize("rho", [0.0, 0.3, 0.6, 0.85, 1.0])
    def test_matches_the_published_curve(self, rho):
        v = torch.from_numpy(V).view(1, 1, 1, -1)
        out = multi_bounce(v, rho)
        assert out.shape == (1, 1, 1, 21) and out.dtype == torch.float64
        np.testing.assert_allclose(out.flatten().numpy(), published(V, rho), rtol=0, atol=1e-12)

    def test_hand_computed_points(self):
        # rho = 1 at V = 0.5: a = 1.708, b = -4.1534, c = 3.4455 -> ((0.854 - 4.1534) 0.5 + 3.4455) 0.5
        v = torch.tensor([0.5], dtype=torch.float64).view(1, 1, 1, 1)
        assert multi_bounce(v, 1.0).item() == pytest.approx(0.8979, abs=1e-12)
        # rho = 0 at V = 0.5: the cubic gives 0.464025 < 0.5, so the max keeps V
        assert multi_bounce(v, 0.0).item() == 0.5

    def test_never_darker_increasing_in_albedo_and_one_at_full_visibility(self):
        v = torch.linspace(0, 1, 101, dtype=torch.float64).view(1, 1, 1, -1)
        out = torch.cat([multi_bounce(v, r / 10) for r in range(11)], dim=1)  # (1, 11, 1, 101): rho 0, 0.1, .., 1
        assert bool((out >= v).all()) and bool((out <= 1).all())
        assert bool((out.diff(dim=1) >= 0).all())  # brighter albedo, brighter result
        inner = out[:, 4:, :, 1:-1]  # rho >= 0.4, 0 < V < 1: the cubic lies strictly above V
        assert bool((inner > v[..., 1:-1]).all()) and bool((inner.diff(dim=1) > 0).all())
        assert bool((out[..., -1] == 1).all()) and bool((out[..., 0] == 0).all())
        # the fit at V = 1 is a + b + c = 0.9996 + 0.0005 rho, above 1 beyond rho = 0.8 (clamped there)
        assert sum(s * 1.0 + i for s, i in ((2.0404, -0.3324), (-4.7951, 0.6417), (2.7552, 0.6903))) > 1.0

    def test_colour_albedo_is_per_channel_and_broadcasts(self):
        v = torch.rand(2, 1, 5, 6, dtype=torch.float64)
        rgb = torch.tensor([0.9, 0.5, 0.1], dtype=torch.float64).view(1, 3, 1, 1)
        out = multi_bounce(v, rgb)
        assert out.shape == (2, 3, 5, 6)
        for c, rho in enumerate((0.9, 0.5, 0.1)):
            assert torch.equal(out[:, c:c + 1], multi_bounce(v, rho))
        per_pixel = torch.rand(2, 1, 5, 6, dtype=torch.float64)
        out = multi_bounce(v, per_pixel)
        np.testing.assert_allclose(out.numpy(), published(v.numpy(), per_pixel.numpy()), atol=1e-12)

    def test_gradcheck_both_arguments(self):
        # away from the kink where the cubic meets V and from the clamp at 1
        v = (0.2 + 0.6 * torch.rand(1, 1, 3, 4, dtype=torch.float64)).requires_grad_()
        rho = (0.5 + 0.4 * torch.rand(1, 3, 3, 4, dtype=torch.float64)).requires_grad_()
        assert torch.autograd.gradcheck(multi_bounce, (v, rho))
        out = multi_bounce(v, rho)
        assert bool((out > v).all())  # the cubic branch, so albedo has a gradient
        (g,) = torch.autograd.grad(out.sum(), rho)
        assert bool((g > 0).all())

    def test_float32_and_no_nan(self):
        v = torch.tensor([0.0, 1e-8, 0.5, 1.0]).view(1, 1, 1, 4)
        out = multi_bounce(v, torch.tensor([[[[0.7]]]]))
        assert out.dtype == torch.float32 and bool(torch.isfinite(out).all())

    def test_rejects_bad_arguments(self):
        v = torch.full((1, 1, 4, 4), 0.5)
        with pytest.raises(TypeError, match="visibility"):
            multi_bounce(np.full((1, 1, 4, 4), 0.5), 0.5)
        with pytest.raises(TypeError, match="visibility"):
            multi_bounce(torch.ones(1, 1, 4, 4, dtype=torch.int64), 0.5)
        with pytest.raises(ValueError, match=r"visibility must have shape \(B, 1, H, W\), got \(1, 3, 4, 4\)"):
            multi_bounce(torch.full((1, 3, 4, 4), 0.5), 0.5)
        with pytest.raises(ValueError, match="visibility must lie in"):
            multi_bounce(torch.full((1, 1, 4, 4), 1.5), 0.5)
        with pytest.raises(ValueError, match="visibility must lie in"):
            multi_bounce(torch.full((1, 1, 4, 4), float("nan")), 0.5)
        with pytest.raises(ValueError, match=r"albedo must lie in \[0, 1\], got 1.2"):
            multi_bounce(v, 1.2)
        with pytest.raises(TypeError, match="albedo"):
            multi_bounce(v, True)
        with pytest.raises(TypeError, match="albedo"):
            multi_bounce(v, "0.5")
        with pytest.raises(ValueError, match=r"albedo must be a float or a tensor of shape .* got \(1, 2, 4, 4\)"):
            multi_bounce(v, torch.full((1, 2, 4, 4), 0.5))
        with pytest.raises(ValueError, match=r"got \(1, 3, 5, 4\)"):
            multi_bounce(v, torch.full((1, 3, 5, 4), 0.5))
        with pytest.raises(ValueError, match="albedo must lie in"):
            multi_bounce(v, torch.full((1, 3, 4, 4), -0.1))
        with pytest.raises(TypeError, match="albedo"):
            multi_bounce(v, torch.ones(1, 1, 4, 4, dtype=torch.int32))


# --------------------------------------------------------------------------- through ssao()


@pytest.mark.parametrize("method", ssao_torch.METHODS)
def test_albedo_option_of_every_method(method):
    from ssao_torch.camera import intrinsics_from_fov

    depth = torch.full((2, 1, 12, 16), 2.0, dtype=torch.float64)
    depth[..., 6:, :] = 1.6  # a step: some occlusion
    depth[0, 0, 0, 0] = 0.0  # background
    K = intrinsics_from_fov(60.0, 12, 16, dtype=torch.float64)
    single = ssao_torch.ssao(depth, K, method=method, radius=0.5)
    rgb = torch.tensor([0.9, 0.5, 0.1], dtype=torch.float64).view(1, 3, 1, 1)
    multi = ssao_torch.ssao(depth, K, method=method, radius=0.5, albedo=rgb)
    assert multi.shape == (2, 3, 12, 16) and multi.dtype == depth.dtype
    assert torch.equal(multi, multi_bounce(single, rgb))
    assert bool((multi >= single - 1e-12).all()) and float(multi[0, :, 0, 0].min()) == 1.0


def test_albedo_is_learned_through_the_module():
    from ssao_torch.camera import intrinsics_from_fov

    depth = torch.full((1, 1, 12, 16), 2.0)
    depth[..., 6:, :] = 1.6
    albedo = torch.nn.Parameter(torch.tensor(0.6))
    ao = ssao_torch.SSAO(method="gtao", radius=0.5, soft=True, albedo=albedo)
    assert [name for name, _ in ao.named_parameters()] == ["albedo"]
    ao(depth, intrinsics_from_fov(60.0, 12, 16)).sum().backward()
    assert albedo.grad is not None and float(albedo.grad) > 0  # brighter albedo, more light


def test_albedo_is_checked_by_name():
    from ssao_torch.camera import intrinsics_from_fov

    with pytest.raises(ValueError, match="albedo"):
        ssao_torch.ssao(torch.full((1, 1, 8, 8), 2.0), intrinsics_from_fov(60.0, 8, 8), method="crytek",
                        radius=0.5, albedo=1.5)
