"""Method "learned": the shipped network, its scale-free features, its weights file."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

import analytic
from method_checks import (bumpy, check_background, check_batch_invariance, check_crease_darker,
                           check_module_matches_function, check_planes_unoccluded, check_row_chunks,
                           check_scale_invariance)
from ssao_torch import ssao
from ssao_torch.camera import intrinsics_from_fov
from ssao_torch.frame import build_frame
from ssao_torch.methods import learned
from ssao_torch.methods.learned import FEATURES, WEIGHTS_FILE, LearnedNet, learned_features, load_net


def test_size_of_network_and_weights():
    net = load_net(torch.float32, "cpu")
    assert sum(p.numel() for p in net.parameters()) < 200_000
    assert WEIGHTS_FILE.stat().st_size < 2_000_000


def test_missing_weights_file_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(learned, "WEIGHTS_FILE", tmp_path / "absent.pt")
    load_net.cache_clear()
    try:
        with pytest.raises(FileNotFoundError, match="absent.pt.*train_learned"):
            load_net(torch.float64, "cpu")
    finally:
        load_net.cache_clear()


def test_hard_and_soft_are_the_same():
    depth, K = bumpy(1, 16, 20, seed=3)
    hard = ssao(depth, K, method="learned", radius=0.5)
    soft = ssao(depth, K, method="learned", radius=0.5, soft=True, temperature=0.01)
    torch.testing.assert_close(hard, soft, atol=0, rtol=0)


def test_features_are_scale_free():
    depth, K = bumpy(2, 12, 16, seed=1)
    K3 = K.expand(2, 3, 3)
    a = learned_features(build_frame(depth, K3), torch.tensor([0.5, 0.8], dtype=torch.float64))
    b = learned_features(build_frame(depth * 4.0, K3), torch.tensor([2.0, 3.2], dtype=torch.float64))
    assert a.shape == (2, FEATURES, 12, 16)
    torch.testing.assert_close(a, b)


def test_features_are_bounded_next_to_background():
    depth, K = bumpy(1, 12, 16, seed=1)
    depth[0, 0, :4, :5] = 0.0
    depth[0, 0, 6, 6] = float("nan")
    a = learned_features(build_frame(depth, K.expand(1, 3, 3)), torch.tensor([0.5], dtype=torch.float64))
    assert bool(torch.isfinite(a).all()) and float(a.abs().max()) <= 1.0


def test_open_plane_is_exactly_visible_by_the_gate():
    depth, K = analytic.tilted_plane()
    frame = build_frame(depth, K.expand(1, 3, 3))
    gate = learned.occlusion_gate(learned_features(frame, torch.tensor([0.5], dtype=torch.float64)))
    rows = (depth[0, 0] > 0).any(dim=1).nonzero()[:, 0]
    below_horizon = rows[1:]  # the first row sees the plane edge-on, at the horizon
    assert float(gate[0, 0, below_horizon].max()) == 0.0
    fronto, K2 = analytic.fronto_plane(16, 20)
    gate = learned.occlusion_gate(learned_features(build_frame(fronto, K2.expand(1, 3, 3)),
                                                   torch.tensor([0.5], dtype=torch.float64)))
    assert float(gate.max()) == 0.0


def test_resolution_changes_little_on_a_crease():
    # the kernel's footprint follows the radius, not the pixel grid: half the resolution, a similar image
    fine, K, _ = analytic.crease(48, 64)
    coarse, K2, _ = analytic.crease(24, 32)
    a = ssao(fine, K, method="learned", radius=1.0)[..., ::2, ::2]
    b = ssao(coarse, K2, method="learned", radius=1.0)
    assert float((a - b).abs().mean()) < 0.05


def test_net_output_range_before_the_clamp():
    with torch.no_grad():
        out = LearnedNet()(torch.randn(1, FEATURES, 4, 5) * 100)
    assert float(out.min()) >= -learned.STRETCH and float(out.max()) <= 1 + learned.STRETCH


def test_shared_checks():
    check_planes_unoccluded("learned")
    check_crease_darker("learned", margin=0.05)
    check_scale_invariance("learned")
    check_batch_invariance("learned")
    check_background("learned")
    check_row_chunks("learned")
    check_module_matches_function("learned")


def _trained_like(coarse: int) -> LearnedNet:
    """A float64 network whose output layer is not zero (an untrained one returns its prior)."""
    torch.manual_seed(0)
    net = LearnedNet(coarse=coarse).double()
    torch.nn.init.normal_(net.body[-1].weight, std=0.3)
    return net


def _open_gate(height: int, width: int) -> Tensor:
    """Features with every sample behind the surface (the gate open) and a mid prior, ``(1, FEATURES, h, w)``."""
    x = torch.zeros(1, FEATURES, height, width, dtype=torch.float64)
    x[:, 1:3 * learned.SAMPLES:3] = 1.0
    x[:, -1] = 0.5
    return x


@pytest.mark.parametrize("coarse", [0, 32])
def test_coarse_branch_sees_past_the_local_context(coarse):
    # a change 10 pixels away reaches a pixel through the coarse branch only (the 3 x 3 pair sees 5 x 5)
    net = _trained_like(coarse)
    x = _open_gate(24, 28)
    y = x.clone()
    y[:, :3 * learned.SAMPLES, 12, 22] = -1.0
    with torch.no_grad():
        change = float((net(x) - net(y))[0, 0, 12, 12].abs())
    assert (change > 0.0) == bool(coarse)  # without the branch no path links the two pixels: exactly 0


def test_coarse_branch_gradcheck_on_a_size_not_a_multiple_of_its_cells():
    net = _trained_like(8)
    g = torch.Generator().manual_seed(1)
    x = (_open_gate(7, 9) + 0.3 * torch.rand(1, FEATURES, 7, 9, generator=g, dtype=torch.float64)).clamp(-1, 1)
    assert torch.autograd.gradcheck(net, (x.requires_grad_(),))


@pytest.mark.parametrize("sizes, error, match", [
    ({"coarse": -1}, ValueError, "coarse must be an int >= 0.*got -1"),
    ({"hidden": 0}, ValueError, "hidden must be an int >= 1.*got 0"),
    ({"context": 2.5}, TypeError, "context must be an int.*got float 2.5"),
    ({"coarse": True}, TypeError, "coarse must be an int.*got bool"),
])
def test_network_sizes_are_checked_by_name(sizes, error, match):
    with pytest.raises(error, match=match):
        LearnedNet(**sizes)


def test_untrained_net_returns_the_prior():
    # the last layer starts at zero: the output is the prior, stretched
    net = LearnedNet().double()
    x = torch.zeros(1, FEATURES, 3, 4, dtype=torch.float64)
    x[:, 1:3 * learned.SAMPLES:3] = 1.0  # every sample far behind the surface: the gate is 1
    x[:, -1] = torch.linspace(0.0, 1.0, 12, dtype=torch.float64).view(3, 4)
    occlusion = learned.PRIOR_MARGIN + (1.0 - 2.0 * learned.PRIOR_MARGIN) * (1.0 - x[:, -1:])
    expected = 1.0 - ((1.0 + 2.0 * learned.STRETCH) * occlusion - learned.STRETCH)
    with torch.no_grad():
        torch.testing.assert_close(net(x), expected)


def test_depth_gradient_on_a_bare_plane():
    # nothing occludes a plane: the gate is closed, but the prior's gradient still reaches depth, so a
    # fit that starts from a bare plane moves (a clamped prior gave exactly zero here)
    depth = torch.full((1, 1, 24, 32), 2.0, requires_grad=True)
    K = intrinsics_from_fov(60.0, 24, 32)
    bump = 0.3 * torch.exp(-((torch.arange(32.0) - 16) ** 2).view(1, 32) / 20 - ((torch.arange(24.0) - 12) ** 2).view(24, 1) / 20)
    target = ssao((depth - bump).detach(), K, method="learned", radius=0.5)
    ((ssao(depth, K, method="learned", radius=0.5) - target) ** 2).sum().backward()
    inner = depth.grad[..., 4:-4, 4:-4]
    assert bool(torch.isfinite(depth.grad).all()) and float((inner != 0).float().mean()) > 0.9


def test_prior_is_soft_gtao_at_its_quality():
    depth, K = bumpy(1, 16, 20, seed=2)
    frame = build_frame(depth, K.expand(1, 3, 3))
    prior = learned.prior_visibility(frame, torch.tensor([0.5], dtype=torch.float64))
    gtao = ssao(depth, K, method="gtao", radius=0.5, soft=True, quality=learned.PRIOR.quality)
    valid = frame.valid
    torch.testing.assert_close(prior[valid], gtao[valid])


def test_beats_its_prior_on_unseen_generated_scenes():
    # validation seeds (never trained on) at a size unlike the training data's, against the ray tracer
    from ssao_torch.truth.generator import generated_sample

    gains = []
    for seed in (5000, 5001, 5002):
        s = generated_sample(seed, 48, 64, rays=64)
        valid = s.depth > 0
        err = {m: float(((ssao(s.depth, s.K, method=m, radius=s.radius, **kw) - s.visibility)[valid] ** 2).mean())
               for m, kw in (("learned", {}), ("gtao", {"quality": learned.PRIOR.quality, "soft": True}))}
        gains.append(10.0 * torch.log10(torch.tensor(err["gtao"] / err["learned"])))
    assert float(torch.stack(gains).mean()) > 0.5


@pytest.mark.parametrize("shape", [(1, 1), (1, 6), (2, 2), (2, 7), (7, 9)])
def test_layers_equal_the_modules_they_run(shape):
    """:class:`LearnedNet` runs its layers with in-place SiLUs and a replicate-padded 3 x 3
    convolution without a padded copy: the same values and gradients as the modules' own
    ``nn.Sequential``, at every size down to one pixel (the border strips overlap there)."""
    net = _trained_like(0)
    g = torch.Generator().manual_seed(2)
    x = torch.rand(2, FEATURES, *shape, generator=g, dtype=torch.float64, requires_grad=True)
    weights = torch.rand(2, 1, *shape, generator=g, dtype=torch.float64)
    modules = net.body(x)
    layers = learned._layers(net.body, x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(layers, modules, rtol=0.0, atol=1e-12)
    wanted = torch.autograd.grad((modules * weights).sum(), (x, net.body[4].weight))
    got = torch.autograd.grad((layers * weights).sum(), (x, net.body[4].weight))
    for a, b in zip(got, wanted):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    with torch.no_grad():  # in place outside autograd: the same values
        torch.testing.assert_close(learned._layers(net.body, x), modules, rtol=0.0, atol=1e-12)
