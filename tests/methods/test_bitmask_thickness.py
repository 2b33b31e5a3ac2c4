"""Method "bitmask" with a per-pixel thickness map: equal to the float when uniform, read at
the taps (the occluder's thickness, not the receiver's), gradients to the map, and the
validator's checks of a map (shape, range, NaN)."""

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch.methods.bitmask import BitmaskSettings
from ssao_torch.settings import setting

FAST = dict(slices=4, steps=4, sectors=16)


def bitmask(depth, K, radius=0.5, **settings):
    return ssao_torch.ssao(depth, K, method="bitmask", radius=radius, **settings)


def _bumpy_crease(h, w, seed=0):
    depth, K, _ = analytic.crease(h, w)
    bump = 0.02 * torch.rand(depth.shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return depth + bump, K


# --------------------------------------------------------------------------- a uniform map is the float


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("nearest", [False, True])
def test_uniform_map_equals_the_float(soft, nearest):
    depth, K, _ = analytic.crease(16, 20)
    depth = torch.cat((depth, depth.flip(-1)))  # (2, 1, H, W)
    settings = dict(radius=1.5, soft=soft, nearest_texel=nearest, **FAST)
    want = bitmask(depth, K, thickness=0.4, **settings)
    got = bitmask(depth, K, thickness=torch.full((2, 1, 16, 20), 0.4, dtype=torch.float64), **settings)
    shared = bitmask(depth, K, thickness=torch.full((1, 1, 16, 20), 0.4, dtype=torch.float64), **settings)
    assert float((1.0 - want).mean()) > 0.02  # the case is occluded
    assert float((got - want).abs().max()) < 1e-12
    assert torch.equal(got, shared)


def test_float32_map_on_float64_depth():
    depth, K, _ = analytic.crease(12, 16)
    want = bitmask(depth, K, radius=1.5, thickness=0.5, **FAST)
    got = bitmask(depth, K, radius=1.5, thickness=torch.full((1, 1, 12, 16), 0.5), **FAST)
    assert got.dtype == torch.float64 and float((got - want).abs().max()) < 1e-12


def test_per_view_maps_are_per_view():
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.expand(2, -1, -1, -1)
    maps = torch.stack((torch.full((1, 12, 16), 0.1), torch.full((1, 12, 16), 3.0))).double()
    got = bitmask(depth, K, radius=1.5, thickness=maps, **FAST)
    for i, t in enumerate((0.1, 3.0)):
        assert float((got[i] - bitmask(depth[:1], K, radius=1.5, thickness=t, **FAST)[0]).abs().max()) < 1e-12


# --------------------------------------------------------------------------- the occluder's thickness


def test_thicker_occluders_darken_the_floor_behind_them():
    """On the ``thin`` scene (poles, plates and a fin on a floor): a map larger on the
    occluders' pixels only darkens the floor, whose own thickness is unchanged: the
    thickness is read at the tap, not at the receiving pixel."""
    from ssao_torch.truth.scenes import load_scene, scene_views

    scene = load_scene("thin")
    depth, K, normals = scene_views(scene, 24, 32)
    depth, K, normals = depth.double(), K.double(), normals.double()
    floor_normal = normals[0, :, -1, 16]  # the bottom row's centre sees the floor
    floor = ((normals * floor_normal.view(1, 3, 1, 1)).sum(1, keepdim=True) > 0.99) & (depth > 0)
    assert 0.2 < float(floor.double().mean()) < 0.8
    settings = dict(radius=scene.radius, slices=3, steps=4, sectors=16, normals=normals)
    base = bitmask(depth, K, thickness=torch.ones_like(depth), **settings)
    thick = bitmask(depth, K, thickness=torch.where(floor, 1.0, 4.0).double(), **settings)
    assert bool((thick <= base + 1e-12).all())
    darker = (base - thick)[floor]
    assert float(darker.mean()) > 0.005 and float(darker.max()) > 0.05
    # The floor's own thickness matters only where the floor occludes the floor.
    floor_thick = bitmask(depth, K, thickness=torch.where(floor, 4.0, 1.0).double(), **settings)
    assert float((base - floor_thick)[floor].mean()) < float(darker.mean())


# --------------------------------------------------------------------------- soft mode


def test_gradcheck_thickness_map():
    depth, K = _bumpy_crease(6, 8)
    g = torch.Generator().manual_seed(1)
    thickness = (0.2 + 0.6 * torch.rand((1, 1, 6, 8), generator=g, dtype=torch.float64)).requires_grad_(True)

    def f(t):
        return bitmask(depth, K, radius=1.5, soft=True, slices=2, steps=2, sectors=4, thickness=t, temperature=0.1)

    vis = f(thickness)
    vis.sum().backward()
    assert float(thickness.grad.abs().sum()) > 0 and bool(torch.isfinite(thickness.grad).all())
    assert torch.autograd.gradcheck(f, (thickness,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_map_gradients_under_checkpointed_bands():
    from ssao_torch.sampling import memory_budget

    depth, K = _bumpy_crease(6, 8)
    t = torch.full((1, 1, 6, 8), 0.5, dtype=torch.float64, requires_grad=True)
    settings = dict(radius=1.5, soft=True, thickness=t, slices=2, steps=2, sectors=8)
    whole = torch.autograd.grad(bitmask(depth, K, **settings).sum(), t)[0]
    with memory_budget(64 * 1024):  # the map alone records the graph: checkpointed one-row bands
        banded = torch.autograd.grad(bitmask(depth, K, **settings).sum(), t)[0]
    assert float(whole.abs().sum()) > 0 and float((whole - banded).abs().max()) < 1e-10


def test_background_gives_no_nan():
    depth, K, _ = analytic.crease(12, 16)
    depth = depth.clone()
    depth[..., :3, :] = float("nan")
    t = torch.full((1, 1, 12, 16), 0.5, dtype=torch.float64, requires_grad=True)
    vis = bitmask(depth, K, radius=1.5, soft=True, thickness=t, **FAST)
    vis.sum().backward()
    assert bool(torch.isfinite(vis).all()) and bool(torch.isfinite(t.grad).all())
    assert bool((vis[..., :3, :] == 1).all())


# --------------------------------------------------------------------------- checks


@pytest.mark.parametrize("shape, match", [
    ((1, 1, 12, 17), r"\(2, 1, 12, 16\) or \(1, 1, 12, 16\) to match depth, got \(1, 1, 12, 17\)"),
    ((3, 1, 12, 16), r"\(2, 1, 12, 16\) or \(1, 1, 12, 16\) to match depth, got \(3, 1, 12, 16\)"),
])
def test_map_of_the_wrong_size(shape, match):
    depth, K, _ = analytic.crease(12, 16)
    with pytest.raises(ValueError, match="thickness must be a map of shape " + match):
        bitmask(depth.expand(2, -1, -1, -1), K, thickness=torch.ones(shape, dtype=torch.float64))


@pytest.mark.parametrize("shape", [(1, 2, 12, 16), (12, 16), (1, 12, 16)])
def test_map_of_the_wrong_layout(shape):
    with pytest.raises(ValueError, match=r"thickness must be .*\(B, 1, H, W\).* got a tensor of shape"):
        BitmaskSettings(thickness=torch.ones(shape))


@pytest.mark.parametrize("bad", [float("nan"), 0.0, -1.0, 101.0, float("inf")])
def test_map_values_are_checked(bad):
    t = torch.ones(1, 1, 6, 8)
    t[0, 0, 2, 3] = bad
    with pytest.raises(ValueError, match=f"thickness must be a float in \\(0.0, 100.0\\].*got a tensor holding {bad!r}"):
        BitmaskSettings(thickness=t)


def test_only_map_fields_take_maps():
    from ssao_torch.methods.gtao import GTAOSettings

    with pytest.raises(ValueError, match="falloff must be .* got a tensor of shape \\(1, 1, 6, 8\\)"):
        GTAOSettings(falloff=torch.full((1, 1, 6, 8), 0.1))
    with pytest.raises(ValueError, match="map=True needs learnable=True"):
        setting(1.0, kind=float, range=(0.0, 1.0), map=True)


def test_module_learns_a_map_parameter():
    depth, K = _bumpy_crease(8, 10)
    t = torch.nn.Parameter(torch.full((1, 1, 8, 10), 0.5, dtype=torch.float64))
    module = ssao_torch.SSAO(method="bitmask", radius=1.5, soft=True, thickness=t, slices=2, steps=2, sectors=8)
    assert [name for name, _ in module.named_parameters()] == ["thickness"]
    vis = module(depth.expand(2, -1, -1, -1), K)
    vis.sum().backward()
    assert vis.shape == (2, 1, 8, 10) and float(t.grad.abs().sum()) > 0
    want = bitmask(depth, K, radius=1.5, soft=True, thickness=0.5, slices=2, steps=2, sectors=8)
    assert float((vis[:1] - want).detach().abs().max()) < 1e-12
