"""The slice taps' weight (ssao_torch.methods.falloff.tap_weight) against its written-out form."""

import pytest
import torch

import analytic
from ssao_torch.api import prepare
from ssao_torch.methods.falloff import falloff_weight, tap_weight
from ssao_torch.methods.slices import slices
from ssao_torch.methods.taps import slice_taps, step_jitter, tap_image


@pytest.mark.parametrize("mode", ["hard", "soft", "straight-through"])
@pytest.mark.parametrize("falloff", [0.0, 0.3])
def test_tap_weight_is_falloff_times_taps_weight(mode, falloff):
    """Values and gradients (to depth and radius) of tap_weight equal falloff_weight * weight,
    on a crease with taps off screen and beyond the radius."""
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.clone().requires_grad_(True)
    radius = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    call = prepare(depth, K, method="gtao", radius=radius, soft=mode != "hard", slices=2, steps=3,
                   falloff=falloff, temperature=0.05, straight_through=mode == "straight-through")
    frame, settings, ops = call.frame, call.settings, call.ops
    sampling = settings.sampling
    image, jitter = tap_image(frame), step_jitter(frame, sampling)
    got, expected = [], []
    for s, sl in slices(frame, call.radius, sampling, ops):
        for taps in slice_taps(frame, sl, s, call.radius, sampling, ops, image, jitter):
            distance = torch.sqrt(taps.dist2)
            got.append(tap_weight(taps, distance, call.radius, settings.falloff, ops))
            expected.append(falloff_weight(distance, call.radius, settings.falloff, ops) * taps.weight)
    got, expected = torch.cat(got, dim=2), torch.cat(expected, dim=2)
    assert 0.05 < float(expected.detach().mean()) < 0.95  # some taps count, some do not
    torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
    if mode != "hard":
        for a, b in zip(torch.autograd.grad(got.sum(), (depth, radius), retain_graph=True),
                        torch.autograd.grad(expected.sum(), (depth, radius))):
            torch.testing.assert_close(a, b, atol=1e-10, rtol=1e-9)
