"""The native normals kernel (``normals_kernel.c``): what ``build_frame`` runs to reconstruct
normals without a gradient. It equals :func:`ssao_torch.camera.normals_from_depth` (the tensor
code) to float rounding on the built-in scenes, on tiny views (where an axis has one, two or
four pixels), with background and invalid depth, for both cameras, batched; it does not run
under autograd; without a compiler the tensor code runs."""

from __future__ import annotations

import functools

import pytest
import torch

from method_checks import kernel_and_tensor_code
from ssao_torch import native, normals_native
from ssao_torch.frame import build_frame
from ssao_torch.truth.scenes import SCENES, load_scene, scene_views


@functools.lru_cache(maxsize=None)
def _view(name: str, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    depth, K, _ = scene_views(load_scene(name), h, w)
    return depth, K.unsqueeze(0)


def _both(depth, K, **kwargs) -> tuple[torch.Tensor, torch.Tensor]:
    """The normals of ``build_frame`` by the kernel and by the tensor code."""
    return kernel_and_tensor_code(normals_native, "native_normals", lambda: build_frame(depth, K, **kwargs).normals)


@pytest.mark.parametrize("name", SCENES)
def test_equals_the_tensor_code_on_the_scenes(name):
    got, want = _both(*_view(name, 48, 64))
    torch.testing.assert_close(got, want, rtol=0.0, atol=1e-6)
    assert not torch.equal(got[0, 0], torch.zeros_like(got[0, 0]))  # not a flat answer


@pytest.mark.parametrize("shape", [(1, 1), (1, 6), (6, 1), (2, 3), (4, 4), (5, 7), (9, 5)])
def test_tiny_views(shape):
    depth, K = _view("contact", *shape)
    got, want = _both(depth, K)
    torch.testing.assert_close(got, want, rtol=0.0, atol=1e-6)


def test_background_and_invalid_depth_and_a_batch():
    (d1, k1), (d2, k2) = _view("overhang", 40, 52), _view("thin", 40, 52)
    depth = torch.cat((d1, d2)).clone()
    depth[0, 0, 5:9, 10:20] = float("nan")
    depth[0, 0, 20:24, 30:40] = float("inf")
    depth[1, 0, 30:34, 5:15] = -1.0
    depth[1, 0, :, :3] = 0.0
    got, want = _both(depth, torch.cat((k1, k2)))
    torch.testing.assert_close(got, want, rtol=0.0, atol=1e-6)
    assert torch.equal(got[0, :, 6, 12], torch.tensor([0.0, 0.0, -1.0]))  # background faces the camera


def test_orthographic_camera():
    depth, _ = _view("stairs", 40, 52)
    K = torch.tensor([[[30.0, 0.0, 26.0], [0.0, 30.0, 20.0], [0.0, 0.0, 1.0]]])
    got, want = _both(depth, K, orthographic=True)
    torch.testing.assert_close(got, want, rtol=0.0, atol=1e-6)


def test_not_under_autograd_nor_float64(monkeypatch):
    monkeypatch.setattr(normals_native, "native_normals", lambda *args: pytest.fail("the kernel ran"))
    depth, K = _view("contact", 24, 32)
    build_frame(depth.clone().requires_grad_(True), K)
    build_frame(depth.double(), K.double())


def test_missing_compiler_runs_the_tensor_code(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-ssao-torch")
    monkeypatch.setenv("SSAO_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_loaded", {})
    depth, K = _view("corner", 24, 32)
    got = build_frame(depth, K).normals
    with native.using(False):
        assert torch.equal(got, build_frame(depth, K).normals)


def test_bands_on_threads_change_nothing(monkeypatch):
    depth, K = _view("thin", 40, 52)
    serial = build_frame(depth, K).normals
    monkeypatch.setattr(native, "PARALLEL_WORK", 0)  # bands of rows on threads at any size
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        assert torch.equal(build_frame(depth, K).normals, serial)
    finally:
        torch.set_num_threads(previous)
