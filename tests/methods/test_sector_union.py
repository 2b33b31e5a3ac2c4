"""sector_union (the recomputing backward of bitmask's float mask) against its autograd form:
the tensor code (the native kernels off, as in every test here but the native kernel's own,
at the end), and the native kernel (``sector_union_kernel.c``) within float rounding."""

from __future__ import annotations

import math

import pytest
import torch

from method_checks import recorded_outputs
from ssao_torch import native
from ssao_torch.methods import sector_union as sector_union_module, sector_union_native
from ssao_torch.methods.sector_union import runs_in_blocks, sector_union, sector_union_graph
from ssao_torch.ops import Ops

SCALE = 1.0 / math.pi


@pytest.fixture(autouse=True)
def _tensor_code(request):
    """The tensor code, but in the tests of the native kernel (named ``test_native_*``)."""
    with native.using(request.node.name.startswith("test_native_")):
        yield


def _case(dtype=torch.float64, c=2, b=2, t=3, k=8, h=2, w=3, seed=0):
    """Random ranges in sector units (some reaching past the hemisphere), weights with
    exact 0s and 1s, and an incoming mask."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.rand(c, b, t, h, w, generator=g, dtype=dtype) * 1.2 - 0.2
    hi = lo + torch.rand(c, b, t, h, w, generator=g, dtype=dtype) * 0.8
    weight = torch.rand(c, b, t, h, w, generator=g, dtype=dtype)
    weight[0, 0, 0] = 1.0
    weight[-1, -1, -1] = 0.0
    unoccluded = torch.rand(b, k, h, w, generator=g, dtype=dtype)
    centres = ((torch.arange(k, dtype=dtype) + 0.5) / k).view(1, 1, k, 1, 1)
    return unoccluded, lo, hi, weight, centres


def _grads(fn, inputs, ops, centres):
    leaves = [x.clone().requires_grad_() for x in inputs]
    out = fn(*leaves, centres, ops, SCALE)
    g = torch.Generator().manual_seed(1)
    out.backward(torch.rand(out.shape, generator=g, dtype=out.dtype))
    return out.detach(), [x.grad for x in leaves]


@pytest.mark.parametrize("ops", [Ops(soft=True, temperature=0.05), Ops(soft=True, temperature=0.05, straight_through=True),
                                 Ops(soft=False)], ids=["soft", "straight_through", "hard"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_values_bit_identical_and_gradients_match_autograd(ops, dtype):
    unoccluded, lo, hi, weight, centres = _case(dtype)
    inputs = (unoccluded, lo, hi, weight)
    want, want_grads = _grads(sector_union_graph, inputs, ops, centres)
    got, got_grads = _grads(sector_union, inputs, ops, centres)
    assert torch.equal(got, want)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for name, g, w in zip(("unoccluded", "lo", "hi", "weight"), got_grads, want_grads):
        if not ops.soft and name in ("lo", "hi"):  # a hard window has no gradient
            assert g is None and w is None, name
            continue
        assert float(w.abs().max()) > 0, name
        torch.testing.assert_close(g, w, rtol=tol, atol=tol, msg=name)


def test_saturated_windows_give_exact_gradients():
    """A window of 1 with weight 1 makes a factor ``1 - cover`` exactly 0: the other taps'
    gradients vanish and this tap's is the product of the others, with no NaN."""
    unoccluded, lo, hi, weight, centres = _case(t=4)
    lo[:, :, 1], hi[:, :, 1], weight[:, :, 1] = -10.0, 10.0, 1.0  # tap 1 covers every sector
    ops = Ops(soft=True, temperature=1e-3)  # sigmoid((x - lo) / tau) rounds to 1
    inputs = (unoccluded, lo, hi, weight)
    want, want_grads = _grads(sector_union_graph, inputs, ops, centres)
    got, got_grads = _grads(sector_union, inputs, ops, centres)
    assert torch.equal(got, want) and float(got.abs().max()) == 0.0
    for g, w in zip(got_grads, want_grads):
        assert torch.isfinite(g).all()
        torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)
    assert float(got_grads[3][:, :, 1].abs().max()) > 0  # the covering tap's weight still matters


def test_gradcheck_with_temperature():
    unoccluded, lo, hi, weight, centres = _case(c=2, b=1, t=2, k=4, h=1, w=2)
    tau = torch.tensor(0.1, dtype=torch.float64, requires_grad=True)

    def fn(u, a, z, wt, temperature):
        return sector_union(u, a, z, wt, centres, Ops(soft=True, temperature=temperature), SCALE)

    inputs = tuple(x.clone().requires_grad_() for x in (unoccluded, lo, hi, weight)) + (tau,)
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-8, rtol=1e-6)


def test_single_candidate_and_broadcast_weight():
    unoccluded, lo, hi, _, centres = _case(c=1)
    weight = torch.full((1, 1, 1, 1, 1), 0.7, dtype=torch.float64)  # broadcast over taps and pixels
    _assert_like_graph((unoccluded, lo, hi, weight), Ops(soft=True, temperature=0.05), centres)


def _assert_like_graph(inputs, ops, centres):
    """sector_union's values bit-identical to the autograd form's, its gradients equal (float64)."""
    want, want_grads = _grads(sector_union_graph, inputs, ops, centres)
    got, got_grads = _grads(sector_union, inputs, ops, centres)
    assert torch.equal(got, want)
    for g, w in zip(got_grads, want_grads):
        assert g.shape == w.shape and float(w.abs().max()) > 0
        torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("c", [1, 2, 3])
def test_gradcheck_soft(c):
    """The soft backward (:func:`_soft_backward`: float temperature, no straight-through)
    against finite differences, for one, two and three candidates."""
    unoccluded, lo, hi, weight, centres = _case(c=c, b=1, t=3, k=4, h=1, w=2)
    ops = Ops(soft=True, temperature=0.1)

    def fn(u, a, z, wt):
        return sector_union(u, a, z, wt, centres, ops, SCALE)

    inputs = tuple(x.clone().requires_grad_() for x in (unoccluded, lo, hi, weight))
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("wanted", [(1,), (2, 3), (0,), (3,)])
def test_soft_gradients_of_some_inputs(wanted):
    """Only the inputs that require grad get one, equal to autograd's (an incoming mask of
    ones that needs none, as bitmask's first chunk passes)."""
    unoccluded, lo, hi, weight, centres = _case(dtype=torch.float32)
    ops = Ops(soft=True, temperature=0.05)
    results = []
    for fn in (sector_union_graph, sector_union):
        leaves = [x.clone().requires_grad_(i in wanted) for i, x in enumerate((unoccluded, lo, hi, weight))]
        out = fn(*leaves, centres, ops, SCALE)
        g = torch.rand(out.shape, generator=torch.Generator().manual_seed(1))
        results.append((out.detach(), torch.autograd.grad(out, [leaves[i] for i in wanted], g)))
    (want, want_grads), (got, got_grads) = results
    assert torch.equal(got, want)
    for g, w in zip(got_grads, want_grads):
        assert float(w.abs().max()) > 0
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("block", [1, 96 * 4, 2**18], ids=["pixel", "partial", "one"])
@pytest.mark.parametrize("weight_shape", ["full", "broadcast"])
def test_blocks_of_pixels_change_nothing(monkeypatch, block, weight_shape):
    """The soft forward and backward run over blocks of pixels: one pixel per block, blocks
    that leave a partial last one, and one block give the autograd form's values (bit-identical)
    and gradients, with a weight broadcast over taps and pixels too."""
    monkeypatch.setattr(sector_union_module, "BLOCK_ELEMENTS", block)
    unoccluded, lo, hi, weight, centres = _case(dtype=torch.float64, h=3, w=5)
    if weight_shape == "broadcast":
        weight = torch.full((2, 1, 1, 1, 1), 0.6, dtype=torch.float64)
    # 96 sector-sized elements per pixel here: blocks of 1 pixel, of 4 with a last of 3, or all 15
    sizes = [s.stop - s.start for s in sector_union_module._blocks(lo, unoccluded.shape[1])[1]]
    assert sizes == {1: [1] * 15, 96 * 4: [4, 4, 4, 3], 2**18: [15]}[block]
    _assert_like_graph((unoccluded, lo, hi, weight), Ops(soft=True, temperature=0.05), centres)


def test_gradcheck_soft_in_blocks_of_one_pixel(monkeypatch):
    """Finite differences through the blocked path with a block per pixel (each block's
    temporaries reused by the next)."""
    monkeypatch.setattr(sector_union_module, "BLOCK_ELEMENTS", 1)
    unoccluded, lo, hi, weight, centres = _case(c=2, b=1, t=3, k=4, h=2, w=2)
    ops = Ops(soft=True, temperature=0.1)

    def fn(u, a, z, wt):
        return sector_union(u, a, z, wt, centres, ops, SCALE)

    inputs = tuple(x.clone().requires_grad_() for x in (unoccluded, lo, hi, weight))
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-8, rtol=1e-6)


def test_runs_in_blocks_only_for_the_plain_soft_window():
    tau = torch.tensor(0.05, requires_grad=True)
    assert runs_in_blocks(Ops(soft=True, temperature=0.05))
    assert not runs_in_blocks(Ops(soft=True, temperature=0.05, straight_through=True))
    assert not runs_in_blocks(Ops(soft=True, temperature=tau))
    assert not runs_in_blocks(Ops(soft=False))


def _native_calls(monkeypatch) -> tuple[list, list]:
    """What each forward and each backward call of the native kernel returned (the real one runs)."""
    return (recorded_outputs(monkeypatch, sector_union_native, "native_union"),
            recorded_outputs(monkeypatch, sector_union_native, "native_union_backward"))


@pytest.mark.parametrize("case", ["two", "one", "broadcast", "blocks", "saturated"])
def test_native_kernel_equals_the_autograd_form(case, monkeypatch):
    """float32: one and two candidates, a weight broadcast over taps and pixels, pixels in
    several of the kernel's blocks (64 pixels each) and two views, a tap whose window
    covers every sector (a factor exactly 0)."""
    size = {"blocks": (2, 5, 3, 8, 7, 30)}.get(case, (2, 2, 3, 8, 2, 3))
    c, b, t, k, h, w = size
    unoccluded, lo, hi, weight, centres = _case(torch.float32, c=1 if case == "one" else c, b=b, t=t, k=k, h=h, w=w)
    if case == "broadcast":
        weight = torch.full((2, 1, 1, 1, 1), 0.6)
    ops = Ops(soft=True, temperature=0.05)
    if case == "saturated":
        lo[:, :, 1], hi[:, :, 1], weight[:, :, 1] = -10.0, 10.0, 1.0
        ops = Ops(soft=True, temperature=1e-3)
    inputs = (unoccluded, lo, hi, weight)
    forward, backward = _native_calls(monkeypatch)
    got, got_grads = _grads(sector_union, inputs, ops, centres)
    assert len(forward) == len(backward) == 1 and forward[0] is not None and backward[0] is not None
    with native.using(False):
        want, want_grads = _grads(sector_union_graph, inputs, ops, centres)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    for g, wanted in zip(got_grads, want_grads):
        assert g.shape == wanted.shape and torch.isfinite(g).all()
        torch.testing.assert_close(g, wanted, rtol=1e-4, atol=1e-4 * max(1.0, float(wanted.abs().max())))


@pytest.mark.parametrize("case", ["float64", "three", "straight_through", "hard", "off"])
def test_native_kernel_only_where_it_applies(case, monkeypatch):
    unoccluded, lo, hi, weight, centres = _case(torch.float64 if case == "float64" else torch.float32,
                                                c=3 if case == "three" else 2)
    ops = {"straight_through": Ops(soft=True, temperature=0.05, straight_through=True),
           "hard": Ops(soft=False)}.get(case, Ops(soft=True, temperature=0.05))
    forward, backward = _native_calls(monkeypatch)
    with native.using(case != "off"):
        _grads(sector_union, (unoccluded, lo, hi, weight), ops, centres)
    assert forward == [] and backward == []


def test_native_kernel_missing_leaves_the_tensor_code(monkeypatch):
    unoccluded, lo, hi, weight, centres = _case(torch.float32)
    ops = Ops(soft=True, temperature=0.05)
    real = native.load
    monkeypatch.setattr(native, "load", lambda source: None if source == sector_union_native._SOURCE else real(source))
    got, got_grads = _grads(sector_union, (unoccluded, lo, hi, weight), ops, centres)
    with native.using(False):
        want, want_grads = _grads(sector_union, (unoccluded, lo, hi, weight), ops, centres)
    assert torch.equal(got, want)
    for g, wanted in zip(got_grads, want_grads):
        assert torch.equal(g, wanted)
