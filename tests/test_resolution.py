"""Reduced resolution: ``ssao(..., downsample=s)`` and its depth-aware upsample."""

from __future__ import annotations

import pytest
import torch

import analytic
from ssao_torch import METHODS, SSAO, ssao
from ssao_torch.camera import depth_to_points
from ssao_torch.resolution import depth_aware_upsample, downsample_intrinsics


@pytest.mark.parametrize("method", METHODS)
def test_plane_stays_unoccluded_and_crease_darkens(method):
    depth, K = analytic.fronto_plane(24, 32)
    vis = ssao(depth, K, method=method, radius=0.5, downsample=2)
    assert vis.shape == depth.shape and bool((vis > 0.97).all())
    crease, K, row = analytic.crease(24, 32)
    vis = ssao(crease, K, method=method, radius=0.5, downsample=2)
    assert float(vis[0, 0, row - 1].mean()) < float(vis[0, 0, 2].mean()) - 0.03


def test_the_small_camera_sees_the_same_points():
    """Pixel (s i, s j) of the full image and pixel (i, j) of the small one unproject alike."""
    depth, K, _ = analytic.crease(23, 31)
    for s in (2, 3):
        full = depth_to_points(depth, K.unsqueeze(0))[:, :, ::s, ::s]
        small = depth_to_points(depth[:, :, ::s, ::s], downsample_intrinsics(K.unsqueeze(0), s))
        torch.testing.assert_close(small, full, rtol=1e-12, atol=1e-12)


def test_upsample_keeps_a_constant_and_each_surface_its_own_value():
    """Constant visibility stays constant; across a depth edge each side takes its own
    surface's value where a plain bilinear upsample would blend them."""
    depth, _ = analytic.block_before_wall(12, 16)
    valid = depth > 0
    small, s = depth[:, :, ::2, ::2], 2
    c = torch.full_like(small, 0.7)
    torch.testing.assert_close(depth_aware_upsample(c, small, small > 0, depth, valid, s), torch.full_like(depth, 0.7))
    side = torch.where(small < 2.5, torch.full_like(small, 0.2), torch.full_like(small, 0.9))  # block 0.2, wall 0.9
    up = depth_aware_upsample(side, small, small > 0, depth, valid, s)
    truth = torch.where(depth < 2.5, torch.full_like(depth, 0.2), torch.full_like(depth, 0.9))
    plain = torch.nn.functional.interpolate(side, scale_factor=2, mode="bilinear", align_corners=False)
    assert float((up - truth).abs().max()) < 0.02
    assert float((plain - truth).abs().max()) > 0.2  # the case needs depth awareness


def test_background_is_one_and_never_nan():
    depth, K, _ = analytic.crease(24, 32)
    depth = depth.clone()
    depth[..., :5, :7] = float("nan")
    depth[..., 10:13, 20:] = 0.0
    depth[..., 0::2, 30] = float("inf")  # background on every sampled pixel of a column
    for method in ("gtao", "hemisphere"):
        vis = ssao(depth, K, method=method, radius=0.5, downsample=2)
        assert bool(torch.isfinite(vis).all())
        bad = ~(torch.isfinite(depth) & (depth > 0))
        assert bool((vis[bad] == 1).all())


def test_soft_gradients_reach_depth_k_and_radius():
    depth, K, _ = analytic.crease(8, 10)
    depth = depth[:, :, :7, :9].clone().requires_grad_(True)
    K = K.clone().requires_grad_(True)
    radius = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)

    def fn(d, k, r):
        return ssao(d, k, method="gtao", radius=r, soft=True, downsample=2, slices=2, steps=2, denoise=0)

    assert torch.autograd.gradcheck(fn, (depth, K, radius), eps=1e-6, atol=1e-5, rtol=1e-3, fast_mode=True)


def test_module_per_pixel_map_and_batch_agree():
    """SSAO(downsample=2) is the function; a per-pixel setting map is point-sampled with
    depth; each view of a batch is the view alone."""
    depth, K, _ = analytic.crease(20, 28)
    thickness = torch.full_like(depth, 1.0)
    batch = torch.cat((depth, depth.flip(-1)))
    module = SSAO(method="bitmask", radius=0.5, downsample=2, slices=2, steps=3)
    torch.testing.assert_close(module(batch, K), ssao(batch, K, method="bitmask", radius=0.5, downsample=2,
                                                      slices=2, steps=3))
    torch.testing.assert_close(
        ssao(depth, K, method="bitmask", radius=0.5, downsample=2, slices=2, steps=3, thickness=thickness),
        ssao(depth, K, method="bitmask", radius=0.5, downsample=2, slices=2, steps=3, thickness=1.0))
    second = ssao(depth.flip(-1), K, method="bitmask", radius=0.5, downsample=2, slices=2, steps=3)
    torch.testing.assert_close(module(batch, K)[1:], second)


@pytest.mark.parametrize("value, error", [(0, ValueError), (9, ValueError), (1.5, TypeError), (True, TypeError),
                                          ("2", TypeError)])
def test_bad_downsample(value, error):
    depth, K = analytic.fronto_plane(8, 8)
    with pytest.raises(error, match="downsample must be an int in"):
        ssao(depth, K, method="gtao", radius=0.5, downsample=value)
    with pytest.raises(error, match="downsample"):
        SSAO(method="gtao", radius=0.5, downsample=value)


def test_bad_inputs_are_named_before_the_small_call():
    depth, K = analytic.fronto_plane(8, 8)
    with pytest.raises(ValueError, match="normals must have shape"):
        ssao(depth, K, method="gtao", radius=0.5, downsample=2, normals=torch.zeros(1, 3, 4, 4, dtype=depth.dtype))
    with pytest.raises(TypeError, match="K must be a torch.Tensor"):
        ssao(depth, [[1.0]], method="gtao", radius=0.5, downsample=2)
    with pytest.raises(ValueError, match="method must be one of"):
        ssao(depth, K, method="nope", radius=0.5, downsample=2)


def test_benchmark_writes_its_report(tmp_path):
    pytest.importorskip("trimesh", reason="the benchmark scores against the ray-traced reference ([truth] extra)")
    from benchmarks import resolution

    out = tmp_path / "RESOLUTION.md"
    assert resolution.main(["--quick", "--cache", "", "--out", str(out)]) == 0
    assert "memory: filling 64 MiB takes" in out.read_text()
    rows = [line for line in out.read_text().splitlines() if line.startswith("| `")]
    assert [row.split("|")[1].strip() for row in rows] == ["`gtao`", "`hemisphere`"]
    assert all(len(row.strip("|").split("|")) == 7 for row in rows)
