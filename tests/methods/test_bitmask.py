"""Method "bitmask" (Therrien et al. 2023): thickness, gradients, settings, a slow reference.

The contract it shares with gtao (planes, crease, slot, invariances, soft mode, background)
is in test_horizon_contract.py.
"""

import math

import pytest
import torch

import analytic
import slow_slices
import ssao_torch
from ssao_torch.methods.bitmask import BitmaskSettings

FAST = dict(slices=4, steps=4, sectors=16)


def bitmask(depth, K, radius=0.5, **settings):
    return ssao_torch.ssao(depth, K, method="bitmask", radius=radius, **settings)


# --------------------------------------------------------------------------- analytic cases


def test_thicker_occluders_hide_more():
    depth, K, _ = analytic.crease(16, 20)
    thin = bitmask(depth, K, radius=1.5, thickness=0.05, **FAST)
    thick = bitmask(depth, K, radius=1.5, thickness=2.0, **FAST)
    assert bool((thick <= thin + 1e-9).all()) and float((thin - thick).mean()) > 0.01


def test_infinite_thickness_is_close_to_gtao():
    depth, K, _ = analytic.crease(16, 20)
    deep = bitmask(depth, K, radius=1.5, thickness=100.0, slices=4, steps=4, sectors=64)
    gtao = ssao_torch.ssao(depth, K, method="gtao", radius=1.5, slices=4, steps=4)
    assert float((deep - gtao).abs().mean()) < 0.02


# --------------------------------------------------------------------------- soft mode


def test_gradcheck_depth_radius_thickness():
    depth, K, _ = analytic.crease(5, 6)
    # A generic bump: on exact planes the normals' one-sided differences tie, a kink.
    bump = 0.02 * torch.rand(depth.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    depth = (depth + bump).requires_grad_(True)
    radius = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    thickness = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)

    def f(d, r, t):
        return bitmask(d, K, radius=r, soft=True, slices=2, steps=2, sectors=4, thickness=t, temperature=0.1)

    assert torch.autograd.gradcheck(f, (depth, radius, thickness), eps=1e-6, atol=1e-5)


def _saved_bytes(depth, K, **settings) -> int:
    """Bytes of the distinct storages that autograd keeps for the backward pass of a soft call."""
    storages = {}

    def pack(t):
        storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    x = depth.clone().requires_grad_(True)
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        bitmask(x, K, radius=1.5, soft=True, **settings)
    return sum(storages.values())


def test_soft_graph_keeps_one_sector_mask_per_slice():
    """Per slice the graph keeps the taps' ``(lo, hi, weight)`` and one ``K``-wide mask
    (the union's result): ``K`` more sectors add ``K`` floats per pixel per slice, not the
    several ``K + 1``-wide terms of the sectors' weights (recomputed in the backward pass)."""
    depth, K, _ = analytic.crease(16, 20)
    settings = dict(slices=2, steps=3, denoise=0)
    grown = _saved_bytes(depth, K, sectors=32, **settings) - _saved_bytes(depth, K, sectors=16, **settings)
    per_pixel = grown / (depth.numel() * depth.element_size() * settings["slices"])  # floats per pixel per slice
    assert 12 <= per_pixel < 24  # the mask, give or take a few small tensors; the weights' terms would add about 100


@pytest.mark.parametrize("field, value, error", [
    ("thickness", 0.0, ValueError), ("sectors", 1, ValueError), ("sectors", 3.0, TypeError),
    ("falloff", -0.1, ValueError),
])
def test_bad_settings(field, value, error):
    with pytest.raises(error, match=field):
        BitmaskSettings(**{field: value})


# --------------------------------------------------------------------------- slow reference


def _in_ball(front, back, p, radius):
    """The part of the segment front -> back inside the ball of the radius around p, or None:
    its nearest point to p by ternary search, then both ends by bisection (in Python floats,
    exact float64 arithmetic without a tensor op per step)."""
    f, b, c = ([float(v) for v in x] for x in (front, back, p))

    def dist(t):
        return math.dist([fi + t * (bi - fi) for fi, bi in zip(f, b)], c)

    lo, hi = 0.0, 1.0
    for _ in range(100):  # the distance is convex along the segment
        a, b_ = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        lo, hi = (lo, b_) if dist(a) <= dist(b_) else (a, hi)
    t_near = 0.5 * (lo + hi)
    if dist(t_near) >= radius:
        return None

    def crossing(inside, outside):
        for _ in range(60):
            mid = 0.5 * (inside + outside)
            inside, outside = (mid, outside) if dist(mid) <= radius else (inside, mid)
        return inside

    t0 = 0.0 if dist(0.0) <= radius else crossing(t_near, 0.0)
    t1 = 1.0 if dist(1.0) <= radius else crossing(t_near, 1.0)
    return front + t0 * (back - front), front + t1 * (back - front)


def slow_bitmask(depth, K, radius, slices, steps, thickness, sectors, nearest=True):
    """Per-pixel loops with integer bitmasks (the paper's 32-bit words), hard falloff: each
    tap's occluder runs ``thickness * radius`` further in z along its eye ray and occludes
    with the part of it inside the ball of the radius."""
    vis = torch.ones(depth.shape[2:], dtype=torch.float64)
    for y, x, p, _, data in slow_slices.walk(depth, K, radius, slices, steps, falloff=0, cut=False, snap=nearest):
        occ = 0.0
        for sl in data:
            n, start = sl["n"], sl["n"] - math.pi / 2
            mask = 0
            for side, candidates in sl["taps"]:
                words = []
                for delta, weight, _ in candidates:
                    word = 0
                    front = p + delta
                    clipped = _in_ball(front, front * (1.0 + thickness * radius / float(front[2])), p, radius)
                    if weight > 0 and clipped is not None:
                        a, b = ((slow_slices.side_angle(q - p, sl["axis"], sl["view"], side) - start) / math.pi
                                for q in clipped)
                        lo, hi = (a, b) if side > 0 else (b, a)
                        for k in range(sectors):
                            if lo < (k + 0.5) / sectors < hi:
                                word |= 1 << k
                    words.append(word)
                hidden = words[0]
                for word in words[1:]:
                    hidden &= word  # hidden when every candidate hides it
                mask |= hidden
            for k in range(sectors):
                if mask >> k & 1:
                    occ += sl["length"] * float(slow_slices.quad(
                        lambda th, n=n: slow_slices.kernel(th, n),
                        start + math.pi * k / sectors, start + math.pi * (k + 1) / sectors))
        vis[y, x] = 1.0 - occ / slices
    return vis.clamp(0, 1)


def test_slow_reference_agrees():
    depth, K, _ = analytic.crease(7, 9)
    settings = dict(slices=2, steps=3, thickness=0.5, sectors=8)
    ref = slow_bitmask(depth, K, 2.0, **settings)
    vis = bitmask(depth, K, radius=2.0, falloff=0.0, denoise=0, **settings)
    assert float(ref.min()) < 0.9  # the case is not trivial
    assert float((vis[0, 0] - ref).abs().max()) < 1e-5


@pytest.mark.parametrize("nearest", [False, True])
def test_slow_reference_agrees_across_a_depth_edge(nearest):
    depth, K = analytic.block_before_wall(10, 14)
    settings = dict(slices=2, steps=3, thickness=0.5, sectors=8)
    ref = slow_bitmask(depth, K[0], 0.5, **settings, nearest=nearest)
    vis = bitmask(depth, K, radius=0.5, falloff=0.0, denoise=0, nearest_texel=nearest, **settings)
    other = bitmask(depth, K, radius=0.5, falloff=0.0, denoise=0, nearest_texel=not nearest, **settings)
    assert float((vis - other).abs().max()) > 0.01  # the edge makes the nearest texel count
    assert float((vis[0, 0] - ref).abs().max()) < 1e-5


# --------------------------------------------------------------------------- the hard mode's bitmask


def _frame_of(scene_name, h=48, w=64):
    from ssao_torch.frame import build_frame
    from ssao_torch.truth.scenes import load_scene, scene_views

    scene = load_scene(scene_name)
    depth, K, _ = scene_views(scene, h, w)
    depth, K = depth.double(), K.double().view(1, 3, 3)
    return build_frame(depth, K), torch.tensor([scene.radius], dtype=torch.float64)


@pytest.mark.parametrize("scene_name, nearest, sectors", [("contact", True, 32), ("thin", True, 32),
                                                         ("contact", False, 24), ("thin", False, 62)])
def test_bitmask_words_equal_the_float_coverage(scene_name, nearest, sectors):
    from ssao_torch.methods.bitmask import bitmask_visibility
    from ssao_torch.ops import Ops

    frame, radius = _frame_of(scene_name)
    settings = BitmaskSettings(slices=3, steps=5, nearest_texel=nearest, sectors=sectors)
    words = bitmask_visibility(frame, radius, settings, Ops(), bits=True)
    floats = bitmask_visibility(frame, radius, settings, Ops(), bits=False)
    assert float((1.0 - floats).mean()) > 0.05  # the scene is occluded
    assert torch.equal(words, floats)
    # The default uses the words in hard mode with falloff 0.
    assert torch.equal(bitmask_visibility(frame, radius, settings, Ops()), words)


def test_bitmask_words_need_hard_mode_and_binary_weights():
    from ssao_torch.methods.bitmask import bitmask_visibility
    from ssao_torch.ops import Ops

    frame, radius = _frame_of("contact", 8, 8)
    for settings, ops in [(BitmaskSettings(), Ops(soft=True)), (BitmaskSettings(falloff=0.2), Ops()),
                          (BitmaskSettings(sectors=63), Ops())]:
        with pytest.raises(ValueError, match="bits=True needs hard mode"):
            bitmask_visibility(frame, radius, settings, ops, bits=True)
    # 63 sectors do not fit a word: the float coverage is used.
    settings = BitmaskSettings(sectors=63, slices=2, steps=3)
    want = bitmask_visibility(frame, radius, settings, Ops(), bits=False)
    assert torch.equal(bitmask_visibility(frame, radius, settings, Ops()), want)


@pytest.mark.parametrize("k_count", [8, 32])
def test_sector_edges_and_weighted_occlusion_equal_their_written_out_forms(k_count):
    """The sectors' edge arcs from two trigonometric terms per pixel equal ``sign(h) A(h, n)``
    at every edge (float64), and the weighted occlusion equals ``|pn| sum_k w_k (1 - u_k)``."""
    from ssao_torch.methods.bitmask import _sector_edges, _weighted_occlusion
    from ssao_torch.methods.slice_integrals import arc_integral

    g = torch.Generator().manual_seed(3)
    n = (torch.rand(2, 1, 5, 7, generator=g, dtype=torch.float64) - 0.5) * 3.1  # (-1.55, 1.55) radians
    k = torch.arange(k_count + 1, dtype=torch.float64).view(1, -1, 1, 1)
    h = n - 0.5 * math.pi + k * (math.pi / k_count)
    written = torch.sign(h) * arc_integral(h, n)
    torch.testing.assert_close(_sector_edges(n, k_count)[0], written, rtol=0, atol=1e-14)
    leaf = n.clone().requires_grad_(True)
    hk = leaf - 0.5 * math.pi + k * (math.pi / k_count)
    (slope,) = torch.autograd.grad((torch.sign(hk) * arc_integral(hk, leaf)).sum(), leaf)  # d sum_k E_k / dn
    torch.testing.assert_close(_sector_edges(n, k_count, slope=True)[1].sum(dim=1, keepdim=True), slope, rtol=0,
                               atol=1e-13)
    unoccluded = torch.rand(2, k_count, 5, 7, generator=g, dtype=torch.float64)
    length = torch.rand(2, 1, 5, 7, generator=g, dtype=torch.float64)
    weights = written[:, 1:] - written[:, :-1]
    want = length * (weights * (1.0 - unoccluded)).sum(dim=1, keepdim=True)
    torch.testing.assert_close(_weighted_occlusion(n, length, unoccluded, k_count), want, rtol=0, atol=1e-14)
    # a bare hemisphere at n = 0 weighs 1 in all (both halves of the open hemisphere)
    torch.testing.assert_close(_weighted_occlusion(torch.zeros(1, 1, 1, 1, dtype=torch.float64),
                                                   torch.ones(1, 1, 1, 1, dtype=torch.float64),
                                                   torch.zeros(1, k_count, 1, 1, dtype=torch.float64), k_count),
                               torch.ones(1, 1, 1, 1, dtype=torch.float64), rtol=0, atol=1e-14)


def test_the_weighted_occlusion_backward_passes_gradcheck():
    """The written-out backward of the sectors' weighting, in the angle, the length and the mask."""
    from ssao_torch.methods.bitmask import _weighted_occlusion

    g = torch.Generator().manual_seed(4)
    n = ((torch.rand(1, 1, 3, 4, generator=g, dtype=torch.float64) - 0.5) * 3.0).requires_grad_(True)
    length = torch.rand(1, 1, 3, 4, generator=g, dtype=torch.float64).requires_grad_(True)
    unoccluded = torch.rand(1, 8, 3, 4, generator=g, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda *x: _weighted_occlusion(*x, 8), (n, length, unoccluded))
    expanded = torch.rand(1, 1, 1, 4, generator=g, dtype=torch.float64).requires_grad_(True)  # broadcast over rows
    assert torch.autograd.gradcheck(lambda a, b: _weighted_occlusion(n.detach(), a.expand(1, 1, 3, 4), b, 8),
                                    (expanded, unoccluded))
