"""bitmask's soft tap ranges by the native kernel (``methods/bitmask_ranges_kernel.c``):
values and gradients against the tensor code on built-in scenes, where it runs and where it
does not, and the tensor code where it cannot be built."""

from __future__ import annotations

import pytest
import torch

from method_checks import recorded_outputs, scene_view
from ssao_torch import native, ssao
from ssao_torch.methods import bitmask, bitmask_ranges

H, W = 40, 56


def _view(name: str) -> tuple[torch.Tensor, torch.Tensor, float]:
    return scene_view(name, H, W)


def _counted(monkeypatch) -> list:
    """What each chunk's ``tap_ranges`` returned (None: the kernel did not run; the real one runs)."""
    return recorded_outputs(monkeypatch, bitmask_ranges, "tap_ranges")


def _fit(depth, K, radius, kernel: bool, monkeypatch, **settings):
    """A soft call and the gradients of a weighted sum of its visibility with respect to
    the depth, ``K``, the radius and the thickness."""
    x, k = depth.clone().requires_grad_(True), K.clone().requires_grad_(True)
    r = torch.tensor(radius, requires_grad=True)
    thickness = torch.tensor(settings.pop("thickness", 1.0), requires_grad=True)
    with monkeypatch.context() as patch:
        if not kernel:
            patch.setattr(bitmask_ranges, "applies", lambda *args: False)
        vis = ssao(x, k, method="bitmask", radius=r, soft=True, thickness=thickness, **settings)
        weights = torch.linspace(0.5, 1.5, vis.numel()).view_as(vis)
        (vis * weights).sum().backward()
    return vis.detach(), x.grad, k.grad, r.grad, thickness.grad


def _close(got: torch.Tensor, want: torch.Tensor, scale: float = 1e-3) -> None:
    """Equal within float32 rounding of sums over many taps: relative to the largest value."""
    torch.testing.assert_close(got, want, rtol=scale, atol=scale * float(want.abs().max()))


@pytest.mark.parametrize("name", ["contact", "thin", "grazing"])
@pytest.mark.parametrize("settings", [{}, {"nearest_texel": False}, {"thickness": 0.3, "quality": "balanced"}],
                         ids=["defaults", "bilinear", "thin-balanced"])
def test_values_and_gradients_equal_the_tensor_code(name, settings, monkeypatch):
    depth, K, radius = _view(name)
    calls = _counted(monkeypatch)
    got = _fit(depth, K, radius, True, monkeypatch, **dict(settings))
    assert calls and all(out is not None for out in calls)  # every chunk by the kernel
    calls.clear()
    want = _fit(depth, K, radius, False, monkeypatch, **dict(settings))
    assert not calls
    torch.testing.assert_close(got[0], want[0], rtol=0, atol=2e-5)
    for g, w in zip(got[1:], want[1:]):
        assert torch.isfinite(g).all()
        _close(g, w)


def test_a_batch_with_a_radius_and_a_thickness_per_view(monkeypatch):
    (d1, k1, r1), (d2, k2, r2) = _view("contact"), _view("stairs")
    depth, K = torch.cat((d1, d2)), torch.stack((k1, k2))

    def run(kernel: bool):
        x = depth.clone().requires_grad_(True)
        radius = torch.tensor([r1, r2], requires_grad=True)
        thickness = torch.tensor([1.0, 0.5], requires_grad=True)
        with monkeypatch.context() as patch:
            if not kernel:
                patch.setattr(bitmask_ranges, "applies", lambda *args: False)
            vis = ssao(x, K, method="bitmask", radius=radius, soft=True, thickness=thickness)
            vis.square().sum().backward()
        return vis.detach(), x.grad, radius.grad, thickness.grad

    got, want = run(True), run(False)
    torch.testing.assert_close(got[0], want[0], rtol=0, atol=2e-5)
    for g, w in zip(got[1:], want[1:]):
        _close(g, w)
    assert (got[2] != 0).all() and (got[3] != 0).all()  # each view its own gradient


def test_a_soft_call_without_a_gradient_runs_the_kernel_too(monkeypatch):
    depth, K, radius = _view("contact")
    calls = _counted(monkeypatch)
    with torch.no_grad():
        got = ssao(depth, K, method="bitmask", radius=radius, soft=True)
    assert calls and all(out is not None for out in calls)
    monkeypatch.setattr(bitmask_ranges, "applies", lambda *args: False)  # the same call, the ranges by the tensor code
    with torch.no_grad():
        want = ssao(depth, K, method="bitmask", radius=radius, soft=True)
    torch.testing.assert_close(got, want, rtol=0, atol=2e-5)


@pytest.mark.parametrize("case", ["hard", "falloff", "float64", "map", "off", "straight-through"])
def test_where_it_does_not_apply_the_tensor_code_runs(case, monkeypatch):
    depth, K, radius = _view("contact")
    settings = {"soft": case != "hard"}
    if case == "falloff":
        settings["falloff"] = 0.5
    if case == "float64":
        depth, K = depth.double(), K.double()
    if case == "map":
        settings["thickness"] = torch.full_like(depth, 0.8)
    if case == "straight-through":
        settings["straight_through"] = True
    calls = _counted(monkeypatch)
    with native.using(case != "off"):
        ssao(depth, K, method="bitmask", radius=radius, **settings)
    assert not calls


def test_without_a_compiler_the_tensor_code_gives_the_same_values(monkeypatch):
    depth, K, radius = _view("contact")
    want = _fit(depth, K, radius, False, monkeypatch)
    real = native.load
    monkeypatch.setattr(native, "load", lambda source: None if source == bitmask_ranges._SOURCE else real(source))
    calls = _counted(monkeypatch)
    got = _fit(depth, K, radius, True, monkeypatch)
    assert calls and all(out is None for out in calls)  # asked, and fell back
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=0, atol=0)


def test_no_nan_from_invalid_depth(monkeypatch):
    depth, K, radius = _view("contact")
    broken = depth.clone()
    broken[..., :4, :5] = float("nan")
    broken[..., 10:12, 20:30] = float("inf")
    broken[..., 30:, :3] = -1.0
    x = broken.clone().requires_grad_(True)
    vis = ssao(x, K, method="bitmask", radius=radius, soft=True)
    vis.sum().backward()
    assert torch.isfinite(vis).all() and torch.isfinite(x.grad).all()


def test_the_chunks_keep_their_layout(monkeypatch):
    """Taps in several chunks (a small memory budget) give the same result as in one."""
    depth, K, radius = _view("corner")
    from ssao_torch.sampling import memory_budget

    x = depth.clone().requires_grad_(True)
    with memory_budget(2 ** 16):
        small = ssao(x, K, method="bitmask", radius=radius, soft=True)
        small.sum().backward()
    grad_small = x.grad.clone()
    x.grad = None
    large = ssao(x, K, method="bitmask", radius=radius, soft=True)
    large.sum().backward()
    torch.testing.assert_close(small, large, rtol=0, atol=2e-5)
    _close(grad_small, x.grad)
    assert bitmask.bitmask_ranges is bitmask_ranges
