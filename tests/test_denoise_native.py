"""The native depth-aware blur (``denoise_kernel.c``): what :func:`ssao_torch.denoise.depth_aware_blur`
runs without a gradient. It equals the tensor code (both 1-D passes, the background rule)
to float rounding on the built-in scenes for one and three channels and several radii, on
tiny views (a radius wider than the view), with background and invalid depth in a batch; it
does not run under autograd or in float64; without a compiler the tensor code runs."""

from __future__ import annotations

import functools

import pytest
import torch

from method_checks import kernel_and_tensor_code
from ssao_torch import denoise_native, native
from ssao_torch.denoise import depth_aware_blur
from ssao_torch.frame import build_frame
from ssao_torch.truth.scenes import SCENES, load_scene, scene_views


@functools.lru_cache(maxsize=None)
def _frame(name: str, h: int, w: int):
    depth, K, _ = scene_views(load_scene(name), h, w)
    return build_frame(depth, K.unsqueeze(0), with_normals=False)


def _values(shape, seed: int = 0) -> torch.Tensor:
    return torch.rand(shape, generator=torch.Generator().manual_seed(seed))


def _both(values, depth, valid, radius, **kwargs) -> tuple[torch.Tensor, torch.Tensor]:
    """The blur by the kernel and by the tensor code."""
    return kernel_and_tensor_code(denoise_native, "native_blur",
                                  lambda: depth_aware_blur(values, depth, valid, radius, **kwargs))


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("channels, radius", [(1, 1), (1, 2), (3, 2), (1, 5)])
def test_equals_the_tensor_code_on_the_scenes(name, channels, radius):
    frame = _frame(name, 48, 64)
    values = _values((1, channels, 48, 64))
    got, want = _both(values, frame.depth, frame.valid, radius)
    torch.testing.assert_close(got, want, rtol=0.0, atol=2e-6)
    assert (got - values).abs().amax() > 0.05  # it blurred


def test_the_depth_edge_scale():
    frame = _frame("stairs", 40, 52)
    values = _values((1, 1, 40, 52), seed=3)
    got, want = _both(values, frame.depth, frame.valid, 3, depth_sigma=0.2)
    torch.testing.assert_close(got, want, rtol=0.0, atol=2e-6)


@pytest.mark.parametrize("shape", [(1, 1), (1, 6), (6, 1), (2, 3), (5, 7)])
def test_tiny_views(shape):
    frame = _frame("contact", *shape)
    values = _values((1, 1, *shape))
    got, want = _both(values, frame.depth, frame.valid, 4)  # wider than the view
    torch.testing.assert_close(got, want, rtol=0.0, atol=2e-6)


def test_background_and_invalid_depth_and_a_batch():
    depth = torch.cat((scene_views(load_scene("overhang"), 40, 52)[0], scene_views(load_scene("thin"), 40, 52)[0]))
    depth[0, 0, 5:9, 10:20] = float("nan")
    depth[0, 0, 20:24, 30:40] = float("inf")
    depth[1, 0, 30:34, 5:15] = -1.0
    depth[1, 0, :, :3] = 0.0
    K = scene_views(load_scene("thin"), 40, 52)[1].expand(2, 3, 3)
    frame = build_frame(depth, K, with_normals=False)
    values = _values((2, 2, 40, 52), seed=1)
    got, want = _both(values, frame.depth, frame.valid, 2)
    torch.testing.assert_close(got, want, rtol=0.0, atol=2e-6)
    background = ~frame.valid.expand_as(values)
    assert torch.equal(got[background], values[background])  # background keeps its value


def test_not_under_autograd_nor_float64(monkeypatch):
    monkeypatch.setattr(denoise_native, "native_blur", lambda *args: pytest.fail("the kernel ran"))
    frame = _frame("contact", 24, 32)
    values = _values((1, 1, 24, 32))
    depth_aware_blur(values.clone().requires_grad_(True), frame.depth, frame.valid, 2)
    depth_aware_blur(values.double(), frame.depth.double(), frame.valid, 2)


def test_missing_compiler_runs_the_tensor_code(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-ssao-torch")
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_loaded", {})
    frame = _frame("corner", 24, 32)
    values = _values((1, 1, 24, 32))
    got = depth_aware_blur(values, frame.depth, frame.valid, 2)
    with native.using(False):
        assert torch.equal(got, depth_aware_blur(values, frame.depth, frame.valid, 2))


def test_bands_on_threads_change_nothing(monkeypatch):
    frame = _frame("thin", 40, 52)
    values = _values((1, 1, 40, 52))
    serial = depth_aware_blur(values, frame.depth, frame.valid, 2)
    monkeypatch.setattr(native, "PARALLEL_WORK", 0)  # bands of rows on threads at any size
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        assert torch.equal(depth_aware_blur(values, frame.depth, frame.valid, 2), serial)
    finally:
        torch.set_num_threads(previous)
