"""Method "gtao" (Jimenez et al. 2016): known values, presets, bent normals, a slow reference.

The contract it shares with bitmask (planes, crease, slot, invariances, soft mode, background)
is in test_horizon_contract.py.
"""

import math

import pytest
import torch

import analytic
import slow_slices
import ssao_torch
from ssao_torch.api import gtao_bent_normals, make_settings
from ssao_torch.frame import build_frame
from ssao_torch.methods.gtao import GTAOSettings
from ssao_torch.methods.horizon import QUALITY_PRESETS

FAST = dict(slices=4, steps=4)


def gtao(depth, K, radius=0.5, **settings):
    return ssao_torch.ssao(depth, K, method="gtao", radius=radius, **settings)


# --------------------------------------------------------------------------- analytic cases


def test_known_values_of_a_crease_corner():
    """The floor pixel next to a 90-degree crease: the wall hides less than half of the
    cosine-weighted hemisphere (it is not infinitely close), but a good part of it."""
    depth, K, row = analytic.crease(24, 32)
    vis = gtao(depth, K, radius=2.0, slices=8, steps=6)
    value = float(vis[0, 0, row + 1, 16])
    assert 0.5 < value < 0.75


# --------------------------------------------------------------------------- invariances


def test_deterministic_noise_and_seed():
    depth, K, _ = analytic.crease(16, 20)
    assert torch.equal(gtao(depth, K, **FAST), gtao(depth, K, **FAST))
    assert not torch.equal(gtao(depth, K, seed=1, **FAST), gtao(depth, K, seed=2, **FAST))


def test_float32_matches_float64():
    depth, K, _ = analytic.crease(16, 20)
    a = gtao(depth, K, **FAST)
    b = gtao(depth.float(), K.float(), **FAST)
    assert b.dtype == torch.float32
    assert float((a - b.double()).abs().mean()) < 1e-3


# --------------------------------------------------------------------------- soft mode


@pytest.mark.parametrize("solid_behind", [False, True])
def test_gradcheck_depth_and_radius(solid_behind):
    depth, K, _ = analytic.crease(5, 6)
    # A generic bump: on exact planes the normals' one-sided differences tie, a kink.
    bump = 0.02 * torch.rand(depth.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    depth = (depth + bump).requires_grad_(True)
    radius = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    falloff = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)

    def f(d, r, fo):
        return gtao(d, K, radius=r, soft=True, slices=2, steps=2, falloff=fo, temperature=0.1,
                    solid_behind=solid_behind)

    assert torch.autograd.gradcheck(f, (depth, radius, falloff), eps=1e-6, atol=1e-5)


# --------------------------------------------------------------------------- settings


def test_quality_presets():
    assert QUALITY_PRESETS["ultra"] == (9, 3) and QUALITY_PRESETS["low"] == (1, 2)
    s = make_settings("gtao", quality="high")
    assert (s.slice_count, s.step_count) == (3, 3)
    s = make_settings("gtao", quality="high", steps=5)
    assert (s.slice_count, s.step_count) == (3, 5)


@pytest.mark.parametrize("field, value, error", [
    ("quality", "max", ValueError), ("slices", 0, ValueError), ("steps", 2.5, TypeError),
    ("falloff", 1.5, ValueError), ("sample_power", 0.0, ValueError), ("intensity", -1.0, ValueError),
    ("thin_occluder_compensation", 1.2, ValueError), ("solid_behind", 1, TypeError), ("nearest_texel", 1, TypeError),
])
def test_bad_settings(field, value, error):
    with pytest.raises(error, match=field):
        GTAOSettings(**{field: value})


def test_tensor_settings_are_learnable():
    depth, K, _ = analytic.crease(16, 20)
    intensity = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    power = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    vis = gtao(depth, K, soft=True, intensity=intensity, sample_power=power, **FAST)
    vis.mean().backward()
    assert float(intensity.grad) < 0 and power.grad is not None and math.isfinite(float(power.grad))


def test_module_matches_function():
    depth, K, _ = analytic.crease(16, 20)
    module = ssao_torch.SSAO(method="gtao", radius=0.5, **FAST)
    assert torch.equal(module(depth, K), gtao(depth, K, **FAST))


# --------------------------------------------------------------------------- bent normals


@pytest.mark.parametrize("scene", [analytic.fronto_plane, analytic.tilted_plane])
def test_bent_normal_of_a_plane_is_its_normal(scene):
    depth, K = scene(16, 20)
    vis, bent = gtao_bent_normals(depth, K, radius=0.5, **FAST)
    normals = build_frame(depth, K.expand(1, 3, 3)).normals
    assert torch.allclose(vis, gtao(depth, K, **FAST))
    assert float((bent - normals).abs().max()) < 1e-4


def test_bent_normal_leans_away_from_the_wall():
    depth, K, row = analytic.crease(24, 32)
    _, bent = gtao_bent_normals(depth, K, radius=1.0, **FAST)
    # floor normal is -y (up); the wall is at +z: the bent normal tilts towards -z
    n = bent[0, :, row + 1, 16]
    assert float(n[2]) < -0.1 and float(n[1]) < -0.5


# --------------------------------------------------------------------------- slow reference


def slow_gtao(depth, K, radius, slices, steps, falloff, nearest=True):
    """Per-pixel loops (Algorithm 1 of the paper): visibility (H, W) and bent normals (3, H, W)."""
    frame = build_frame(depth, K.expand(1, 3, 3))
    vis = torch.ones(depth.shape[2:], dtype=torch.float64)
    bent = frame.normals[0].clone()
    for y, x, _, normal, data in slow_slices.walk(depth, K, radius, slices, steps, falloff, snap=nearest):
        occ, moment = 0.0, torch.zeros(3, dtype=torch.float64)
        for sl in data:
            n = sl["n"]
            # Horizon cosines (XeGTAO's form): a tap's cosine blended towards its edge's by
            # its weight; the candidate further from v; the horizon closest to v.
            best = {side: math.cos(n + side * math.pi / 2) for side in (1, -1)}
            for side, candidates in sl["taps"]:
                edge = math.cos(n + side * math.pi / 2)
                effective = [edge + weight * (math.cos(angle) - edge) for _, weight, angle in candidates]
                best[side] = max(best[side], min(effective))
            horizon = {side: side * math.acos(min(1.0, best[side])) for side in (1, -1)}

            def f(th, n=n):
                return slow_slices.kernel(th, n)

            def direction(th, n=n, d=sl["d"], view=sl["view"]):
                return (torch.sin(th)[None] * d[:, None] + torch.cos(th)[None] * view[:, None]) * f(th)[None]

            occ += sl["length"] * float(slow_slices.quad(f, horizon[1], n + math.pi / 2)
                                        + slow_slices.quad(f, n - math.pi / 2, horizon[-1]))
            moment = moment + sl["length"] * (slow_slices.quad(direction, horizon[-1], horizon[1])
                                              - slow_slices.quad(direction, n - math.pi / 2, n + math.pi / 2))
        vis[y, x] = 1.0 - occ / slices
        b = 2.0 / 3.0 * normal + moment / slices
        bent[:, y, x] = b / b.norm()
    return vis.clamp(0, 1), bent


@pytest.mark.parametrize("nearest", [False, True])
def test_slow_reference_agrees(nearest):
    depth, K, _ = analytic.crease(7, 9)
    radius, slices, steps, falloff = 2.0, 2, 3, 0.3
    vis_ref, bent_ref = slow_gtao(depth, K, radius, slices, steps, falloff, nearest=nearest)
    vis, bent = gtao_bent_normals(depth, K, radius=radius, slices=slices, steps=steps, falloff=falloff, denoise=0,
                                  nearest_texel=nearest)
    assert float(vis_ref.min()) < 0.9  # the case is not trivial
    assert float((vis[0, 0] - vis_ref).abs().max()) < 1e-5
    assert float((bent[0] - bent_ref).abs().max()) < 1e-5


@pytest.mark.parametrize("nearest", [False, True])
def test_slow_reference_agrees_across_a_depth_edge(nearest):
    depth, K = analytic.block_before_wall(10, 14)
    radius, slices, steps = 0.5, 2, 4
    vis_ref, _ = slow_gtao(depth, K[0], radius, slices, steps, 0.0, nearest=nearest)
    vis = gtao(depth, K, radius=radius, slices=slices, steps=steps, denoise=0, nearest_texel=nearest)
    other = gtao(depth, K, radius=radius, slices=slices, steps=steps, denoise=0, nearest_texel=not nearest)
    assert float((vis - other).abs().max()) > 0.01  # the edge makes the nearest texel count
    assert float((vis[0, 0] - vis_ref).abs().max()) < 1e-5



def test_solid_behind_needs_no_compensation():
    with pytest.raises(ValueError, match="thin_occluder_compensation must be 0 with solid_behind"):
        make_settings("gtao", solid_behind=True, thin_occluder_compensation=0.5)




def test_solid_behind_converges_to_the_infinite_thickness_height_field():
    from ssao_torch.truth.reference import height_field_ao

    depth, K = analytic.block_before_wall()
    # pixel by pixel against the reference; real surfaces at the depth edge (no bilinear skirt)
    fast = dict(slices=8, steps=12, denoise=0, nearest_texel=True)
    surface = ssao_torch.ssao(depth, K, method="gtao", radius=0.5, **fast)
    solid = ssao_torch.ssao(depth, K, method="gtao", radius=0.5, solid_behind=True, **fast)
    field = height_field_ao(depth, K, 0.5, rays=256, steps=32)
    wall = (slice(None), slice(None), slice(4, -4), slice(32 // 3 + 1, 32 // 3 + 4))  # beside the block
    assert float(solid.max()) <= 1.0 and bool((solid <= surface + 1e-9).all())  # only adds occluders
    assert float((surface - field)[wall].mean()) > 0.1  # the surface rule misses the solid
    assert float((solid - field)[wall].abs().mean()) < 0.04
