"""``"gtao"``'s horizon search over a chunk of taps on both sides of a slice (Algorithm 1,
lines 17-27 of Jimenez et al. 2016), with a backward pass that recomputes its arithmetic
instead of keeping it.

Per tap candidate ``c`` of side ``sigma`` (its view-space offset ``delta``, the slice's
view vector ``v``): the cosine of its angle from ``v``, ``cos_c = (delta . v) / |delta|``,
is pulled to the side's hemisphere edge ``e`` by its weight ``w_c`` (on screen, foreground,
and the falloff with ``|delta|``): ``s_c = e + w_c (cos_c - e)``; the tap's cosine is the
candidate that occludes less, ``m = min_c s_c``, and the side's horizon rises,
``h' = max(h, m_1, ..., m_k)`` (smooth in soft mode: log-sum-exps).

:func:`~ssao_torch.methods.taps.dot_view`, :func:`candidates` and :func:`running_max` are those steps as autograd
operations, the form of :mod:`ssao_torch.methods.gtao` (every mode and setting).
:func:`horizon_cosines` is the same search for gtao's default taps (``solid_behind`` off, no
thin-occluder compensation) in soft mode under autograd, through a
:class:`torch.autograd.Function` that saves only the taps' offsets and on-screen/foreground
weights and the slice's small tensors; its backward recomputes the chain once, without a
graph, and differentiates it by hand. Derivatives: ``lerp`` as autograd's; the soft maximum
and minimum by their softmax weights (the maximum's ``exp((x - result) / tau)``, the
minimum's formed from its log-sum-exp as the forward forms it); the falloff step
``sigmoid((R - |delta|) / (tau R))`` by ``s (1 - s)``, the linear fade's soft clamp by the
sigmoids of its softplus terms (1 where softplus is linear); ``|delta| = sqrt(delta . delta)``.

Memory: the graph keeps the four tensors of a chunk's taps per chunk; the backward holds
about a dozen of them for one chunk at a time (``python -m benchmarks.probe --method gtao
--backward``, docs/BENCHMARKS.md row 6).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..ops import Ops
from ..settings import is_plain
from .falloff import falloff_weight
from .recompute import first_order_only, fit_side, per_side, recomputes, softplus_slope
from .taps import dot_view, squared_length

__all__ = ["candidates", "running_max", "horizon_cosines"]


def candidates(x: Tensor, ops: Ops) -> Tensor:
    """``(C, B, k, h, W)`` candidate cosines -> ``(B, k, h, W)``: the smallest (occluding least)."""
    return x[0] if x.shape[0] == 1 else ops.minimum(x, dim=0)


def running_max(horizon: Tensor, taps: Tensor, ops: Ops) -> Tensor:
    """``(B, 1, h, W)`` running horizon and ``(B, k, h, W)`` tap cosines -> the new running
    horizon ``(B, 1, h, W)``: the maximum of all (smooth in soft mode). In hard mode the
    maximum of the taps' maximum and the horizon, without joining them (the same value)."""
    if not ops.soft:
        return torch.maximum(horizon, taps.amax(dim=1, keepdim=True))
    return ops.maximum(torch.cat((horizon, taps), dim=1), dim=1).unsqueeze(1)


def horizon_cosines(parts: tuple[Tensor, Tensor, Tensor], weight: Tensor, view: Tensor,
                    horizons: tuple[Tensor, Tensor], edges: tuple[Tensor, Tensor], radius: Tensor,
                    falloff: float | Tensor, ops: Ops) -> tuple[Tensor, Tensor]:
    """The running horizons' cosines after a chunk of gtao's default taps, through the
    recomputing Function (use where :func:`recomputes`).

    Args:
        parts: ``(dx, dy, dz)``, each ``(C, B, 2 k, h, W)``: the chunk's offsets, the positive
            side's ``k`` steps first (:attr:`~ssao_torch.methods.taps.SliceTaps.parts`).
        weight: ``(C, B, 2 k, h, W)`` the taps' on-screen and foreground weight
            (:attr:`~ssao_torch.methods.taps.SliceTaps.weight`; the falloff is applied here,
            as :func:`~ssao_torch.methods.falloff.tap_weight` does).
        view: ``(B, 3, h, W)`` the slice's unit ``v``.
        horizons: ``(positive, negative)`` running horizon cosines before the chunk, ``(B, 1, h, W)`` each.
        edges: ``(positive, negative)`` the hemisphere edges' cosines ``(-sin n, sin n)``, ``(B, 1, h, W)`` each.
        radius: ``(B, 1, 1, 1)`` scene units; falloff: as ``GTAOSettings.falloff``.

    Returns:
        ``(positive, negative)`` running horizon cosines after the chunk, ``(B, 1, h, W)`` each.
    """
    return _HorizonCosines.apply(*parts, weight, view, *horizons, *edges, radius, falloff, ops)


def _search(parts, weight, view, horizons, edges, radius, falloff, ops) -> tuple[Tensor, Tensor]:
    """:func:`horizon_cosines`' forward, with the autograd operations of ``"gtao"``."""
    view_parts = tuple(c.unsqueeze(1) for c in view.unbind(1))  # (B, 1, h, W) each
    along = dot_view(parts, view_parts)  # (C, B, T, h, W): offset . v
    distance = torch.sqrt(squared_length(*parts))  # (C, B, T, h, W), > 0 (slice_taps moves a tap off the point)
    cosine = along / distance
    if is_plain(falloff, 0.0):  # the step [distance < R], after the taps' own (tap_weight)
        weight = weight * ops.step(radius - distance, scale=radius)
    else:
        weight = falloff_weight(distance, radius, falloff, ops) * weight
    k = weight.shape[2] // 2
    sides = torch.lerp(torch.stack(edges, dim=1), cosine.unflatten(2, (2, k)), weight.unflatten(2, (2, k)))
    pos, neg = candidates(sides, ops).unbind(1)  # (B, k, h, W) each
    return running_max(horizons[0], pos, ops), running_max(horizons[1], neg, ops)


class _HorizonCosines(torch.autograd.Function):
    """:func:`horizon_cosines`: forward as ``"gtao"``'s chain without a graph, backward by
    recomputation (see the module). Soft mode, a temperature without gradient."""

    @staticmethod
    def forward(ctx, dx, dy, dz, weight, view, h_pos, h_neg, e_pos, e_neg, radius, falloff, ops):
        out_pos, out_neg = _search((dx, dy, dz), weight, view, (h_pos, h_neg), (e_pos, e_neg), radius, falloff, ops)
        tensor_falloff = isinstance(falloff, Tensor)
        ctx.save_for_backward(dx, dy, dz, weight, view, h_pos, h_neg, e_pos, e_neg, radius, out_pos, out_neg,
                              *((falloff,) if tensor_falloff else ()))
        ctx.falloff = None if tensor_falloff else falloff
        ctx.tau = ops.temperature
        return out_pos, out_neg

    @staticmethod
    def backward(ctx, g_pos, g_neg):
        first_order_only("gtao's horizon search")
        dx, dy, dz, weight, view, h_pos, h_neg, e_pos, e_neg, radius, out_pos, out_neg, *rest = ctx.saved_tensors
        falloff = rest[0] if rest else ctx.falloff
        grads = _soft_backward((dx, dy, dz), weight, view, (h_pos, h_neg), (e_pos, e_neg), radius, falloff,
                               ctx.tau, (out_pos, out_neg), (g_pos, g_neg), ctx.needs_input_grad)
        return (*grads, None)


def _soft_backward(parts, weight, view, horizons, edges, radius, falloff, tau, outputs, grads, want):
    """The gradients of :func:`_search` in soft mode with respect to ``parts`` (three),
    ``weight``, ``view``, the two ``horizons``, the two ``edges``, ``radius`` and
    ``falloff`` (None where ``want`` is False), both sides at once: the taps split into
    ``(C, B, 2, k, h, W)`` by a view. ``outputs``: the forward's horizons."""
    k = weight.shape[2] // 2
    px, py, pz, w_taps = (t.unflatten(2, (2, k)) for t in (*parts, weight))  # (C, B, 2, k, h, W)
    v = [view[:, i:i + 1].unsqueeze(1) for i in range(3)]  # (B, 1, 1, h, W) each
    r = per_side(radius)
    edge = torch.stack(edges, dim=1)  # (B, 2, 1, h, W)
    # Recomputed forward (no graph), in place where nothing else reads the operand:
    along = dot_view((px, py, pz), v)  # (C, B, 2, k, h, W)
    distance = squared_length(px, py, pz).sqrt_()
    cosine = along.div_(distance)
    if is_plain(falloff, 0.0):
        fade = torch.sub(r, distance).div_(tau * r).sigmoid_()  # the falloff step
    else:
        f = per_side(falloff)
        inside = 1.0 - distance / r
        clamped = tau * torch.nn.functional.softplus(inside / tau) - tau * torch.nn.functional.softplus((inside - f) / tau)
        fade = clamped / f
    w = w_taps * fade
    sides = torch.lerp(edge, cosine, w)  # (C, B, 2, k, h, W)
    if sides.shape[0] == 1:
        tap, share = sides[0], None
    else:
        lse = torch.logsumexp(sides / -tau, dim=0)  # (B, 2, k, h, W)
        tap = lse * -tau
        share = sides.div_(-tau).sub_(lse).exp_()  # the soft minimum's weights
    # Backward: the soft maximum (its weights from the kept result), the minimum, lerp.
    out = torch.stack(outputs, dim=1)  # (B, 2, 1, h, W)
    grad_out = torch.stack(grads, dim=1)
    grad_start = grad_out * ((torch.stack(horizons, dim=1) - out) / tau).exp_()  # (B, 2, 1, h, W)
    grad_tap = torch.sub(tap, out).div_(tau).exp_().mul_(grad_out)  # (B, 2, k, h, W)
    del sides, tap
    grad_sides = grad_tap.unsqueeze(0) if share is None else share.mul_(grad_tap)  # (C, B, 2, k, h, W)
    grad_cosine = grad_sides * w
    del w
    grad_edge = (grad_sides.sum(dim=(0, 3)) - grad_cosine.sum(dim=(0, 3))).unsqueeze(2)  # (B, 2, 1, h, W)
    grad_w = grad_sides.mul_(cosine - edge)
    grad_weight = grad_w * fade if want[3] else None
    grad_fade = grad_w.mul_(w_taps)
    # The falloff: d/d|delta| (and d/dR, d/dfalloff).
    grad_radius = grad_falloff = None
    if is_plain(falloff, 0.0):
        grad_distance = grad_fade.mul_(fade * (fade - 1.0)).div_(tau * r)  # s (s - 1) / (tau R)
        if want[9]:
            grad_radius = fit_side((grad_distance * distance).div_(-r), radius)
    else:
        grad_inside = grad_fade * (softplus_slope(inside / tau) - softplus_slope((inside - f) / tau)) / f
        if want[10]:
            grad_falloff = fit_side(grad_fade * (softplus_slope((inside - f) / tau) - fade) / f, falloff)
        grad_distance = grad_inside / -r
        if want[9]:
            grad_radius = fit_side(grad_inside * distance / (r * r), radius)
    # cos = along / |delta|, |delta| = sqrt(delta . delta):
    grad_along = grad_cosine.div_(distance)
    grad_distance = grad_distance.addcmul_(grad_along, cosine, value=-1.0).div_(distance)  # d/d|delta| / |delta|
    grad_parts = []
    for i, p in enumerate((px, py, pz)):
        grad_parts.append(torch.addcmul(grad_along * v[i], grad_distance, p).flatten(2, 3) if want[i] else None)
    grad_view = (torch.cat([(grad_along * p).sum(dim=(0, 2, 3)).unsqueeze(1) for p in (px, py, pz)], dim=1)
                 if want[4] else None)
    grad_h_pos, grad_h_neg = grad_start.unsqueeze(1).unbind(2)  # (B, 1, 1, h, W) -> (B, 1, h, W) each
    grad_e_pos, grad_e_neg = grad_edge.unsqueeze(1).unbind(2)
    return (*grad_parts, grad_weight.flatten(2, 3) if grad_weight is not None else None, grad_view,
            grad_h_pos.squeeze(2) if want[5] else None, grad_h_neg.squeeze(2) if want[6] else None,
            grad_e_pos.squeeze(2) if want[7] else None, grad_e_neg.squeeze(2) if want[8] else None,
            grad_radius, grad_falloff)
