"""The slice taps' weight (ssao_torch.methods.falloff.tap_weight) against its written-out form."""

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch import native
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


@pytest.mark.parametrize("method", ["gtao", "hbao", "bitmask"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_taps_and_visibility_outside_autograd_equal_the_recorded_ones(method, dtype):
    """The tensor code's in-place chains run when autograd records nothing give exactly the
    values of the recorded (out-of-place) chains: taps (with the nearest-texel candidate) and
    visibility. (Its native kernel, which the call without a gradient runs by default, agrees
    within float rounding: tests/methods/test_native_kernels.py.)"""
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.to(dtype)

    def run(record: bool):
        d = depth.clone().requires_grad_(record)
        call = prepare(d, K.to(dtype), method="gtao", radius=1.5, slices=2, steps=3, nearest_texel=True)
        frame, settings, ops = call.frame, call.settings, call.ops
        sampling = settings.sampling
        image, jitter = tap_image(frame), step_jitter(frame, sampling)
        out = []
        for s, sl in slices(frame, call.radius, sampling, ops):
            for taps in slice_taps(frame, sl, s, call.radius, sampling, ops, image, jitter):
                out += [*taps.parts, taps.dist2, taps.weight]
        out.append(ssao_torch.ssao(d, K.to(dtype), method=method, radius=1.5))
        return [t.detach() for t in out]

    with native.using(False):
        recorded, in_place = run(True), run(False)
    assert len(recorded) == len(in_place)
    for a, b in zip(recorded, in_place):
        assert torch.equal(a, b)
