"""The per-method contract shared by the slice methods "gtao" and "bitmask".

Each test runs once per method with that method's fast settings, and holds these two methods
to more than ``tests/test_contract.py`` asks of every method (tilted and orthographic planes,
float32, wider margins, radius gradients); scale and batch invariance are left to that suite.
The method-specific tests (presets, bent normals, thickness, slow references) stay in
test_gtao.py / test_bitmask.py.
"""

import math

import pytest
import torch

import analytic
import ssao_torch

#: method -> settings that keep each test fast
FAST = {"gtao": dict(slices=4, steps=4), "bitmask": dict(slices=4, steps=4, sectors=16)}
#: method -> (image size, value of the infinite background pixel) of the background test
BACKGROUND = {"gtao": ((16, 20), float("inf")), "bitmask": ((12, 16), -float("inf"))}

pytestmark = pytest.mark.parametrize("method", list(FAST))


def run(method, depth, K, radius=0.5, **settings):
    return ssao_torch.ssao(depth, K, method=method, radius=radius, **settings)


@pytest.mark.parametrize("scene", [analytic.fronto_plane, analytic.tilted_plane])
def test_plane_unoccluded(method, scene):
    depth, K = scene(16, 20)
    vis = run(method, depth, K, radius=0.5)
    assert float(vis[depth > 0].min()) > 0.999


@pytest.mark.parametrize("size", [(48, 64), (37, 53)])
def test_float32_plane_unoccluded_at_defaults(method, size):
    # With seed 0, step 0 of slice 0 at pixel (0, 0) lies on the pixel itself: in float32 its
    # offset is rounding noise, which must not occlude (it darkened that pixel to 0.77).
    depth, K = analytic.fronto_plane(*size, dtype=torch.float32)
    vis = run(method, depth, K, radius=0.5, denoise=0)
    assert float(vis.min()) > 0.999


@pytest.mark.parametrize("soft", [False, True])
def test_orthographic_plane_unoccluded(method, soft):
    h, w = 16, 20
    K = torch.tensor([[8.0, 0.0, w / 2], [0.0, 8.0, h / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    depth = torch.full((1, 1, h, w), 3.0, dtype=torch.float64)
    vis = run(method, depth, K, radius=0.5, orthographic=True, soft=soft, **FAST[method])
    assert float(vis.min()) > (0.999 if not soft else 0.97)


def test_crease_darker_than_open_floor(method):
    depth, K, row = analytic.crease(24, 32)
    vis = run(method, depth, K, radius=1.5, **FAST[method])  # the floor's first row is 0.5 from the wall
    at_crease = float(vis[0, 0, row + 1, 8:24].mean())  # the floor next to the wall
    open_floor = float(vis[0, 0, -1, 8:24].mean())
    assert at_crease < open_floor - 0.15
    assert open_floor > 0.99


def test_slot_darker_than_open_floor(method):
    slot, open_floor, K = analytic.slot(24, 32)
    floor = (slot == open_floor) & (open_floor < 5.9)  # the slot's floor, seen in both
    in_slot = float(run(method, slot, K, radius=1.0, **FAST[method])[floor].mean())
    on_floor = float(run(method, open_floor, K, radius=1.0, **FAST[method])[floor].mean())
    assert in_slot < on_floor - 0.1
    assert on_floor > 0.99


def test_soft_converges_to_hard(method):
    fast = FAST[method]
    depth, K, _ = analytic.crease(12, 16)
    hard = run(method, depth, K, **fast)
    errors = [float((run(method, depth, K, soft=True, temperature=t, **fast) - hard).abs().mean())
              for t in (1e-1, 1e-2, 1e-4)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3


def test_background_is_one_with_finite_gradients(method):
    (h, w), infinite = BACKGROUND[method]
    depth, K, _ = analytic.crease(h, w)
    depth = depth.clone()
    depth[0, 0, :3, :5] = 0.0
    depth[0, 0, 5, 5] = float("nan")
    depth[0, 0, 6, 6] = infinite
    depth.requires_grad_(True)
    radius = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    vis = run(method, depth, K, radius=radius, soft=True, **FAST[method])
    background = ~torch.isfinite(depth.detach()) | (depth.detach() <= 0)
    assert bool((vis[background] == 1).all()) and bool(torch.isfinite(vis).all())
    vis.sum().backward()
    assert bool(torch.isfinite(depth.grad).all()) and bool((depth.grad[background] == 0).all())
    assert math.isfinite(float(radius.grad)) and float(radius.grad) != 0.0
