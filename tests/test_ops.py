"""Hard and soft operators: values, limits as the temperature goes to 0, straight-through."""

from __future__ import annotations

import pytest
import torch

from ssao_torch.ops import Ops, make_ops

X = torch.linspace(-2, 2, 41, dtype=torch.float64)


@pytest.mark.parametrize("name,args,hard", [
    ("step", (), lambda x: (x > 0).double()),
    ("window", (-0.5, 1.0), lambda x: ((x > -0.5) & (x < 1.0)).double()),
    ("relu", (), torch.relu),
    ("clamp", (-0.5, 1.0), lambda x: x.clamp(-0.5, 1.0)),
])
def test_soft_tends_to_hard(name, args, hard):
    x = X[(X.abs() > 1e-9) & ((X + 0.5).abs() > 1e-9) & ((X - 1).abs() > 1e-9)]  # off the kinks
    assert torch.equal(getattr(Ops(), name)(x, *args), hard(x))
    errors = [float((getattr(Ops(True, t), name)(x, *args) - hard(x)).abs().max()) for t in (0.3, 0.03, 0.003)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.01


def test_maximum_and_minimum():
    x = torch.tensor([[0.0, 1.0, 3.0], [2.0, -1.0, 0.5]], dtype=torch.float64)
    assert Ops().maximum(x, 1).tolist() == [3.0, 2.0]
    assert Ops().minimum(x, 1).tolist() == [0.0, -1.0]
    soft = Ops(True, 1e-3).maximum(x, 1)
    torch.testing.assert_close(soft, torch.tensor([3.0, 2.0], dtype=torch.float64), atol=1e-3, rtol=0)
    assert bool((Ops(True, 0.5).maximum(x, 1) >= x.amax(1)).all())  # logsumexp bounds the max above


def test_scale_multiplies_temperature():
    x = torch.tensor([0.1], dtype=torch.float64)
    torch.testing.assert_close(Ops(True, 0.1).step(x, scale=2.0), Ops(True, 0.2).step(x))


def test_straight_through():
    x = torch.tensor([-0.2, 0.3], dtype=torch.float64, requires_grad=True)
    ops = Ops(True, 0.1, straight_through=True)
    y = ops.step(x)
    assert y.tolist() == [0.0, 1.0]
    y.sum().backward()
    s = torch.sigmoid(x.detach() / 0.1)
    torch.testing.assert_close(x.grad, s * (1 - s) / 0.1)


def test_make_ops_default_temperature():
    assert make_ops(True, None, 0.25).temperature == 0.25
    assert make_ops(False, 0.5, 0.25) == Ops(False, 0.5)


@pytest.mark.parametrize("soft", [False, True])
def test_cummin_equals_pairwise_minima(soft):
    ops = Ops(soft=soft, temperature=0.3)
    x = torch.randn(2, 5, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    running = [x[:, 0]]
    for i in range(1, 5):
        running.append(ops.minimum(torch.stack((running[-1], x[:, i])), dim=0))
    torch.testing.assert_close(ops.cummin(x, dim=1), torch.stack(running, dim=1), rtol=1e-12, atol=1e-12)


def test_cummin_straight_through_is_hard_forward():
    ops = Ops(soft=True, temperature=0.3, straight_through=True)
    x = torch.randn(3, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(5), requires_grad=True)
    y = ops.cummin(x, dim=1)
    torch.testing.assert_close(y, torch.cummin(x, dim=1).values, rtol=0, atol=1e-12)
    (g,) = torch.autograd.grad(y.sum(), x)
    assert bool((g != 0).all())  # the soft gradient reaches every element


@pytest.mark.parametrize("ops", [Ops(), Ops(True, 0.3), Ops(True, 0.3, straight_through=True)],
                         ids=["hard", "soft", "straight-through"])
def test_steps_is_the_product_of_steps(ops):
    """Ops.steps: values and gradients of step(a - 0, sa) * step(b - c, 1) * step(0.25 - b), with
    broadcasting; in hard mode one mask (a float of 0 or 1)."""
    g = torch.Generator().manual_seed(2)
    a = (torch.rand(3, 1, 4, generator=g, dtype=torch.float64) - 0.5).requires_grad_(True)
    b = (torch.rand(2, 3, 5, 4, generator=g, dtype=torch.float64) - 0.5).requires_grad_(True)
    scale = torch.full((3, 1, 1), 2.0, dtype=torch.float64)
    c = torch.full((5, 1), 0.1, dtype=torch.float64)
    got = ops.steps((a, 0.0, scale), (b, c, 1.0), (0.25, b, 1.0))
    expected = ops.step(a, scale) * ops.step(b - c) * ops.step(0.25 - b)
    assert got.shape == (2, 3, 5, 4) and got.dtype == torch.float64
    torch.testing.assert_close(got, expected, atol=1e-15, rtol=0)
    if ops.soft:
        grads = torch.autograd.grad(got.sum(), (a, b))
        for g_got, g_exp in zip(grads, torch.autograd.grad(expected.sum(), (a, b))):
            torch.testing.assert_close(g_got, g_exp, atol=1e-15, rtol=0)
    else:
        assert set(got.unique().tolist()) <= {0.0, 1.0}


def test_steps_needs_a_tensor():
    with pytest.raises(TypeError, match="at least one tensor"):
        Ops().steps((1.0, 0.0, 1.0))
