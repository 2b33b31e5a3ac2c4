"""A slice's taps by the native kernel (``methods/taps_kernel.c``): every output and its
vector-Jacobian product against the tensor code of ``slice_taps`` on built-in scenes, the
methods that read the taps end to end, where it runs and where it does not, and the tensor
code where it cannot be built."""

from __future__ import annotations

import pytest
import torch

from method_checks import build_without_openmp, recorded_outputs, scene_view
from ssao_torch import native, ssao
from ssao_torch.api import prepare
from ssao_torch.methods import taps_native
from ssao_torch.methods.slices import slices
from ssao_torch.methods.taps import slice_taps, step_jitter, tap_image
from ssao_torch.sampling import memory_budget

H, W = 36, 48


def _taps(depth, K, radius, kernel: bool, monkeypatch, method: str = "gtao", **settings):
    """Every chunk's outputs (the offsets, the foreground reads, the margins, the rays) of
    every slice, concatenated over the taps, and the leaves ``(depth, K, radius)``."""
    x, k = depth.clone().requires_grad_(True), K.clone().requires_grad_(True)
    r = torch.as_tensor(radius, dtype=torch.float32).clone().requires_grad_(True)
    outs = []
    with monkeypatch.context() as patch:
        if not kernel:
            patch.setattr(taps_native, "applies", lambda *args: False)
        call = prepare(x, k, method=method, radius=r, **settings)
        frame, sampling, ops = call.frame, call.settings.sampling, call.ops
        image, jitter = tap_image(frame), step_jitter(frame, sampling)
        for s, sl in slices(frame, call.radius, sampling, ops):
            for taps in slice_taps(frame, sl, s, call.radius, sampling, ops, image, jitter):
                (margin, _, _), (fg, _, _) = taps.terms
                outs.append((*taps.parts, fg, margin, *taps.rays))
    # over the taps, each chunk's positive and negative side apart: (..., 2 k, h, W) in step order
    joined = [torch.cat([p.unflatten(-3, (2, -1)) for p in parts], dim=-3).flatten(-4, -3) for parts in zip(*outs)]
    return joined, (x, k, r)


def _vjp(outs, leaves, seed: int = 0):
    """The gradients of the leaves of a random weighting of every output."""
    g = torch.Generator().manual_seed(seed)
    total = sum((out * torch.rand(out.shape, generator=g)).sum() for out in outs)
    return torch.autograd.grad(total, leaves, allow_unused=True)


def _close(got: torch.Tensor, want: torch.Tensor, scale: float = 1e-3) -> None:
    """Equal within float32 rounding of sums over many taps: relative to the largest value."""
    torch.testing.assert_close(got, want, rtol=scale, atol=scale * float(want.abs().max()))


def _counted(monkeypatch) -> list:
    """What each chunk's ``native_taps`` returned (None: the kernel could not run)."""
    return recorded_outputs(monkeypatch, taps_native, "native_taps")


#: gtao's settings per case: the nearest texel's second candidate (bitmask's default; gtao's
#: is bilinear alone) everywhere but "soft-bilinear" and "straight-through" (whose snapped
#: reads the kernel leaves to the tensor code: test_where_it_does_not_apply...)
CASES = {
    "soft": {"soft": True, "nearest_texel": True},
    "soft-warm": {"soft": True, "temperature": 0.3, "nearest_texel": True},
    "soft-bilinear": {"soft": True, "nearest_texel": False},
    "soft-power": {"soft": True, "temperature": 0.2, "sample_power": 2.0, "nearest_texel": True},
    "hard": {"nearest_texel": True},
    "straight-through": {"soft": True, "straight_through": True, "temperature": 0.2, "nearest_texel": False},
}


@pytest.mark.parametrize("name", ["contact", "stairs", "grazing"])
@pytest.mark.parametrize("case", list(CASES))
def test_outputs_and_their_gradients_equal_the_tensor_code(name, case, monkeypatch):
    depth, K, radius = scene_view(name, H, W)
    calls = _counted(monkeypatch)
    got, got_leaves = _taps(depth, K, radius, True, monkeypatch, **CASES[case])
    assert calls and all(out is not None for out in calls)  # every chunk by the kernel
    calls.clear()
    want, want_leaves = _taps(depth, K, radius, False, monkeypatch, **CASES[case])
    assert not calls
    # Values within 1e-5 of the largest (float32 rounding), 1e-4 with the nearest texel, whose
    # blend is a steep sigmoid of the gap between the two reads (an ulp of the gap moves it).
    # Gradients within 5e-5 of the largest (rounding measured at a few 1e-6), 1e-3 with the
    # nearest texel, whose saturated snap reads within an ulp of a texel centre, where the read's
    # slope is one-sided and each side follows its own rounding of the position (measured 2.4e-4).
    nearest = bool(CASES[case].get("nearest_texel"))
    for a, b in zip(got, want):
        _close(a.detach(), b.detach(), 1e-4 if nearest else 1e-5)
    scale = 1e-3 if nearest else 5e-5
    for a, b in zip(_vjp(got, got_leaves), _vjp(want, want_leaves)):
        assert b is not None and torch.isfinite(a).all()
        _close(a, b, scale)


@pytest.mark.parametrize("method", ["gtao", "hbao", "bitmask"])
def test_the_methods_soft_values_and_gradients_equal_the_tensor_code(method, monkeypatch):
    depth, K, radius = scene_view("contact", H, W)

    def run(kernel: bool):
        x, k = depth.clone().requires_grad_(True), K.clone().requires_grad_(True)
        r = torch.tensor(radius, requires_grad=True)
        with monkeypatch.context() as patch:
            if not kernel:
                patch.setattr(taps_native, "applies", lambda *args: False)
            vis = ssao(x, k, method=method, radius=r, soft=True)
            (vis * torch.linspace(0.5, 1.5, vis.numel()).view_as(vis)).sum().backward()
        return vis.detach(), x.grad, k.grad, r.grad

    calls = _counted(monkeypatch)
    got = run(True)
    assert calls
    want = run(False)
    torch.testing.assert_close(got[0], want[0], rtol=0, atol=2e-5)
    for a, b in zip(got[1:], want[1:]):
        _close(a, b)


def test_a_batch_with_a_radius_and_a_sample_power_per_view(monkeypatch):
    (d1, k1, r1), (d2, k2, r2) = scene_view("contact", H, W), scene_view("stairs", H, W)
    depth, K = torch.cat((d1, d2)), torch.stack((k1, k2))
    power = torch.tensor([1.0, 2.0])
    got, got_leaves = _taps(depth, K, [r1, r2], True, monkeypatch, soft=True, sample_power=power)
    want, want_leaves = _taps(depth, K, [r1, r2], False, monkeypatch, soft=True, sample_power=power)
    for a, b in zip(got, want):
        _close(a.detach(), b.detach(), 1e-5)
    for a, b in zip(_vjp(got, got_leaves), _vjp(want, want_leaves)):
        _close(a, b)


def test_one_thread_and_two_give_the_same_gradients(monkeypatch):
    depth, K, radius = scene_view("contact", H, W)
    threads = torch.get_num_threads()
    results = []
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            outs, leaves = _taps(depth, K, radius, True, monkeypatch, soft=True)
            results.append(_vjp(outs, leaves))
    finally:
        torch.set_num_threads(threads)
    torch.set_num_threads(2)
    try:
        outs, leaves = _taps(depth, K, radius, True, monkeypatch, soft=True)
        again = _vjp(outs, leaves)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(again, results[1]):
        assert torch.equal(a, b)  # run to run, the same sums in the same order
    for a, b in zip(*results):
        _close(a, b, 1e-5)  # the depth's copies per thread add in another order


def test_the_chunks_keep_their_layout(monkeypatch):
    """Taps in several chunks (a small memory budget) give what one chunk gives."""
    depth, K, radius = scene_view("corner", H, W)
    calls = _counted(monkeypatch)
    one, one_leaves = _taps(depth, K, radius, True, monkeypatch, soft=True)
    whole = len(calls)
    with memory_budget(2 ** 14):
        many, many_leaves = _taps(depth, K, radius, True, monkeypatch, soft=True)
    assert len(calls) - whole > 2 * whole  # several chunks per slice
    for a, b in zip(many, one):
        torch.testing.assert_close(a.detach(), b.detach(), rtol=0, atol=0)
    for a, b in zip(_vjp(many, many_leaves), _vjp(one, one_leaves)):
        _close(a, b, 1e-5)


@pytest.mark.parametrize("case", ["orthographic", "mip", "float64", "compile", "native off",
                                  "power with a gradient", "temperature with a gradient", "setting map",
                                  "straight-through snapped"])
def test_where_it_does_not_apply_the_tensor_code_runs(case, monkeypatch):
    depth, K, radius = scene_view("contact", H, W)
    settings = {"soft": True}
    if case == "mip":
        settings["mip"] = True
    if case == "float64":
        depth, K = depth.double(), K.double()
    if case == "temperature with a gradient":
        settings["temperature"] = torch.tensor(0.1, requires_grad=True)
    if case == "straight-through snapped":
        settings.update(straight_through=True, nearest_texel=True)
    if case == "power with a gradient":
        settings["sample_power"] = torch.tensor(1.5, requires_grad=True)
    method = "gtao"
    if case == "setting map":  # a per-pixel thickness: the taps carry it as a channel more
        method, settings["thickness"] = "bitmask", torch.full_like(depth, 0.5)
    seen = recorded_outputs(monkeypatch, taps_native, "applies")
    calls = _counted(monkeypatch)
    x = depth.clone().requires_grad_(True)
    if case == "orthographic":
        settings["orthographic"] = True
    if case == "compile":
        monkeypatch.setattr(taps_native, "get_compile", lambda: True)
    with native.using(case != "native off"):
        call = prepare(x, K, method=method, radius=radius, **settings)
        frame, sampling, ops = call.frame, call.settings.sampling, call.ops
        image, jitter = tap_image(frame), step_jitter(frame, sampling)
        if case == "setting map":
            image = torch.cat((image, frame.depth), dim=1)
        for s, sl in slices(frame, call.radius, sampling, ops):
            for taps in slice_taps(frame, sl, s, call.radius, sampling, ops, image, jitter):
                taps.parts[0].sum()
    assert seen and not any(seen) and not calls


def test_without_a_compiler_the_tensor_code_gives_the_same_values(monkeypatch):
    depth, K, radius = scene_view("contact", H, W)
    want, want_leaves = _taps(depth, K, radius, False, monkeypatch, soft=True)
    real = native.load
    monkeypatch.setattr(native, "load", lambda source: None if source == taps_native._SOURCE else real(source))
    calls = _counted(monkeypatch)
    got, got_leaves = _taps(depth, K, radius, True, monkeypatch, soft=True)
    assert calls and all(out is None for out in calls)
    for a, b in zip(got, want):
        assert torch.equal(a, b)


def test_no_nan_from_invalid_depth():
    depth, K, radius = scene_view("contact", H, W)
    broken = depth.clone()
    broken[..., :4, :5] = float("nan")
    broken[..., 10:12, 20:30] = float("inf")
    broken[..., 30:, :3] = -1.0
    for method in ("gtao", "hbao", "bitmask"):
        x, k = broken.clone().requires_grad_(True), K.clone().requires_grad_(True)
        vis = ssao(x, k, method=method, radius=radius, soft=True)
        vis.sum().backward()
        assert torch.isfinite(vis).all() and torch.isfinite(x.grad).all() and torch.isfinite(k.grad).all()


def test_a_build_without_openmp_gives_the_same_gradients(monkeypatch, tmp_path):
    """Built without OpenMP the forward's bands run on Python threads and the backward's one
    band in the calling thread (its copy of the depth's gradient is shared): the same result."""
    depth, K, radius = scene_view("contact", H, W)
    want = _vjp(*_taps(depth, K, radius, True, monkeypatch, soft=True))
    build_without_openmp(monkeypatch, tmp_path)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        got = _vjp(*_taps(depth, K, radius, True, monkeypatch, soft=True))
    finally:
        torch.set_num_threads(threads)
    assert native.openmp(taps_native._SOURCE) is False
    for a, b in zip(got, want):
        _close(a, b, 1e-5)


def test_without_a_compiler_the_taps_are_sized_for_the_tensor_code(monkeypatch):
    """Where the kernel cannot be built the tensor code runs, and its chunks and bands are
    sized for its own temporaries, not for the kernel's few outputs."""
    depth, K, radius = scene_view("contact", H, W)
    call = prepare(depth, K, method="gtao", radius=radius, soft=True)
    frame, sampling, ops = call.frame, call.settings.sampling, call.ops
    image = tap_image(frame)
    assert taps_native.sizes_native(frame, sampling, ops, image)
    real = native.load
    monkeypatch.setattr(native, "load", lambda source: None if source == taps_native._SOURCE else real(source))
    assert taps_native.applies(frame, sampling, ops, image) and not taps_native.sizes_native(frame, sampling, ops,
                                                                                             image)
