"""Depth MIP levels of the slice methods (``mip=True``, methods.depth_mip): the prefilter and
atlas, level 0 equal to the full-resolution taps, planes and a smooth scene, gradients, errors."""

from __future__ import annotations

import pytest
import torch

import analytic
from method_checks import bumpy, check_background, check_batch_invariance, check_planes_unoccluded
from ssao_torch import ssao
from ssao_torch.methods.depth_mip import MIP_DEPTH_RANGE, atlas_layout, depth_atlas
from ssao_torch.truth.scenes import load_scene, scene_views

SLICE_METHODS = ["gtao", "hbao", "bitmask"]


def test_atlas_layout_and_levels():
    place, size = atlas_layout(5, 8, 2)
    assert place == [(0, 0, 5, 8), (5, 0, 3, 4), (5, 4, 2, 2)] and size == (8, 8)
    image = torch.stack((torch.full((5, 8), 2.0), torch.ones(5, 8))).unsqueeze(0)  # (1, 2, 5, 8)
    atlas = depth_atlas(image, torch.tensor([1.0]), 2)
    assert atlas.shape == (1, 2, 8, 8)
    torch.testing.assert_close(atlas[:, :, :5], image)  # level 0 is the image itself
    for row, col, h, w in place[1:]:  # a constant image stays constant at every level
        torch.testing.assert_close(atlas[:, :, row:row + h, col:col + w], image[:, :, :h, :w])


def test_prefilter_keeps_the_far_surface():
    # One 2 x 2 block: three texels on a far wall (depth 5 and 5.1), one a radius in front (4).
    depth = torch.tensor([[[[5.0, 5.1], [4.0, 5.0]]]], dtype=torch.float64)
    image = torch.cat((depth, torch.ones_like(depth)), dim=1)
    radius = torch.tensor([1.0], dtype=torch.float64)
    coarse = depth_atlas(image, radius, 1)[0, 0, 2, 0]
    # 4.0 lies 1.1 > MIP_DEPTH_RANGE * radius in front of the farthest texel: left out
    assert 1.1 > MIP_DEPTH_RANGE
    torch.testing.assert_close(coarse, torch.tensor(15.1 / 3.0, dtype=torch.float64))
    # within (1 - fade) of the range of the farthest texel every texel counts fully: the mean
    near = torch.tensor([[[[5.0, 5.1], [5.05, 5.0]]]], dtype=torch.float64)
    image = torch.cat((near, torch.ones_like(near)), dim=1)
    torch.testing.assert_close(depth_atlas(image, radius, 1)[0, 0, 2, 0], near.mean())


@pytest.mark.parametrize("method", SLICE_METHODS)
def test_level_zero_equals_full_resolution(method):
    # mip_offset 16: every tap (< 2^16 px away) reads level 0, i.e. the full-resolution depth.
    depth, K = bumpy(1, 24, 32, seed=3)
    base = ssao(depth, K, method=method, radius=0.5)
    torch.testing.assert_close(ssao(depth, K, method=method, radius=0.5, mip=True, mip_offset=16.0), base,
                               atol=1e-9, rtol=0)
    coarse = ssao(depth, K, method=method, radius=0.5, mip=True, mip_offset=0.0)
    assert float((coarse - base).abs().max()) > 1e-4  # taps from 1 px on read coarse levels


@pytest.mark.parametrize("method", SLICE_METHODS)
def test_planes_unoccluded(method):
    # mip_offset 0: every tap a pixel or more away reads a coarse level; a plane stays open.
    check_planes_unoccluded(method, mip=True, mip_offset=0.0)


@pytest.mark.parametrize("method", ["gtao", "hbao"])
def test_smooth_scene_close_to_full_resolution(method):
    # The bound: the mip's change is smaller than the change the sampling noise makes (another
    # seed). On a smooth surface a coarse texel's weighted average lies within the surface's
    # curvature over the block of the full-resolution depth, far below what moves a horizon.
    scene = load_scene("terrain")
    depth, K, _ = scene_views(scene, 96, 128)
    base = ssao(depth, K, method=method, radius=scene.radius)
    mip = ssao(depth, K, method=method, radius=scene.radius, mip=True)
    other_seed = ssao(depth, K, method=method, radius=scene.radius, seed=1)
    change, noise = float((mip - base).abs().mean()), float((other_seed - base).abs().mean())
    assert 0.0 < change < noise


@pytest.mark.parametrize("method", SLICE_METHODS)
def test_gradcheck(method):
    depth, K = bumpy(1, 6, 7, seed=4)
    radius = torch.tensor([0.8], dtype=torch.float64)
    counts = {"hbao": {"directions": 2, "steps": 2}}.get(method, {"slices": 2, "steps": 2})

    def f(d, r):
        return ssao(d, K, method=method, radius=r, soft=True, temperature=0.1, mip=True, mip_offset=0.0,
                    mip_levels=2, **counts)

    assert torch.autograd.gradcheck(f, (depth.requires_grad_(True), radius.requires_grad_(True)), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("method", SLICE_METHODS)
def test_batch_background_and_float32(method):
    check_batch_invariance(method)
    check_background(method, mip=True, mip_offset=0.0)
    depth, K = bumpy(1, 16, 20, seed=1)
    single = ssao(depth.float(), K.float(), method=method, radius=0.5, mip=True, mip_offset=0.0)
    double = ssao(depth, K, method=method, radius=0.5, mip=True, mip_offset=0.0)
    assert single.dtype == torch.float32 and float((single.double() - double).abs().max()) < 1e-3


def test_soft_blend_converges_to_the_hard_level():
    depth, K = bumpy(1, 16, 20, seed=2)
    hard = ssao(depth, K, method="gtao", radius=0.5, mip=True, mip_offset=0.0)
    errors = [float((ssao(depth, K, method="gtao", radius=0.5, mip=True, mip_offset=0.0, soft=True,
                          temperature=t) - hard).abs().mean()) for t in (1e-1, 1e-3, 1e-5)]
    assert errors == sorted(errors, reverse=True) and errors[-1] < 2e-3


@pytest.mark.parametrize("field, value, error", [
    ("mip", 1, TypeError), ("mip_levels", 0, ValueError), ("mip_levels", 9, ValueError),
    ("mip_levels", 2.0, TypeError), ("mip_offset", -0.5, ValueError), ("mip_offset", float("nan"), ValueError),
])
@pytest.mark.parametrize("method", SLICE_METHODS)
def test_bad_values(method, field, value, error):
    depth, K = analytic.fronto_plane(8, 8)
    with pytest.raises(error, match=field):
        ssao(depth, K, method=method, radius=0.5, **{field: value})


def test_hbao_per_sample_refuses_mip():
    depth, K = analytic.fronto_plane(8, 8)
    with pytest.raises(ValueError, match="mip=True needs form='horizon'"):
        ssao(depth, K, method="hbao", radius=0.5, form="per_sample", mip=True)


def test_benchmark_writes_its_report(tmp_path):
    pytest.importorskip("trimesh", reason="the benchmark scores against the ray-traced reference ([truth] extra)")
    from benchmarks import mip

    out = tmp_path / "MIP.md"
    assert mip.main(["--quick", "--cache", "", "--out", str(out)]) == 0
    rows = [line for line in out.read_text().splitlines() if line.startswith("| `")]
    assert [row.split("|")[1].strip() for row in rows] == ["`gtao`"]
    assert all(len(row.strip("|").split("|")) == 7 for row in rows)
