"""The contract every registered method keeps, parametrised over the registry.

A method added to ``ssao_torch.methods.REGISTRY`` runs every test here, at its defaults
unless :data:`FAST` names cheaper settings for it. Gradients (float64 gradcheck of the soft
mode in depth, K, radius and every learnable setting) have their own registry-wide suite in
``tests/test_gradients.py``. What is specific to one method (its
presets, its slow per-pixel reference, its options) is tested in ``tests/methods/``.
"""

from __future__ import annotations

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch.methods import METHODS, REGISTRY
from ssao_torch.methods.common import TEMPERATURE_RANGE

#: method -> settings that keep these tests fast (fewer taps; the contract holds at any count)
FAST: dict[str, dict] = {
    "hbao": dict(directions=4, steps=4),
    "gtao": dict(slices=2, steps=4),
    "bitmask": dict(slices=2, steps=4, sectors=16),
}

pytestmark = pytest.mark.parametrize("method", METHODS)


def run(method: str, depth: torch.Tensor, K: torch.Tensor, radius=0.5, **kwargs) -> torch.Tensor:
    settings = {**FAST.get(method, {}), **kwargs}
    return ssao_torch.ssao(depth, K, method=method, radius=radius, **settings)


def test_registry_and_methods_agree(method):
    assert method in REGISTRY and tuple(REGISTRY) == ssao_torch.METHODS


@pytest.mark.parametrize("soft", [False, True])
def test_fronto_plane_unoccluded(method, soft):
    depth, K = analytic.fronto_plane(16, 20)
    vis = run(method, depth, K, soft=soft)
    assert vis.shape == depth.shape and vis.dtype == depth.dtype
    # a sigmoid at a tie is 1/2; a method that is one smooth function (no separate hard mode:
    # learned, on its soft gtao prior) may darken a bare plane by a fraction of a percent
    smooth = getattr(REGISTRY[method].settings, "SMOOTH", False)
    assert float(vis.min()) > (0.9 if soft else 0.995 if smooth else 0.999)


def test_crease_darker_than_open_floor(method):
    depth, K, row = analytic.crease(24, 32)
    vis = run(method, depth, K, radius=1.5)
    at_crease = float(vis[0, 0, row + 1, 8:24].mean())  # the floor next to the wall
    open_floor = float(vis[0, 0, -1, 8:24].mean())
    assert at_crease < open_floor - 0.02


def test_scale_invariance(method):
    depth, K, _ = analytic.crease(16, 20)
    a = run(method, depth, K, radius=0.5)
    b = run(method, depth * 3.7, K, radius=0.5 * 3.7)
    assert torch.allclose(a, b, atol=1e-9)


def test_batch_invariance(method):
    crease, K, _ = analytic.crease(16, 20)
    slot, _, _ = analytic.slot(16, 20)
    both = run(method, torch.cat((crease, slot)), K, radius=torch.tensor([0.5, 0.7], dtype=torch.float64))
    assert torch.allclose(both[0:1], run(method, crease, K, radius=0.5), atol=1e-12)
    assert torch.allclose(both[1:2], run(method, slot, K, radius=0.7), atol=1e-12)


def test_soft_converges_to_hard(method):
    depth, K, _ = analytic.crease(12, 16)
    hard = run(method, depth, K)
    default = REGISTRY[method].settings.DEFAULT_TEMPERATURE
    temperatures = [max(default * f, TEMPERATURE_RANGE[0]) for f in (1.0, 1e-2, 1e-4)]
    errors = [float((run(method, depth, K, soft=True, temperature=t) - hard).abs().mean()) for t in temperatures]
    assert errors[0] >= errors[1] >= errors[2]
    assert errors[2] < 2e-3


def test_background_is_one_with_finite_gradients(method):
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.clone()
    depth[0, 0, :3, :5] = 0.0
    depth[0, 0, 5, 5] = float("nan")
    depth[0, 0, 6, 6] = float("inf")
    depth.requires_grad_(True)
    vis = run(method, depth, K, soft=True)
    background = ~torch.isfinite(depth.detach()) | (depth.detach() <= 0)
    assert bool((vis[background] == 1).all()) and bool(torch.isfinite(vis).all())
    vis.sum().backward()
    assert bool(torch.isfinite(depth.grad).all()) and bool((depth.grad[background] == 0).all())
