"""horizon_cosines (gtao's horizon search with a recomputing backward) against gtao's autograd chain."""

from __future__ import annotations

import pytest
import torch

from method_checks import bumpy
from ssao_torch import ssao
from ssao_torch.methods import gtao
from ssao_torch.methods.gtao_sides import horizon_cosines
from ssao_torch.methods.recompute import recomputes
from ssao_torch.ops import Ops


def _grads(settings: dict, learn: dict, by_function: bool, monkeypatch, dtype=torch.float64, batch: int = 1):
    """gtao's visibility and the gradients of a weighted sum with respect to depth (a
    silhouette against background included), K, the radius (one per view) and the ``learn``
    settings."""
    monkeypatch.setattr(gtao, "recomputes", recomputes if by_function else (lambda *args: False))
    depth, K = bumpy(batch, 12, 14, seed=2)
    depth, K = depth.to(dtype), K.to(dtype)
    depth[..., :3, :5] = 0.0
    d, k = depth.clone().requires_grad_(), K.clone().requires_grad_()
    r = torch.tensor([0.6, 0.45][:batch], dtype=dtype, requires_grad=True)
    tensors = {name: torch.tensor(value, dtype=dtype, requires_grad=True) for name, value in learn.items()}
    vis = ssao(d, k, method="gtao", radius=r, soft=True, **tensors, **settings)
    vis.backward(torch.linspace(0.5, 1.5, vis.numel(), dtype=dtype).view_as(vis))
    return vis.detach(), [d.grad, k.grad, r.grad, *(t.grad for t in tensors.values())]


@pytest.mark.parametrize("settings, learn", [({}, {}), ({"nearest_texel": True}, {}), ({}, {"falloff": 0.4}),
                                             ({"nearest_texel": True}, {"falloff": 0.4}),
                                             ({"quality": "fast", "temperature": 0.05}, {}), ({"mip": True}, {})],
                         ids=["defaults", "nearest_texel", "falloff", "nearest_texel_falloff", "temperature", "mip"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("batch", [1, 2])
def test_values_bit_identical_and_gradients_match_the_graph(settings, learn, dtype, batch, monkeypatch):
    got_vis, got = _grads(settings, learn, True, monkeypatch, dtype, batch)
    want_vis, want = _grads(settings, learn, False, monkeypatch, dtype, batch)
    assert torch.equal(got_vis, want_vis)
    tol = 1e-10 if dtype == torch.float64 else 1e-4
    for g, w in zip(got, want):
        assert torch.isfinite(g).all() and float(w.abs().max()) > 0
        torch.testing.assert_close(g, w, rtol=tol, atol=tol * float(w.abs().max()))


@pytest.mark.parametrize("falloff", [0.0, 0.4], ids=["step", "fade"])
@pytest.mark.parametrize("c", [1, 2], ids=["bilinear", "nearest_texel"])
def test_gradcheck(falloff, c):
    g = torch.Generator().manual_seed(0)
    b, k, h, w = 1, 2, 1, 2
    parts = tuple(torch.randn(c, b, 2 * k, h, w, generator=g, dtype=torch.float64) * 0.4 for _ in range(3))
    weight = torch.rand(c, b, 2 * k, h, w, generator=g, dtype=torch.float64)
    view = torch.nn.functional.normalize(torch.randn(b, 3, h, w, generator=g, dtype=torch.float64), dim=1)
    sin_n = torch.rand(b, 1, h, w, generator=g, dtype=torch.float64) - 0.5
    radius = torch.tensor(0.6, dtype=torch.float64).view(1, 1, 1, 1)
    ops = Ops(soft=True, temperature=0.1)
    inputs = tuple(x.clone().requires_grad_() for x in (*parts, weight, view, -sin_n, sin_n, -sin_n, sin_n, radius))
    fall = torch.tensor(falloff, dtype=torch.float64, requires_grad=True) if falloff else 0.0
    assert recomputes(ops, *inputs)

    def fn(dx, dy, dz, wt, v, h_pos, h_neg, e_pos, e_neg, r, *f):
        return horizon_cosines((dx, dy, dz), wt, v, (h_pos, h_neg), (e_pos, e_neg), r, f[0] if f else fall, ops)

    extra = (fall,) if falloff else ()
    assert torch.autograd.gradcheck(fn, inputs + extra, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_function_only_where_it_applies():
    x = torch.ones(2, requires_grad=True)
    assert recomputes(Ops(soft=True, temperature=0.02), x)
    assert not recomputes(Ops(soft=True, temperature=0.02), x.detach())
    assert not recomputes(Ops(soft=False), x)
    assert not recomputes(Ops(soft=True, temperature=0.02, straight_through=True), x)
    assert not recomputes(Ops(soft=True, temperature=torch.tensor(0.02, requires_grad=True)), x)
    assert not recomputes(Ops(soft=True, temperature=torch.tensor([0.02, 0.03])), x)  # one temperature only
    assert recomputes(Ops(soft=True, temperature=torch.tensor(0.02)), x)


def test_a_second_derivative_is_refused_plainly():
    # the backward is written by hand for first derivatives: create_graph must say so, not fail in place
    g = torch.Generator().manual_seed(0)
    parts = tuple((torch.randn(1, 1, 4, 1, 2, generator=g, dtype=torch.float64) * 0.4).requires_grad_()
                  for _ in range(3))
    weight = torch.rand(1, 1, 4, 1, 2, generator=g, dtype=torch.float64)
    view = torch.nn.functional.normalize(torch.randn(1, 3, 1, 2, generator=g, dtype=torch.float64), dim=1)
    edge = torch.full((1, 1, 1, 2), -0.2, dtype=torch.float64)
    radius = torch.tensor(0.6, dtype=torch.float64).view(1, 1, 1, 1)
    h_pos, h_neg = horizon_cosines(parts, weight, view, (edge, edge), (edge, edge), radius, 0.0,
                                   Ops(soft=True, temperature=0.1))
    with pytest.raises(RuntimeError, match="gtao's horizon search: .*first derivatives only"):
        torch.autograd.grad((h_pos + h_neg).sum(), parts[0], create_graph=True)
    (grad,) = torch.autograd.grad((h_pos + h_neg).sum(), parts[0])  # the first derivative as before
    assert float(grad.abs().max()) > 0
