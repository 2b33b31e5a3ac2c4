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

Memory: the forward holds one chunk's coverage at a time, as the autograd form does; the
backward holds about three times that (the two sigmoids, the coverage and its gradient;
in soft mode the two sigmoids and the product of the windows) for one chunk at a time,
and nothing per sector outlives the call.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..ops import Ops

__all__ = ["sector_union", "sector_union_graph"]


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
                    scale: float) -> Tensor:
    """:func:`sector_union_graph` without autograd: the same operations in the same order
    (so bit-identical values), written in place into two ``(C, B, T, K, h, W)`` temporaries
    where the autograd form makes about ten. Besides time, this spares the C heap: a
    chunk's coverage is a few MiB, a size glibc's malloc serves from its heap once its
    dynamic ``mmap`` threshold has risen, and ten such temporaries per chunk, freed between
    the small tensors that the backward pass keeps, leave holes that the process's resident
    memory keeps too. Soft mode only (the other modes take :func:`sector_union_graph`)."""
    lo_k, hi_k, weight_k = lo.unsqueeze(3), hi.unsqueeze(3), weight.unsqueeze(3)  # (C, B, T, 1, h, W)
    tau = ops.temperature * scale
    cover = torch.sub(centres, lo_k).div_(tau).sigmoid_()  # (C, B, T, K, h, W): the window's rising side
    cover.mul_(torch.sub(hi_k, centres).div_(tau).sigmoid_()).mul_(weight_k)  # times the falling side and weight
    hidden_by_tap = cover[0]
    for c in range(1, cover.shape[0]):
        hidden_by_tap.mul_(cover[c])  # (B, T, K, h, W)
    kept = hidden_by_tap.neg_().add_(1.0)  # 1 - hidden, per tap
    for t in range(kept.shape[1]):
        unoccluded = unoccluded * kept[:, t] if t == 0 else unoccluded.mul_(kept[:, t])
    return unoccluded


def _soft_backward(unoccluded: Tensor, lo: Tensor, hi: Tensor, weight: Tensor, centres: Tensor,
                   tau: Tensor | float, grad: Tensor, want: tuple[bool, ...]) -> tuple[Tensor | None, ...]:
    """The soft window's backward pass (no straight-through, no temperature gradient) in
    about half the sector-sized passes of the general one, the products' derivatives
    gathered per tap before the sums over sectors.

    With ``W = prod_c window_c`` and ``w = prod_c weight_c`` a tap hides ``H = w W``; for
    ``D = dL/dH * W``: ``dL/dweight_c = (prod_{c' != c} weight_c') sum_k D``, ``dL/dlo_c =
    -(w / tau) sum_k D (1 - s1_c)`` and ``dL/dhi_c = (w / tau) sum_k D (1 - s2_c)`` (the
    window's derivatives of the module). No factor is divided out, so a saturated window
    or a weight 0 gives exact gradients.

    Args:
        unoccluded, lo, hi, weight, centres: :func:`sector_union`'s (shapes there);
        tau: the window's temperature times its scale; grad: ``(B, K, h, W)`` the
        result's gradient; want: which of ``(unoccluded, lo, hi, weight)`` need one.

    Returns:
        The gradients of ``(unoccluded, lo, hi, weight)``, each of its input's shape or None.
    """
    lo_k, hi_k, weight_k = lo.unsqueeze(3), hi.unsqueeze(3), weight.unsqueeze(3)  # (C, B, T, 1, h, W)
    # (C, B, T, K, h, W): the window's rising and falling sides, rounded as the forward's
    s1 = torch.sub(centres, lo_k).div_(tau).sigmoid_()
    s2 = torch.sub(hi_k, centres).div_(tau).sigmoid_()
    hidden = _product(list((s1 * s2).unbind(0)), like=s1[0])  # (B, T, K, h, W): W, the candidates' windows' product
    weights = list(weight_k.unbind(0))  # (B, T, 1, h, W) each
    weight_all = _product(weights, like=weights[0])  # (B, T, 1, h, W)
    kept = torch.addcmul(hidden.new_ones(()), hidden, weight_all, value=-1.0).unbind(1)  # (B, K, h, W) per tap: 1 - H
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
        if ops.soft and not ops.straight_through and lo.shape[2] > 0:
            return _union_in_place(unoccluded, lo, hi, weight, centres, ops, scale)
        return sector_union_graph(unoccluded, lo, hi, weight, centres, ops, scale)

    @staticmethod
    def backward(ctx, grad):
        unoccluded, lo, hi, weight, temperature = ctx.saved_tensors
        ops, x, scale = ctx.ops, ctx.centres, ctx.scale
        want = ctx.needs_input_grad
        if ops.soft and not ops.straight_through and not want[4] and lo.shape[2] > 0:
            grads = _soft_backward(unoccluded, lo, hi, weight, x, ops.temperature * scale, grad, want[:4])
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
