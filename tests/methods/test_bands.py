"""Bands of rows (memory bounding) change memory, never values, for the slice methods and
hbao's per-sample form.

``bands.over_bands`` splits the output rows into bands under the memory budget, and each
band reads the whole frame; under autograd a band whose graph would exceed the budget is
checkpointed. These tests run each method with a budget so small that every band is one row
and every chunk one step, and compare with one band for the whole image.
"""

import pytest
import torch

import analytic
import ssao_torch
from ssao_torch.api import gtao_bent_normals
from ssao_torch.frame import build_frame
from ssao_torch.methods import bands, bitmask, horizon
from ssao_torch.sampling import memory_budget

#: method -> settings that keep each test fast
FAST = {
    "gtao": dict(slices=3, steps=3),
    "bitmask": dict(slices=2, steps=3, sectors=8),
    "hbao": dict(directions=3, steps=3),
    "hbao per_sample": dict(directions=3, steps=3, form="per_sample"),
}
HUGE = 2**40


def scene(batch=2):
    """(B, 1, 14, 18) a slot with a background corner and a second, scaled item."""
    slot, _, K = analytic.slot(14, 18)
    slot = slot.clone()
    slot[..., :3, :4] = 0.0  # background
    depth = torch.cat([slot, 1.3 * slot])[:batch]
    return depth, K.expand(batch, 3, 3)


@pytest.mark.parametrize("method", list(FAST))
@pytest.mark.parametrize("soft", [False, True])
def test_bands_equal_one_band(method, soft):
    depth, K = scene()
    with memory_budget(HUGE):
        whole = ssao_torch.ssao(depth, K, method=method.split()[0], radius=0.8, soft=soft, **FAST[method])
    with memory_budget(1):
        banded = ssao_torch.ssao(depth, K, method=method.split()[0], radius=0.8, soft=soft, **FAST[method])
    assert float(whole.min()) < 0.9  # the slot is occluded: the comparison is not of constants
    torch.testing.assert_close(banded, whole, rtol=0, atol=1e-12)


def test_bent_normals_in_bands():
    depth, K = scene()
    with memory_budget(HUGE):
        vis, bent = gtao_bent_normals(depth, K, radius=0.8, slices=3, steps=3)
    with memory_budget(1):
        vis1, bent1 = gtao_bent_normals(depth, K, radius=0.8, slices=3, steps=3)
    torch.testing.assert_close(vis1, vis, rtol=0, atol=1e-12)
    torch.testing.assert_close(bent1, bent, rtol=0, atol=1e-12)


def test_normals_in_bands_equal_whole_image():
    depth, K = scene()
    with memory_budget(HUGE):
        whole = build_frame(depth, K).normals
    with memory_budget(1):
        banded = build_frame(depth, K).normals
    torch.testing.assert_close(banded, whole, rtol=0, atol=0)


@pytest.mark.parametrize("method", ["gtao", "bitmask"])
def test_checkpointed_bands_give_the_same_gradient(method, monkeypatch):
    depth, K = scene(batch=1)
    radius = torch.tensor(0.8, dtype=depth.dtype, requires_grad=True)

    def grads():
        d, k = depth.clone().requires_grad_(True), K.clone().requires_grad_(True)
        vis = ssao_torch.ssao(d, k, method=method, radius=radius, soft=True, **FAST[method])
        return torch.autograd.grad((vis * torch.linspace(0, 1, vis.numel()).view_as(vis)).sum(), (d, radius, k))

    with memory_budget(HUGE):
        want = grads()
    calls = []
    real = torch.utils.checkpoint.checkpoint
    monkeypatch.setattr(torch.utils.checkpoint, "checkpoint", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    with memory_budget(1):
        got = grads()
    # one checkpointed band per row (bitmask also checkpoints each slice's taps and sector
    # weights, inside them)
    assert sum(fn not in (bitmask._kept_ranges, bitmask._weighted_occlusion) for fn in calls) == depth.shape[2]
    assert float(want[0].abs().sum()) > 0 and float(want[2].abs().sum()) > 0
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-12)


def test_no_checkpoint_without_a_graph(monkeypatch):
    depth, K = scene(batch=1)
    monkeypatch.setattr(torch.utils.checkpoint, "checkpoint", lambda *a, **k: pytest.fail("checkpointed"))
    with memory_budget(1):
        ssao_torch.ssao(depth, K, method="gtao", radius=0.8, soft=True, **FAST["gtao"])


def test_a_graph_under_the_factor_is_kept_whole(monkeypatch):
    depth, K = scene(batch=1)
    settings = horizon.HorizonSettings(**FAST["gtao"])
    graph = bands.band_bytes(build_frame(depth, K), settings.sampling, graph=True) * depth.shape[2]
    monkeypatch.setattr(torch.utils.checkpoint, "checkpoint", lambda *a, **k: pytest.fail("checkpointed"))
    x = depth.clone().requires_grad_(True)
    with memory_budget(graph // bands.GRAPH_FACTOR + 1):
        vis = ssao_torch.ssao(x, K, method="gtao", radius=0.8, soft=True, **FAST["gtao"])
    vis.sum().backward()
    assert float(x.grad.abs().sum()) > 0


def test_band_bytes_grow_with_steps_and_slices():
    depth, K = scene(batch=1)
    frame = build_frame(depth, K)
    small = horizon.HorizonSettings(slices=2, steps=2)
    more_steps = horizon.HorizonSettings(slices=2, steps=4)
    more_slices = horizon.HorizonSettings(slices=4, steps=2)
    assert bands.band_bytes(frame, more_steps.sampling) > bands.band_bytes(frame, small.sampling)
    assert bands.band_bytes(frame, more_slices.sampling) == bands.band_bytes(frame, small.sampling)
    assert bands.band_bytes(frame, more_slices.sampling, graph=True) == 2 * bands.band_bytes(frame, small.sampling, graph=True)


@pytest.mark.parametrize("method, name, value", [("hbao", "falloff", 0.2), ("hbao", "strength", 0.9),
                                                 ("gtao", "intensity", 0.9), ("bitmask", "thickness", 0.8)])
def test_a_learnable_setting_alone_gets_checkpointed_bands(monkeypatch, method, name, value):
    """A graph recorded only for a setting's tensor (the depth needs no gradient) is as large
    as any other: it is checkpointed under a small budget, and the gradient reaches the
    setting through the checkpointed bands."""
    depth, K = scene(batch=1)
    calls = []
    real = torch.utils.checkpoint.checkpoint
    monkeypatch.setattr(torch.utils.checkpoint, "checkpoint", lambda *a, **k: calls.append(1) or real(*a, **k))
    fast = dict(FAST.get(method, {}))
    t = torch.tensor(value, dtype=depth.dtype, requires_grad=True)
    with memory_budget(2**13):  # far below the graph's size over GRAPH_FACTOR
        vis = ssao_torch.ssao(depth, K, method=method, radius=0.8, soft=True, **fast, **{name: t})
    vis.sum().backward()  # outside the block: the recomputation chunks its taps as the forward did
    assert calls, "no band was checkpointed"
    assert t.grad is not None and torch.isfinite(t.grad) and float(t.grad.abs()) > 0


@pytest.mark.parametrize("budget", [HUGE, 1])
def test_recorded_bands_release_the_heap_forward_and_backward(monkeypatch, budget):
    """Each recorded band of bitmask (the method that asks for it), kept whole or
    checkpointed, offers the heap's free memory back after its forward and when the backward
    pass reaches it; an unrecorded call never, and gtao (which does not ask) never."""
    depth, K = scene(batch=1)
    calls = []
    monkeypatch.setattr(bands, "release_free_heap", lambda threshold: calls.append(threshold) or False)
    with memory_budget(budget):
        x = depth.clone().requires_grad_(True)
        ssao_torch.ssao(x, K, method="gtao", radius=0.8, soft=True, **FAST["gtao"]).sum().backward()
        assert not calls
        with torch.no_grad():
            ssao_torch.ssao(depth, K, method="bitmask", radius=0.8, soft=True, **FAST["bitmask"])
        assert not calls
        x = depth.clone().requires_grad_(True)
        vis = ssao_torch.ssao(x, K, method="bitmask", radius=0.8, soft=True, **FAST["bitmask"])
        forward = len(calls)
        vis.sum().backward()
    assert forward >= (depth.shape[2] if budget == 1 else 1)  # one band per row under the tiny budget
    assert len(calls) == 2 * forward and set(calls) == {budget}
    assert float(x.grad.abs().sum()) > 0


@pytest.mark.parametrize("method", ["bitmask", "gtao"])
def test_grad_mode_without_an_input_that_requires_grad_records_nothing(monkeypatch, method):
    """Under ``enable_grad`` with nothing that requires grad, the bands run as under
    ``no_grad``: the same values, no checkpoint, no heap release, no graph."""
    depth, K = scene(batch=1)
    with torch.no_grad():
        want = ssao_torch.ssao(depth, K, method=method, radius=0.8, soft=True, **FAST[method])
    monkeypatch.setattr(torch.utils.checkpoint, "checkpoint", lambda *a, **k: pytest.fail("checkpointed"))
    monkeypatch.setattr(bands, "release_free_heap", lambda threshold: pytest.fail("released the heap"))
    with torch.enable_grad():
        got = ssao_torch.ssao(depth, K, method=method, radius=0.8, soft=True, **FAST[method])
    assert got.grad_fn is None and not got.requires_grad
    assert float(want.min()) < 0.9  # occluded: not a comparison of constants
    torch.testing.assert_close(got, want, rtol=0, atol=0)
