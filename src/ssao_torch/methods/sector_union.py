"""The union of taps' sector coverage (:mod:`ssao_torch.methods.bitmask`'s float mask) with
a backward pass that recomputes the coverage instead of keeping it.

A slice's mask has ``K`` sectors; each of its ``T`` taps (with ``C`` depth candidates)
covers sector ``k`` by ``cover[c, t, k] = weight[c, t] * window(x_k, lo[c, t], hi[c, t])``
(``x_k = (k + 1/2) / K`` the sector's centre, the window that of the
:class:`~ssao_torch.ops.Ops`), a tap hides the sector by the product over its candidates,
and the slice's unoccluded measure is the product over taps::

    unoccluded[k] *= prod_t (1 - prod_c cover[c, t, k])

Written with autograd (:func:`sector_union_graph`) the backward pass keeps every tap's
``(C, T, K)`` coverage and its sigmoids, ``K`` times the taps' own size.
:func:`sector_union` gives the same values with a custom :class:`torch.autograd.Function`
that saves only the taps' ``(lo, hi, weight)`` and the incoming mask: its backward
recomputes the windows (one evaluation of the sigmoids) and differentiates them by hand.
The products' gradients come from prefix products taken in the order of the forward
loops, as autograd's multiplication chain takes them, never by dividing the product by a
factor (a saturated window makes ``1 - cover`` exactly 0). In soft mode (no
straight-through, no temperature gradient) the backward gathers each tap's product of its
candidates' windows first and takes the weights out of the sums over sectors
(:func:`_soft_backward`): about half the sector-sized passes of the general form.

Derivatives of the soft window ``w = s1 s2``, ``s1 = sigmoid((x - lo) / tau)``,
``s2 = sigmoid((hi - x) / tau)``: ``dw/dlo = -s1 (1 - s1) s2 / tau``, ``dw/dhi = s1 s2 (1 -
s2) / tau`` and ``dw/dtau = -(z1 s1 (1 - s1) s2 + z2 s1 s2 (1 - s2)) / tau`` with ``z1, z2``
the sigmoids' arguments. Straight-through mode has the hard values and these gradients;
hard mode has no gradient through the window (only through ``weight``).

Memory and time: in soft mode (:func:`runs_in_blocks`) the forward and the backward run
over blocks of the chunk's pixels, each block's sector-sized temporaries (two in the
forward; the two sigmoids, the windows and the taps' factors in the backward) reused from
block to block and bounded by :data:`BLOCK_ELEMENTS`: a dozen passes over cache-resident
memory instead of over freshly allocated tensors of the whole chunk, and a chunk of taps
no longer needs to fit its ``K``-wide coverage in the memory budget. The other modes hold
one chunk's coverage at a time in the forward, as the autograd form does, and about three
times that in the backward. Nothing per sector outlives the call.

In the plain soft mode with one or two candidates, float32 on the CPU, the forward and the
backward are a native kernel's (:mod:`~ssao_torch.methods.sector_union_native`), the same
computation to float rounding; the blocked tensor code above is what runs elsewhere.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..ops import Ops
from . import sector_union_native

__all__ = ["BLOCK_ELEMENTS", "runs_in_blocks", "sector_union", "sector_union_graph"]


def sector_union_graph(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor, ops: Ops,
                       scale: float) -> Tensor:
    """The union written with autograd ops (the reference of :func:`sector_union`, and the
    form that ``torch.compile`` fuses).

    Args:
        unoccluded: ``(B, K, h, W)`` unoccluded measure of the slice's sectors so far, in [0, 1].
        lo, hi: ``(C, B, T, h, W)`` each tap candidate's occluded range, sector units
            (``[0, 1]`` is the hemisphere).
        weight: ``(C, B, T, h, W)`` each tap candidate's weight in [0, 1] (its falloff and validity).
        centres: ``(1, 1, K, 1, 1)`` the sectors' centres, sector units.
        ops: the operator set (its window); scale: the window's ``scale`` (the temperature's
            unit: ``1 / pi`` for sector units measured in radians over pi).

    Returns:
        ``(B, K, h, W)``: ``unoccluded`` times every tap's ``1 - prod_c cover``.
    """
    cover = weight.unsqueeze(3) * ops.window(centres, lo.unsqueeze(3), hi.unsqueeze(3), scale=scale)  # (C, B, T, K, h, W)
    hidden_by_tap = cover[0]
    for c in range(1, cover.shape[0]):
        hidden_by_tap = hidden_by_tap * cover[c]  # (B, T, K, h, W)
    # A loop of products, not torch.prod: prod's backward looks for zeros (which a
    # saturated sigmoid gives) and then takes cumulative products both ways.
    for t in range(hidden_by_tap.shape[1]):
        unoccluded = unoccluded * (1.0 - hidden_by_tap[:, t])
    return unoccluded


def sector_union(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor, ops: Ops,
                 scale: float) -> Tensor:
    """:func:`sector_union_graph`'s values (bit-identical) with a backward pass that keeps
    only ``(unoccluded, lo, hi, weight)`` (see the module); the same arguments and result.
    Gradients flow to all four and to a tensor ``ops.temperature``; they equal autograd's
    up to rounding."""
    temperature = ops.temperature if isinstance(ops.temperature, Tensor) else None
    return _SectorUnion.apply(unoccluded, lo, hi, weight, temperature, centres, ops, scale)


def _chain_grads(start: Tensor, factors: list[Tensor], grad: Tensor) -> tuple[Tensor, list[Tensor]]:
    """Gradients of ``start * factors[0] * factors[1] * ...`` (multiplied left to right) for
    the output's gradient ``grad``: ``(d start, [d factor_i])``, by the prefix products and
    the running product of the later factors, as autograd's chain of multiplications
    computes them (no division, so a factor 0 is exact)."""
    prefixes = [start]
    for f in factors[:-1]:
        prefixes.append(prefixes[-1] * f)
    grads = [grad] * len(factors)
    for i in range(len(factors) - 1, -1, -1):
        grads[i] = grad * prefixes[i]
        grad = grad * factors[i]
    return grad, grads


def _union_in_place(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor, ops: Ops,
                    scale: float, scratch: _Scratch) -> Tensor:
    """:func:`sector_union_graph` without autograd for one block of pixels (:func:`_in_blocks`):
    the same operations in the same order (so bit-identical values), written in place into
    two of ``scratch``'s ``(C, B, T, K, P)`` temporaries where the autograd form makes about
    ten. Soft mode only (the other modes take :func:`sector_union_graph`).

    Args:
        unoccluded: ``(B, K, P)``; lo, hi, weight: ``(C, B, T, P)``; centres: ``(K, 1)``;
        ops, scale: :func:`sector_union`'s; scratch: the call's temporaries.

    Returns:
        ``(B, K, P)``.
    """
    lo_k, hi_k, weight_k = lo.unsqueeze(3), hi.unsqueeze(3), weight.unsqueeze(3)  # (C, B, T, 1, P)
    tau = ops.temperature * scale
    x = scratch.centres(centres, lo.shape[-1])  # (K, P)
    shape = (*lo.shape[:3], *x.shape)  # (C, B, T, K, P)
    cover = torch.sub(x, lo_k, out=scratch.get("rise", shape, lo)).div_(tau).sigmoid_()  # the window's rising side
    fall = torch.sub(hi_k, x, out=scratch.get("fall", shape, lo)).div_(tau).sigmoid_()
    cover.mul_(fall).mul_(weight_k)  # times the falling side and weight
    hidden_by_tap = cover[0]
    for c in range(1, cover.shape[0]):
        hidden_by_tap.mul_(cover[c])  # (B, T, K, P)
    kept = hidden_by_tap.neg_().add_(1.0)  # 1 - hidden, per tap
    for t in range(kept.shape[1]):
        unoccluded = unoccluded * kept[:, t] if t == 0 else unoccluded.mul_(kept[:, t])
    return unoccluded


class _Scratch:
    """The temporaries of one call's blocks (:func:`_in_blocks`), allocated by the first
    block and reused by the others: each pass writes into memory that is already mapped
    and in cache (a fresh tensor of a block's size is served by the C heap, which may
    have to map and fault it in again), and the centres expanded along the pixels, so
    that the broadcast subtractions run along contiguous pixels on both sides."""

    def __init__(self) -> None:
        self._buffers: dict[str, Tensor] = {}

    def get(self, name: str, shape: tuple[int, ...], like: Tensor) -> Tensor:
        """A tensor of ``shape`` (uninitialised), ``like``'s dtype and device, in buffer ``name``."""
        count = math.prod(shape)
        buffer = self._buffers.get(name)
        if buffer is None or buffer.numel() < count:
            buffer = self._buffers[name] = torch.empty(count, dtype=like.dtype, device=like.device)
        return buffer[:count].view(shape)

    def centres(self, centres: Tensor, pixels: int) -> Tensor:
        """``centres`` (``(K, 1)``) expanded to ``(K, pixels)``, contiguous."""
        full = self._buffers.get("centres")
        if full is None or full.shape[1] < pixels:
            full = self._buffers["centres"] = centres.expand(centres.shape[0], pixels).contiguous()
        return full[:, :pixels]


#: Pixels per block of the soft mode's sector-sized work are chosen so that one ``(C, B, T,
#: K, pixels)`` temporary holds about this many elements (``2**19``: 2 MiB of float32; the
#: four temporaries of the backward stay within the last-level cache): the forward's and
#: backward's dozen passes over the taps' coverage then reuse a few cache-resident
#: temporaries instead of streaming (and mapping and faulting in) fresh tensors of the whole
#: chunk, while a block stays large enough that its few dozen eager ops cost little
#: dispatch. Elementwise work per pixel, so the values do not depend on it.
BLOCK_ELEMENTS = 2**19


def runs_in_blocks(ops: Ops) -> bool:
    """Whether :func:`sector_union` runs its forward and backward over blocks of pixels
    (:data:`BLOCK_ELEMENTS`) for ``ops``: the soft window without straight-through and
    without a temperature that requires grad (the other cases take the autograd form's
    operations over the whole chunk)."""
    return ops.plain_soft


def _blocks(lo: Tensor, k_count: int) -> tuple[tuple[int, ...], list[slice]]:
    """The taps' broadcast shape without its pixels, ``(C, B, T)``, and the slices of the
    flattened pixels ``h W`` into blocks of :data:`BLOCK_ELEMENTS` sector-sized elements
    (at least one pixel each)."""
    lead, pixels = tuple(lo.shape[:3]), lo.shape[3] * lo.shape[4]
    per_pixel = max(1, lead[0] * lead[1] * lead[2] * k_count)
    step = max(1, BLOCK_ELEMENTS // per_pixel)
    return lead, [slice(i, min(i + step, pixels)) for i in range(0, pixels, step)]


def _flat(x: Tensor, lead: tuple[int, ...], h: int, w: int) -> Tensor:
    """``x`` (broadcastable to ``(*lead, h, w)``) as ``(*lead, h w)``, a view where it can be."""
    return x.expand(*lead, h, w).reshape(*lead, h * w)


def _blocked(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor) -> tuple[tuple[int, ...], list[slice],
                                                                             tuple[Tensor, ...]]:
    """What a blocked pass needs: the taps' broadcast shape ``(C, B, T, h, W)``, the blocks'
    slices of the pixels (:func:`_blocks`), and ``(unoccluded, lo, hi, weight)`` flattened
    along the pixels, ``(B, K, h W)`` and ``(C, B, T, h W)`` (views where they can be)."""
    shape = torch.broadcast_shapes(lo.shape, hi.shape, weight.shape)
    b, k_count, h, w = unoccluded.shape
    lead, blocks = _blocks(lo.expand(shape), k_count)
    return shape, blocks, (unoccluded.reshape(b, k_count, h * w), *(_flat(x, lead, h, w) for x in (lo, hi, weight)))


def _in_blocks(fn, unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor, ops: Ops,
               scale: float) -> Tensor:
    """``fn(unoccluded, lo, hi, weight, centres, ops, scale)`` (:func:`_union_in_place`) run
    over blocks of pixels (:data:`BLOCK_ELEMENTS`), written into one ``(B, K, h, W)`` result:
    the same values, elementwise per pixel."""
    _, blocks, (unoccluded_f, lo_f, hi_f, weight_f) = _blocked(unoccluded, lo, hi, weight)
    out = torch.empty(unoccluded_f.shape, dtype=torch.result_type(unoccluded, lo), device=lo.device)
    scratch = _Scratch()
    for sl in blocks:
        out[..., sl] = fn(unoccluded_f[..., sl], lo_f[..., sl], hi_f[..., sl], weight_f[..., sl],
                          centres.view(-1, 1), ops, scale, scratch)
    return out.view(unoccluded.shape)


def _soft_backward_in_blocks(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor,
                             tau: Tensor | float, grad: Tensor, want: tuple[bool, ...]) -> tuple[Tensor | None, ...]:
    """:func:`_soft_backward` over blocks of pixels (:data:`BLOCK_ELEMENTS`): the same
    arguments and results, each block's gradients written into the whole's."""
    shape, blocks, (unoccluded_f, lo_f, hi_f, weight_f) = _blocked(unoccluded, lo, hi, weight)
    grad_f = grad.reshape(unoccluded_f.shape)  # (B, K, h W)
    outs = [torch.empty(like.shape, dtype=grad.dtype, device=grad.device) if wanted else None
            for like, wanted in zip((unoccluded_f, lo_f, hi_f, weight_f), want)]
    scratch = _Scratch()
    for sl in blocks:
        parts = _soft_backward(unoccluded_f[..., sl], lo_f[..., sl], hi_f[..., sl], weight_f[..., sl],
                               centres.view(-1, 1), tau, grad_f[..., sl], want, scratch)
        for out, part in zip(outs, parts):
            if out is not None:
                out[..., sl] = part
    full = (unoccluded.shape, shape, shape, shape)
    grads = [None if out is None else out.view(full_shape) for out, full_shape in zip(outs, full)]
    return (grads[0] if want[0] else None, _fit(grads[1], lo), _fit(grads[2], hi), _fit(grads[3], weight))


def _soft_backward(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor,
                   tau: Tensor | float, grad: Tensor, want: tuple[bool, ...],
                   scratch: _Scratch) -> tuple[Tensor | None, ...]:
    """The soft window's backward pass (no straight-through, no temperature gradient) in
    about half the sector-sized passes of the general one, the products' derivatives
    gathered per tap before the sums over sectors.

    With ``W = prod_c window_c`` and ``w = prod_c weight_c`` a tap hides ``H = w W``; for
    ``D = dL/dH * W``: ``dL/dweight_c = (prod_{c' != c} weight_c') sum_k D``, ``dL/dlo_c =
    -(w / tau) sum_k D (1 - s1_c)`` and ``dL/dhi_c = (w / tau) sum_k D (1 - s2_c)`` (the
    window's derivatives of the module). No factor is divided out, so a saturated window
    or a weight 0 gives exact gradients.

    Args (one block of pixels, :func:`_soft_backward_in_blocks`):
        unoccluded: ``(B, K, P)``; lo, hi, weight: ``(C, B, T, P)``; centres: ``(K, 1)``;
        tau: the window's temperature times its scale; grad: ``(B, K, P)`` the result's
        gradient; want: which of ``(unoccluded, lo, hi, weight)`` need one; scratch: the
        call's temporaries (:class:`_Scratch`).

    Returns:
        The gradients of ``(unoccluded, lo, hi, weight)``, each of its input's shape or None.
    """
    lo_k, hi_k, weight_k = lo.unsqueeze(3), hi.unsqueeze(3), weight.unsqueeze(3)  # (C, B, T, 1, P)
    x = scratch.centres(centres, lo.shape[-1])  # (K, P)
    shape = (*lo.shape[:3], *x.shape)  # (C, B, T, K, P)
    # the window's rising and falling sides, rounded as the forward's
    s1 = torch.sub(x, lo_k, out=scratch.get("rise", shape, lo)).div_(tau).sigmoid_()
    s2 = torch.sub(hi_k, x, out=scratch.get("fall", shape, lo)).div_(tau).sigmoid_()
    windows = torch.mul(s1, s2, out=scratch.get("window", shape, lo))
    hidden = windows[0]  # (B, T, K, P): W, the candidates' windows' product (in place)
    for c in range(1, windows.shape[0]):
        hidden.mul_(windows[c])
    weights = list(weight_k.unbind(0))  # (B, T, 1, P) each
    weight_all = _product(weights, like=weights[0])  # (B, T, 1, P)
    kept = torch.addcmul(hidden.new_ones(()), hidden, weight_all, value=-1.0,
                         out=scratch.get("kept", hidden.shape, lo)).unbind(1)  # (B, K, P) per tap: 1 - H
    prefixes = [unoccluded]  # the mask before each tap, as the forward multiplied it
    for factor in kept[:-1]:
        prefixes.append(prefixes[-1] * factor)
    # -D per tap, in the windows' product: (grad times the later taps' factors) times the
    # mask before the tap times W
    later = grad
    for t in range(len(kept) - 1, -1, -1):
        hidden[:, t].mul_(prefixes[t]).mul_(later)
        prefixes[t] = None
        later = later * kept[t]
    neg_d = hidden.unsqueeze(0)  # (1, B, T, K, h, W)
    del kept, prefixes
    grad_lo = grad_hi = grad_weight = None
    if want[3]:
        total = neg_d.sum(dim=3)  # (1, B, T, h, W): -sum_k D
        # each candidate's weight times the others' (1 for a single candidate)
        others = [_product(weights[:c] + weights[c + 1:], like=weights[0]) for c in range(len(weights))]
        grad_weight = -torch.stack(others).squeeze(3) * total  # (C, B, T, h, W)
    slope = weight_all.squeeze(2) / tau if want[1] or want[2] else None  # (B, T, h, W): w / tau
    if want[1]:  # (1 - s1) in place of s1
        grad_lo = torch.sub(s1.new_ones(()), s1, out=s1).mul_(neg_d).sum(dim=3).mul_(slope)
    del s1
    if want[2]:
        grad_hi = torch.sub(s2.new_ones(()), s2, out=s2).mul_(neg_d).sum(dim=3).mul_(slope).neg_()
    return (later if want[0] else None, _fit(grad_lo, lo), _fit(grad_hi, hi), _fit(grad_weight, weight))


def _product(factors: list[Tensor], like: Tensor) -> Tensor:
    """``factors[0] * factors[1] * ...`` (left to right); ones of ``like``'s shape for none."""
    if not factors:
        return torch.ones_like(like)
    out = factors[0]
    for f in factors[1:]:
        out = out * f
    return out


class _SectorUnion(torch.autograd.Function):
    """:func:`sector_union`: forward as :func:`sector_union_graph` without a graph, backward
    by recomputation (see the module)."""

    @staticmethod
    def forward(ctx, unoccluded, lo, hi, weight, temperature, centres, ops, scale):
        ctx.save_for_backward(unoccluded, lo, hi, weight, temperature)
        ctx.centres, ctx.ops, ctx.scale = centres, ops, scale
        if sector_union_native.applies(unoccluded, lo, ops):
            out = sector_union_native.native_union(unoccluded, lo, hi, weight, centres, float(ops.temperature * scale))
            if out is not None:
                return out
        if runs_in_blocks(ops) and lo.shape[2] > 0:
            return _in_blocks(_union_in_place, unoccluded, lo, hi, weight, centres, ops, scale)
        return sector_union_graph(unoccluded, lo, hi, weight, centres, ops, scale)

    @staticmethod
    def backward(ctx, grad):
        unoccluded, lo, hi, weight, temperature = ctx.saved_tensors
        ops, x, scale = ctx.ops, ctx.centres, ctx.scale
        want = ctx.needs_input_grad
        if sector_union_native.applies(unoccluded, lo, ops):
            grads = sector_union_native.native_union_backward(unoccluded, lo, hi, weight, x,
                                                               float(ops.temperature * scale), grad)
            if grads is not None:
                fitted = [_fit(g, like) if wanted else None
                          for g, like, wanted in zip(grads, (unoccluded, lo, hi, weight), want)]
                return (*fitted, None, None, None, None)
        if runs_in_blocks(ops) and lo.shape[2] > 0:
            grads = _soft_backward_in_blocks(unoccluded, lo, hi, weight, x, ops.temperature * scale, grad, want[:4])
            return (*grads, None, None, None, None)
        soft_grad = ops.soft and (want[1] or want[2] or want[4])
        lo_k, hi_k = lo.unsqueeze(3), hi.unsqueeze(3)  # (C, B, T, 1, h, W)
        tau = ops.temperature * scale
        if ops.soft:
            z1, z2 = (x - lo_k) / tau, (hi_k - x) / tau  # (C, B, T, K, h, W)
            s1, s2 = torch.sigmoid(z1), torch.sigmoid(z2)
            if not want[4]:
                del z1, z2
        if ops.soft and not ops.straight_through:
            window = s1 * s2
        else:  # the hard values (straight-through: the soft gradient below)
            window = ((x > lo_k) & (x < hi_k)).to(lo.dtype)
        weight_k = weight.unsqueeze(3)
        cover = weight_k * window  # (C, B, T, K, h, W)
        candidates = list(cover.unbind(0))
        hidden = _product(candidates, like=candidates[0])  # (B, T, K, h, W)
        kept = [1.0 - h for h in hidden.unbind(1)]  # (B, K, h, W) per tap
        del hidden
        grad_unoccluded, kept_grads = _chain_grads(unoccluded, kept, grad)
        del kept
        grad_hidden = torch.stack(kept_grads, dim=1).neg_()  # (B, T, K, h, W)
        del kept_grads
        first, rest = _chain_grads(candidates[0], candidates[1:], grad_hidden)
        grad_cover = torch.stack([first, *rest])  # (C, B, T, K, h, W)
        del cover, candidates, first, rest, grad_hidden
        grad_weight = (grad_cover * window).sum(dim=3) if want[3] else None
        del window
        grad_lo = grad_hi = grad_tau = None
        if soft_grad:
            grad_window = grad_cover.mul_(weight_k)  # (C, B, T, K, h, W)
            d1 = (1.0 - s1).mul_(s1).mul_(s2)  # s1 (1 - s1) s2 = -tau dw/dlo
            d2 = s2.mul_(1.0 - s2).mul_(s1)  # s1 s2 (1 - s2) = tau dw/dhi
            del s1
            if want[1]:
                grad_lo = (grad_window * d1).sum(dim=3).div_(tau).neg_()
            if want[2]:
                grad_hi = (grad_window * d2).sum(dim=3).div_(tau)
            if want[4]:  # dw/dtau = -(z1 d1 + z2 d2) / tau
                grad_tau = (z1.mul_(d1).add_(z2.mul_(d2))).mul_(grad_window).div_(tau).neg_()
                grad_tau = (grad_tau.sum_to_size(temperature.shape) * scale)
        return (grad_unoccluded if want[0] else None, _fit(grad_lo, lo), _fit(grad_hi, hi), _fit(grad_weight, weight),
                grad_tau, None, None, None)


def _fit(grad: Tensor | None, like: Tensor) -> Tensor | None:
    """``grad`` summed over the dimensions that ``like`` was broadcast along."""
    return None if grad is None else grad.sum_to_size(like.shape)
