"""horizon_sides (hbao's per-side chain with a recomputing backward) against its autograd form."""

from __future__ import annotations

import math

import pytest
import torch

from method_checks import bumpy
from ssao_torch import ssao
from ssao_torch.methods import hbao
from ssao_torch.methods.hbao_sides import horizon_sides, horizon_sides_graph
from ssao_torch.ops import Ops

NAMES = ("dx", "dy", "dz", "weight", "direction", "view", "normal_angle", "horizon_pos", "horizon_neg", "radius",
         "falloff")


def _case(dtype=torch.float64, c=2, b=2, k=3, h=2, w=3, seed=0, tensor_falloff=True):
    """Random offsets (some beyond the radius: attenuation 0), weights with exact 0s and 1s
    (background and off-screen candidates), unit d and v, normal angles in (-pi/2, pi/2) and
    the horizons a bias below the tangents."""
    g = torch.Generator().manual_seed(seed)
    parts = tuple(torch.randn(c, b, 2 * k, h, w, generator=g, dtype=dtype) * 0.5 for _ in range(3))
    weight = torch.rand(c, b, 2 * k, h, w, generator=g, dtype=dtype)
    weight[0, 0, 0] = 1.0
    weight[-1, -1, -1] = 0.0
    unit = [torch.nn.functional.normalize(torch.randn(b, 3, h, w, generator=g, dtype=dtype), dim=1) for _ in range(2)]
    n = (torch.rand(b, 1, h, w, generator=g, dtype=dtype) - 0.5) * 3.0
    horizons = tuple(sign * n + 0.5 * math.pi - 0.1 for sign in (1.0, -1.0))
    radius = torch.rand(b, 1, 1, 1, generator=g, dtype=dtype) + 0.7
    falloff = torch.tensor([0.3, 0.6], dtype=dtype)[:b].view(-1, 1, 1, 1) if tensor_falloff else 0.3
    return (*parts, weight, *unit, n, *horizons, radius, falloff)


def _call(fn, inputs, cosine, ops):
    dx, dy, dz, weight, d, v, n, h_pos, h_neg, r, f = inputs
    (o_pos, o_neg), (g_pos, g_neg) = fn((dx, dy, dz), weight, d, v, n, (h_pos, h_neg), r, f, cosine, ops)
    return o_pos, o_neg, g_pos, g_neg


def _grads(fn, inputs, cosine, ops):
    leaves = [x.clone().requires_grad_() if isinstance(x, torch.Tensor) else x for x in inputs]
    outs = _call(fn, leaves, cosine, ops)
    g = torch.Generator().manual_seed(1)
    torch.autograd.backward(outs, [torch.rand(o.shape, generator=g, dtype=o.dtype) for o in outs])
    return [o.detach() for o in outs], [x.grad if isinstance(x, torch.Tensor) else None for x in leaves]


@pytest.mark.parametrize("cosine", [True, False], ids=["cosine", "uniform"])
@pytest.mark.parametrize("tensor_falloff", [True, False], ids=["falloff_tensor", "falloff_float"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_values_bit_identical_and_gradients_match_autograd(cosine, tensor_falloff, dtype):
    inputs = _case(dtype, tensor_falloff=tensor_falloff)
    ops = Ops(soft=True, temperature=0.05)
    want, want_grads = _grads(horizon_sides_graph, inputs, cosine, ops)
    got, got_grads = _grads(horizon_sides, inputs, cosine, ops)
    for g, w in zip(got, want):
        assert torch.equal(g, w)
    tol = 1e-10 if dtype == torch.float64 else 1e-4
    for name, g, w in zip(NAMES, got_grads, want_grads):
        if w is None:
            assert g is None and name == "falloff" and not tensor_falloff
            continue
        # radius and falloff: float32 sums over every tap whose terms cancel (the terms' rounding)
        t = 1e-2 if dtype == torch.float32 and name in ("radius", "falloff") else tol
        assert float(w.abs().max()) > 0, name
        torch.testing.assert_close(g, w, rtol=t, atol=t * float(w.abs().max()), msg=name)


@pytest.mark.parametrize("cosine", [True, False], ids=["cosine", "uniform"])
def test_gradcheck(cosine):
    inputs = tuple(x.requires_grad_() for x in _case(b=1, k=2, h=1, w=2))
    ops = Ops(soft=True, temperature=0.1)
    assert torch.autograd.gradcheck(lambda *x: _call(horizon_sides, x, cosine, ops), inputs, eps=1e-6, atol=1e-7,
                                    rtol=1e-5)


def test_recorded_soft_mode_goes_through_the_function_and_others_through_the_graph():
    inputs = [x.requires_grad_() for x in _case()]
    assert "HorizonSides" in type(_call(horizon_sides, inputs, True, Ops(soft=True, temperature=0.05))[0].grad_fn).__name__
    tau = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
    for ops in (Ops(soft=False), Ops(soft=True, temperature=0.05, straight_through=True),
                Ops(soft=True, temperature=tau)):
        out = _call(horizon_sides, inputs, True, ops)[0]
        assert "HorizonSides" not in type(out.grad_fn).__name__


@pytest.mark.parametrize("settings", [{}, {"weighting": "uniform"}, {"mip": True}, {"temperature": 0.05}],
                         ids=["defaults", "uniform", "mip", "temperature"])
@pytest.mark.parametrize("batch", [1, 2])
def test_method_gradients_match_the_graph_form(settings, batch, monkeypatch):
    """Depth (a silhouette against background included), intrinsics, radius (one per view)
    and the learnable settings, float64: the Function's gradients against the autograd chain's."""
    depth, K = bumpy(batch, 12, 14, seed=2)
    depth[..., :3, :5] = 0.0  # background beside a silhouette
    tensors = {"falloff": torch.tensor(0.4, dtype=torch.float64), "bias": torch.tensor(0.05, dtype=torch.float64),
               "strength": torch.tensor(1.2, dtype=torch.float64)}

    def grads():
        d, k = depth.clone().requires_grad_(), K.clone().requires_grad_()
        r = torch.tensor([0.6, 0.45][:batch], dtype=torch.float64, requires_grad=True)
        learn = {name: t.clone().requires_grad_() for name, t in tensors.items()}
        vis = ssao(d, k, method="hbao", radius=r, soft=True, **learn, **settings)
        vis.backward(torch.linspace(0.5, 1.5, vis.numel(), dtype=vis.dtype).view_as(vis))
        return vis.detach(), [d.grad, k.grad, r.grad, *(t.grad for t in learn.values())]

    got_vis, got = grads()
    monkeypatch.setattr(hbao, "horizon_sides", horizon_sides_graph)
    want_vis, want = grads()
    assert torch.equal(got_vis, want_vis)
    for g, w in zip(got, want):
        assert torch.isfinite(g).all() and float(w.abs().max()) > 0
        torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-9 * float(w.abs().max()))


def test_a_second_derivative_is_refused_plainly():
    # the backward is written by hand for first derivatives: create_graph must say so
    inputs = [x.clone().requires_grad_() if isinstance(x, torch.Tensor) else x for x in _case()]
    ops = Ops(soft=True, temperature=0.05)
    with pytest.raises(RuntimeError, match="hbao's horizon search: .*first derivatives only"):
        torch.autograd.grad(sum(o.sum() for o in _call(horizon_sides, inputs, True, ops)), inputs[0], create_graph=True)
    (grad,) = torch.autograd.grad(sum(o.sum() for o in _call(horizon_sides, inputs, True, ops)), inputs[0])
    assert float(grad.abs().max()) > 0
