"""Useful gradients end to end: depth from an AO image, a setting learned from an AO image,
and a small network trained with an AO loss (ssao_torch.inverse)."""

from __future__ import annotations

import pytest
import torch

import ssao_torch
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.inverse import DepthRefiner, recover_depth, smoothness_energy, visibility_loss
from single_thread import one_thread  # noqa: F401  (the fixture)


pytestmark = pytest.mark.usefixtures("one_thread")


def _bump_scene(h=30, w=40, height=0.6, sigma=4.0):
    """A wall at z = 3 with a Gaussian bump towards the camera; the free (unknown) pixels
    are all but a 3-pixel border, where the wall is known."""
    K = intrinsics_from_fov(60.0, h, w)
    v = torch.arange(h, dtype=torch.float32).view(h, 1)
    u = torch.arange(w, dtype=torch.float32).view(1, w)
    flat = torch.full((1, 1, h, w), 3.0)
    bump = height * torch.exp(-((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / (2 * sigma ** 2))
    free = torch.zeros_like(flat, dtype=torch.bool)
    free[..., 3:-3, 3:-3] = True
    return flat - bump, flat, free, K


# The largest allowed RMSE of the recovered depth, as a fraction of the flat wall's RMSE
# (measured: crytek 0.11, auerbach 0.56 on this scene).
_RECOVERY = {"crytek": 0.3, "auerbach": 0.7}
# The settings these were measured at: the unblurred kernels (a blur averages each pixel's
# gradient with its neighbours', and the bump's flanks then pull against each other).
_SETTINGS = {"crytek": dict(samples=16, denoise=0), "auerbach": dict(denoise=0)}


@pytest.mark.parametrize("method", [m for m in _RECOVERY if m in ssao_torch.METHODS])
def test_recover_bump_from_its_ao_image(method):
    true, flat, free, K = _bump_scene()
    settings = _SETTINGS[method]
    target = ssao_torch.ssao(true, K, method=method, radius=1.0, soft=True, **settings)
    out = recover_depth(target, flat, K, method=method, radius=1.0, iterations=150, lr=0.03,
                        smoothness=0.3, free=free, **settings)
    assert float(out.losses[0] / out.losses[-1]) >= 10.0, "the loss must fall by an order of magnitude"
    err_flat = float(((flat - true)[free] ** 2).mean().sqrt())
    err = float(((out.depth - true)[free] ** 2).mean().sqrt())
    assert err <= _RECOVERY[method] * err_flat, f"recovered depth RMSE {err:.3f} vs flat wall {err_flat:.3f}"
    # The bump grows towards the camera where it should: its top is the nearest point.
    centre = out.depth[0, 0, 13:17, 18:22].mean()
    assert float(centre) < 3.0 - 0.2
    assert bool(torch.equal(out.depth[~free], flat[~free])), "known pixels must not move"


def test_recover_depth_keeps_background_and_rejects_bad_arguments():
    true, flat, free, K = _bump_scene(12, 14)
    flat = flat.clone()
    flat[..., 0, :] = 0.0  # a background row
    target = ssao_torch.ssao(true, K, method="auerbach", radius=1.0, soft=True)
    out = recover_depth(target, flat, K, method="auerbach", radius=1.0, iterations=3)
    assert bool((out.depth[..., 0, :] == 0).all())
    assert out.losses.shape == out.data_losses.shape == (3,)
    with pytest.raises(ValueError, match="iterations"):
        recover_depth(target, flat, K, method="auerbach", radius=1.0, iterations=0)
    with pytest.raises(ValueError, match="target"):
        recover_depth(target[..., 1:], flat, K, method="auerbach", radius=1.0)
    with pytest.raises(ValueError, match="free"):
        recover_depth(target, flat, K, method="auerbach", radius=1.0, free=free.float())
    for bad in (0, True, 2.0):
        with pytest.raises(ValueError, match="scale must be an int >= 1"):
            recover_depth(target, flat, K, method="auerbach", radius=1.0, scale=bad)


def test_recover_depth_on_a_coarse_grid_changes_depth_smoothly():
    true, flat, free, K = _bump_scene(12, 16)
    target = ssao_torch.ssao(true, K, method="auerbach", radius=1.0, soft=True)
    fine = recover_depth(target, flat, K, method="auerbach", radius=1.0, iterations=3, free=free)
    coarse = recover_depth(target, flat, K, method="auerbach", radius=1.0, iterations=3, free=free, scale=4)
    assert bool(torch.equal(coarse.depth[~free], flat[~free]))
    rough = lambda d: float(smoothness_energy(d, free))  # noqa: E731
    assert rough(coarse.depth) < rough(fine.depth)


def test_smoothness_energy_is_zero_on_planes_and_positive_on_bumps():
    true, flat, _, _ = _bump_scene(12, 14)
    valid = torch.ones_like(flat, dtype=torch.bool)
    v = torch.arange(12.0).view(1, 1, 12, 1)
    tilted = flat + 0.1 * v
    assert float(smoothness_energy(tilted, valid)) < 1e-10
    assert float(smoothness_energy(true, valid)) > 1e-4
    # A background pixel's neighbourhood is left out (its jump to 0 is no curvature).
    holed = tilted.clone()
    holed[..., 5, 5] = 0.0
    assert float(smoothness_energy(holed, holed > 0)) < 1e-10


def test_learn_radius_from_an_ao_image():
    """A setting as a learnable parameter: the radius that made an image is found again."""
    true, _, _, K = _bump_scene()
    target = ssao_torch.ssao(true, K, method="auerbach", radius=0.8, soft=True)
    radius = torch.nn.Parameter(torch.tensor(0.5))
    ao = ssao_torch.SSAO(method="auerbach", radius=radius, soft=True)
    opt = torch.optim.Adam(ao.parameters(), lr=0.02)
    losses = []
    for _ in range(80):
        loss = visibility_loss(ao(true, K), target, true > 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[0] / losses[-1] >= 10.0
    assert abs(float(radius.detach()) - 0.8) < 0.05


def _bumpy_batch(n: int, h: int, w: int, g: torch.Generator) -> torch.Tensor:
    """(n, 1, h, w) walls at z = 3 with three random Gaussian bumps each."""
    v = torch.arange(h, dtype=torch.float32).view(1, h, 1)
    u = torch.arange(w, dtype=torch.float32).view(1, 1, w)
    depth = torch.full((n, h, w), 3.0)
    for _ in range(3):
        cu, cv = torch.rand(n, 1, 1, generator=g) * w, torch.rand(n, 1, 1, generator=g) * h
        s = 1.5 + 2.5 * torch.rand(n, 1, 1, generator=g)
        a = 0.5 * torch.rand(n, 1, 1, generator=g)
        depth = depth - a * torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * s * s))
    return depth.unsqueeze(1)


def test_depth_refiner_trained_with_an_ao_loss():
    """Noisy depth in, refined depth out, trained only on the AO mismatch: on held-out
    maps the refined depth's AO is much closer to the clean depth's AO than the noisy one's."""
    torch.manual_seed(0)
    h, w = 16, 16
    K = intrinsics_from_fov(60.0, h, w)
    ao = ssao_torch.SSAO(method="auerbach", radius=1.0, soft=True, denoise=0)
    g = torch.Generator().manual_seed(1)
    test_clean = _bumpy_batch(4, h, w, torch.Generator().manual_seed(2))
    test_noisy = test_clean * (1 + 0.01 * torch.randn(test_clean.shape, generator=g))
    test_target = ao(test_clean, K)
    valid = test_clean > 0

    net = DepthRefiner(channels=16, layers=3)
    with torch.no_grad():
        assert torch.equal(net(test_noisy), test_noisy), "an untrained refiner is the identity"
        before = float(visibility_loss(ao(test_noisy, K), test_target, valid))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(60):
        clean = _bumpy_batch(4, h, w, g)
        noisy = clean * (1 + 0.01 * torch.randn(clean.shape, generator=g))
        loss = visibility_loss(ao(net(noisy), K), ao(clean, K), clean > 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(visibility_loss(ao(net(test_noisy), K), test_target, valid))
    assert after <= before / 3.0, f"held-out AO loss {before:.2e} -> {after:.2e}"


def test_depth_refiner_keeps_background_and_bounds_the_change():
    net = DepthRefiner(channels=4, layers=2, max_change=0.05)
    torch.nn.init.normal_(net.net[-1].weight, std=10.0)
    depth = torch.full((1, 1, 6, 6), 2.0)
    depth[..., 0, 0] = 0.0
    depth[..., 0, 1] = float("nan")
    with torch.no_grad():
        out = net(depth)
    assert float(out[..., 0, 0]) == 0.0 and bool(torch.isnan(out[..., 0, 1]))
    valid = torch.isfinite(depth) & (depth > 0)
    assert bool(((out[valid] - 2.0).abs() <= 0.05 * 2.0 + 1e-6).all())
    with pytest.raises(ValueError, match="max_change"):
        DepthRefiner(max_change=1.5)
