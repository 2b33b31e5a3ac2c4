"""Hostile but legal inputs: huge, tiny and rescaled depths, extreme grids, malformed K.

Each test reproduces a failure seen on hostile inputs (NaN out of the API, a crash in
``grid_sample``'s backward, a K that is not an intrinsics matrix accepted) and checks the
class of inputs, not one value.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import torch

import ssao_torch
from ssao_torch.api import SSAO, auerbach_occlusion, gtao_bent_normals, ssao
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.methods.common import TEMPERATURE_RANGE
from ssao_torch.sampling import sample_offsets

METHODS = ssao_torch.METHODS
H, W = 12, 16


def _scene(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return 2.0 + 0.3 * torch.rand(1, 1, H, W, generator=g), intrinsics_from_fov(60.0, H, W)


# --------------------------------------------------------------------------- grids


def test_nan_grid_reads_the_edge_and_backward_is_finite():
    image = torch.arange(8.0).view(1, 1, 2, 4).requires_grad_(True)
    off = torch.zeros(1, 2, 2, 4, 2)
    off[0, 0] = float("nan")
    off[0, 1] = 1e30
    off.requires_grad_(True)
    out = sample_offsets(image, off)
    assert torch.isfinite(out).all()
    assert (out[0, 1, 0] == image[0, 0, 1, 3]).all()  # far right and below: the corner texel
    out.sum().backward()
    assert torch.isfinite(image.grad).all() and torch.isfinite(off.grad).all()


@pytest.mark.parametrize("method", ["hbao", "bitmask"])
def test_temperature_beyond_its_range_is_refused(method):
    d0, K = _scene()
    with pytest.raises(ValueError, match="temperature"):
        ssao(d0, K, method=method, radius=0.5, soft=True, temperature=1e10)


@pytest.mark.parametrize("end", [0, 1])
@pytest.mark.parametrize("method", ["hbao", "bitmask"])
def test_temperature_at_its_range_ends_gives_finite_gradients(method, end):
    # A separate process: an all-NaN grid once died in grid_sampler_2d_backward here.
    tau = TEMPERATURE_RANGE[end]
    code = textwrap.dedent(f"""
        import torch, ssao_torch
        from ssao_torch.camera import intrinsics_from_fov
        torch.manual_seed(0)
        d = 2.0 + 0.2 * torch.rand(1, 1, 10, 12); d[..., 6:] += 10.0; d.requires_grad_(True)
        ssao_torch.ssao(d, intrinsics_from_fov(60.0, 10, 12), method={method!r}, radius=0.5, soft=True,
                        temperature={tau!r}).sum().backward()
        assert bool(torch.isfinite(d.grad).all())
        print("done")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "done" in proc.stdout, proc.stderr[-2000:]


# --------------------------------------------------------------------------- depth values


@pytest.mark.parametrize("sky", [torch.finfo(torch.float32).max, 1e30])
@pytest.mark.parametrize("method", METHODS)
def test_huge_finite_sky_is_background(method, sky):
    d0, K = _scene()
    d = d0.clone()
    d[..., :4, :] = sky
    vis = ssao(d, K, method=method, radius=0.5)
    assert torch.isfinite(vis).all()
    assert (vis[..., :4, :] == 1).all()
    # max_depth marks the same pixels as background explicitly, with the same result.
    assert torch.equal(ssao(d, K, method=method, radius=0.5, max_depth=100.0), vis)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["hbao", "crytek", "gtao"])
def test_a_float_max_sky_is_background_beside_a_huge_radius(method, dtype):
    """At a radius of 5e29, 2**32 radii reach past float32's largest value: a sky written as
    that value is still background (within SKY_FACTOR of it), with finite soft gradients."""
    scale = 1e30
    d = (2.0 + 0.5 * torch.rand(1, 1, 10, 12, generator=torch.Generator().manual_seed(3), dtype=dtype)) * scale
    d[..., :3, :] = torch.finfo(dtype).max
    d.requires_grad_(True)
    K = torch.tensor([[100.0, 0.0, 5.5], [0.0, 100.0, 4.5], [0.0, 0.0, 1.0]], dtype=dtype)
    vis = ssao(d, K, method=method, radius=0.5 * scale, soft=True)
    assert torch.isfinite(vis).all() and (vis[..., :3, :] == 1).all()
    (grad,) = torch.autograd.grad(vis.sum(), d)
    assert torch.isfinite(grad).all()


def test_max_depth_marks_far_pixels_as_background():
    d0, K = _scene()
    d = d0.clone()
    d[..., :, :5] = 50.0
    as_zero = d.clone()
    as_zero[..., :, :5] = 0.0
    for fn in (lambda x, **kw: ssao(x, K, method="gtao", radius=0.5, **kw),
               lambda x, **kw: SSAO("gtao", 0.5, **kw)(x, K),
               lambda x, **kw: gtao_bent_normals(x, K, radius=0.5, **kw)[0]):
        assert torch.equal(fn(d, max_depth=10.0), fn(as_zero))
    assert not torch.equal(ssao(d, K, method="gtao", radius=0.5), ssao(as_zero, K, method="gtao", radius=0.5))


@pytest.mark.parametrize("bad, error", [(0.0, ValueError), (-1.0, ValueError), (float("nan"), ValueError),
                                        (True, TypeError), ("10", TypeError)])
def test_max_depth_is_checked(bad, error):
    d0, K = _scene()
    with pytest.raises(error, match="max_depth"):
        ssao(d0, K, method="sao", radius=0.5, max_depth=bad)
    with pytest.raises(error, match="max_depth"):
        SSAO("sao", 0.5, max_depth=bad)


@pytest.mark.parametrize("method", METHODS)
def test_subnormal_depths_are_background(method):
    d = torch.full((1, 1, H, W), 2.0)
    d[..., 3:9, 4:12] = 1e-39
    _, K = _scene()
    vis = ssao(d, K, method=method, radius=0.5)
    assert torch.isfinite(vis).all()
    assert (vis[..., 3:9, 4:12] == 1).all()


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("scale", [1e20, 1e-20])
@pytest.mark.parametrize("method", METHODS)
def test_scaling_depth_and_radius_together(method, scale, soft):
    d0, K = _scene()
    ref = ssao(d0, K, method=method, radius=0.5, soft=soft)
    out = ssao(d0 * scale, K, method=method, radius=0.5 * scale, soft=soft)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, ref, atol=1e-4, rtol=0)


def test_power_of_two_radius_is_exactly_invariant():
    d0, K = _scene()
    ref = ssao(d0, K, method="hbao", radius=0.5)
    assert torch.equal(ssao(d0 * 2.0 ** 40, K, method="hbao", radius=0.5 * 2.0 ** 40), ref)


def test_orthographic_scale_invariance():
    d0, _ = _scene()
    K = torch.tensor([[20.0, 0.0, (W - 1) / 2], [0.0, 20.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    ref = ssao(d0, K, method="gtao", radius=0.5, orthographic=True)
    Ks = K.clone()
    Ks[0, 0] /= 1e20
    Ks[1, 1] /= 1e20  # fx, fy: pixels per scene unit
    out = ssao(d0 * 1e20, Ks, method="gtao", radius=0.5e20, orthographic=True)
    torch.testing.assert_close(out, ref, atol=1e-4, rtol=0)


# --------------------------------------------------------------------------- K


@pytest.mark.parametrize("f", [1e-30, 1e30])
def test_extreme_focal_length_is_refused(f):
    d0, K = _scene()
    K = K.clone()
    K[0, 0] = K[1, 1] = f
    with pytest.raises(ValueError, match="fx must be in"):
        ssao(d0, K, method="gtao", radius=0.5)


@pytest.mark.parametrize("entry", [(1, 0), (0, 1), (2, 0), (2, 1), (2, 2)])
def test_off_pattern_K_is_refused(entry):
    d0, K = _scene()
    K = K.clone()
    K[entry] = 3.0 if entry != (2, 2) else 2.0
    with pytest.raises(ValueError, match=rf"K\[{entry[0]}, {entry[1]}\]"):
        ssao(d0, K, method="sao", radius=0.5)


@pytest.mark.parametrize("K", [torch.zeros(3, 3), torch.tensor([[1.0, 0, 0], [0, 0, 0], [0, 0, 1]])])
def test_singular_K_is_a_value_error(K):
    d0, _ = _scene()
    with pytest.raises(ValueError, match="K"):
        ssao(d0, K, method="sao", radius=0.5)


def test_round_off_in_K_reads_as_the_pattern():
    d0, K = _scene()
    noisy = K.clone()
    noisy[2, 0], noisy[2, 1], noisy[2, 2], noisy[1, 0] = 1e-7, -1e-7, 1.0 + 1e-7, 1e-6
    assert torch.equal(ssao(d0, noisy, method="sao", radius=0.5), ssao(d0, K, method="sao", radius=0.5))


def test_gradcheck_on_a_full_K():
    d0, K = _scene()
    d = d0[..., :6, :8].double()
    K = intrinsics_from_fov(60.0, 6, 8, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda k: ssao(d, k, method="crytek", radius=0.5, soft=True), (K,),
                                    eps=1e-6, atol=1e-5)
    # an optimiser step on the full matrix keeps it acceptable
    ssao(d, K, method="crytek", radius=0.5, soft=True).sum().backward()
    with torch.no_grad():
        K -= 1e-3 * K.grad
    assert torch.isfinite(ssao(d, K, method="crytek", radius=0.5, soft=True)).all()


# --------------------------------------------------------------------------- auerbach_occlusion


def test_soft_auerbach_occlusion_stays_in_range():
    torch.manual_seed(0)
    buffers = [2.0 + torch.rand(1, 1, 16, 16) * s for s in (0.001, 0.05, 0.5, 3.0)]
    for b in buffers:
        occ = auerbach_occlusion(b, soft=True)
        assert float(occ.min()) >= 0.0 and float(occ.max()) <= 24.0


def test_auerbach_occlusion_with_a_huge_sky():
    b = torch.full((1, 1, 8, 8), 2.0)
    b[..., :3, :] = torch.finfo(torch.float32).max
    occ = auerbach_occlusion(b)
    assert torch.isfinite(occ).all() and (occ[..., :3, :] == 0).all()
