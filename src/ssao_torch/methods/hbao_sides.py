"""``"hbao"``'s horizon search over a chunk of taps on both sides of a slice, with a backward
pass that recomputes its arithmetic instead of keeping it.

For one slice and a chunk of ``k`` steps per side (:mod:`ssao_torch.methods.hbao`, horizon
form), on side ``sigma`` (+1 towards the slice direction ``d``, -1 away from it) of every
pixel, with ``n_s = sigma n`` the projected normal's angle on that side:

1. each tap candidate's unsigned angle from ``v``, ``theta_c = atan2(|delta . d|, delta . v)``,
   is pulled to the tangent ``t = n_s + pi/2`` by its weight ``w_c`` (off screen or on the
   background it never occludes): ``x_c = t + w_c (theta_c - t)``; the tap's angle is the
   candidate that occludes less, ``theta = max_c x_c``;
2. its attenuation is ``a = min_c clamp((1 - |delta_c|^2 / R^2) / falloff, 0, 1)``;
3. the running horizon starts at the chunk's incoming ``R_0`` and falls,
   ``R_j = min(R_{j-1}, theta_j)``;
4. the side adds ``sum_j a_j (g(R_{j-1}) - g(R_j))``, ``g`` the cosine-weighted arc
   (:func:`~ssao_torch.methods.slice_integrals.arc_integral` about ``n_s``) or ``-cos``
   (``weighting="uniform"``), and hands ``R_k`` to the next chunk.

:func:`horizon_sides_graph` writes this with autograd operations: the reference, and the form
of the hard and straight-through modes, of a temperature that requires grad and of
``torch.compile`` (which fuses it). Its graph keeps about a dozen tensors of the taps' size
per slice (atan2's and the soft clamps' inputs, the log-sum-exps, the arcs' arguments), the
bulk of hbao's backward memory. :func:`horizon_sides` gives the same values with a
:class:`torch.autograd.Function` that saves only the taps' offsets and weights, the
candidates' attenuation slopes, the taps' attenuations and the slice's small tensors; its
backward recomputes the rest of the chain once, without a graph, and differentiates it by
hand, both sides at once. The softmax weights of the soft maximum and minimum are formed as
autograd forms them (from the log-sum-exp of the same operand, not from the rounded
result), so that the gradients agree with the autograd chain's to float rounding.

Derivatives of the soft forms (temperature ``tau``):

* ``theta = tau logsumexp(x / tau)``: ``dtheta/dx_c = softmax(x / tau)_c``; the minimum the same
  with the opposite sign (``softmin``);
* soft clamp ``tau softplus(y / tau) - tau softplus((y - 1) / tau)``:
  ``sigmoid(y / tau) - sigmoid((y - 1) / tau)`` (each sigmoid 1 where softplus is linear);
* running minimum ``R_j = -tau logaddexp(-R_{j-1} / tau, -theta_j / tau)``:
  ``dR_j/dR_{j-1} = sigmoid((theta_j - R_{j-1}) / tau)``,
  ``dR_j/dtheta_j = sigmoid((R_{j-1} - theta_j) / tau)``, taken back from ``j = k`` to 1;
* the gains telescope: ``d/dR_m sum_j a_j (g(R_{j-1}) - g(R_j)) = g'(R_m) (a_{m+1} - a_m)``
  (``a_0 = a_{k+1} = 0``), with ``g'(h) = (sin n_s + sin(2 h - n_s)) / 2`` and
  ``dg/dn_s = (2 h cos n_s - sin n_s - sin(2 h - n_s)) / 4`` (cosine), ``g' = sin`` (uniform);
* ``atan2(p, q)``: ``(q, -p) / (p^2 + q^2)``, as autograd's (``|delta . d|`` through ``sign``).

Memory: the graph keeps five tensors of a chunk's taps (the three offset components, the
weight and the attenuation slope) and one of 1/C of that size (the attenuations) per chunk;
the backward holds about a dozen of them for one chunk at a time.
``python -m benchmarks.probe --method hbao --backward`` measures the peak (docs/BENCHMARKS.md,
row 6).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..ops import Ops
from .slice_integrals import arc_integral, horizon_angle
from .slices import projections
from .recompute import first_order_only, fit_side, per_side, recomputes, softplus_slope
from .taps import dot_view, squared_length

__all__ = ["horizon_sides", "horizon_sides_graph"]

_SIGNS = (1.0, -1.0)  # the positive side's steps come first in a chunk


def horizon_sides_graph(parts: tuple[Tensor, Tensor, Tensor], weight: Tensor, direction: Tensor, view: Tensor,
                        normal_angle: Tensor, horizons: tuple[Tensor, Tensor], radius: Tensor,
                        falloff: float | Tensor, cosine: bool, ops: Ops) -> tuple[tuple[Tensor, Tensor], ...]:
    """The chunk's occlusion and outgoing horizons on both sides, with autograd operations (see the module).

    Args:
        parts: ``(dx, dy, dz)``, each ``(C, B, 2 k, h, W)``: the view-space offsets of the
            chunk's tap candidates, the positive side's ``k`` steps first
            (:attr:`~ssao_torch.methods.taps.SliceTaps.parts`).
        weight: ``(C, B, 2 k, h, W)`` in [0, 1]: on screen and on the foreground
            (:attr:`~ssao_torch.methods.taps.SliceTaps.weight`).
        direction, view: ``(B, 3, h, W)`` the slice's unit ``d`` and ``v``.
        normal_angle: ``(B, 1, h, W)`` the projected normal's signed angle ``n`` from ``v``, radians.
        horizons: ``(positive, negative)``, each ``(B, 1, h, W)``: the running horizon angles
            from ``v`` (radians) before the chunk.
        radius: ``(B, 1, 1, 1)`` world radius (scene units).
        falloff: the attenuation ramp, a float in (0, 1] or a ``()`` / ``(B, 1, 1, 1)`` tensor.
        cosine: ``weighting="cosine"`` (the arc integral) or ``"uniform"`` (``-cos``).
        ops: the operator set.

    Returns:
        ``((occlusion_pos, occlusion_neg), (horizon_pos, horizon_neg))``, each ``(B, 1, h,
        W)``: the chunk's occlusion of each side (before the ``2 |pn|`` of the cosine
        weighting) and its running horizons after the chunk.
    """
    sides = _sides(parts, weight, direction, view, normal_angle, horizons, radius, falloff, cosine, ops)
    return tuple(side[0] for side in sides), tuple(side[1] for side in sides)


def _sides(parts, weight, direction, view, normal_angle, horizons, radius, falloff, cosine, ops) -> list[tuple]:
    """:func:`horizon_sides_graph` side by side: per side its occlusion and outgoing horizon
    and, for :class:`_HorizonSides`, the taps' angles and attenuations ``(B, k, h, W)`` and
    the candidates' ramps and clamped ramps ``(C, B, k, h, W)``."""
    k = weight.shape[2] // 2
    along_d, along_v = projections(parts, direction, view)  # (C, B, 2 k, h, W): the candidates
    dist2 = squared_length(*parts)  # (C, B, 2 k, h, W)
    sides = []
    for i, sign in enumerate(_SIGNS):
        part = slice(i * k, (i + 1) * k)
        n_side = sign * normal_angle  # (B, 1, h, W): this side positive
        tangent = n_side + 0.5 * math.pi  # angle of the tangent plane from v
        # (C, B, k, h, W): unsigned angle from v, in [0, pi]
        theta = horizon_angle(along_d[:, :, part], along_v[:, :, part], 1.0)
        # An off-screen or background candidate is pulled down to the tangent (no
        # occlusion); of the candidates the one that occludes less is taken, as "gtao" does.
        theta = ops.maximum(tangent + weight[:, :, part] * (theta - tangent), dim=0)  # (B, k, h, W)
        ramp = (1.0 - dist2[:, :, part] / (radius * radius)) / falloff  # (C, B, k, h, W)
        clamped = ops.clamp(ramp, 0.0, 1.0)
        atten = ops.minimum(clamped, dim=0)  # (B, k, h, W)
        # The running horizon before and after each step (the paper's loop over steps, as
        # one running minimum); a step adds W(r) (g(before) - g(after)).
        running = ops.cummin(torch.cat((horizons[i], theta), dim=1), dim=1)  # (B, k + 1, h, W)
        before, after = running[:, :-1], running[:, 1:]
        if cosine:
            gain = arc_integral(before, n_side) - arc_integral(after, n_side)
        else:
            gain = torch.cos(after) - torch.cos(before)
        sides.append(((atten * gain).sum(dim=1, keepdim=True), running[:, -1:], theta, atten, ramp, clamped))
    return sides


def horizon_sides(parts: tuple[Tensor, Tensor, Tensor], weight: Tensor, direction: Tensor, view: Tensor,
                  normal_angle: Tensor, horizons: tuple[Tensor, Tensor], radius: Tensor,
                  falloff: float | Tensor, cosine: bool, ops: Ops) -> tuple[tuple[Tensor, Tensor], ...]:
    """:func:`horizon_sides_graph`'s values; where autograd records the soft mode, through
    the recomputing :class:`torch.autograd.Function` (same arguments and results)."""
    args = (parts, weight, direction, view, normal_angle, horizons, radius, falloff, cosine, ops)
    if not recomputes(ops, *parts, weight, direction, view, normal_angle, *horizons, radius, falloff):
        return horizon_sides_graph(*args)
    occ_pos, occ_neg, h_pos, h_neg = _HorizonSides.apply(*parts, weight, direction, view, normal_angle, *horizons,
                                                         radius, falloff, cosine, ops)
    return (occ_pos, occ_neg), (h_pos, h_neg)


class _HorizonSides(torch.autograd.Function):
    """:func:`horizon_sides`: forward as :func:`horizon_sides_graph` without a graph, keeping
    the taps' attenuations and the candidates' attenuation slopes; backward by
    recomputation (see the module). Soft mode, a temperature without gradient."""

    @staticmethod
    def forward(ctx, dx, dy, dz, weight, direction, view, normal_angle, h_pos, h_neg, radius, falloff, cosine, ops):
        sides = _sides((dx, dy, dz), weight, direction, view, normal_angle, (h_pos, h_neg), radius, falloff,
                       cosine, ops)
        tau = ops.temperature
        atten = torch.stack([side[3] for side in sides], dim=1)  # (B, 2, k, h, W)
        # d atten / d ramp_c, (C, B, 2, k, h, W): the soft minimum's weight softmax(-a / tau)_c
        # (as autograd forms it, from the log-sum-exp of the same operand) times the soft
        # clamp's slope sigmoid(y / tau) - sigmoid((y - 1) / tau)
        slope = torch.stack([side[5] for side in sides], dim=2).neg_().div_(tau)  # -a_c / tau
        slope = slope.sub_(torch.logsumexp(slope, dim=0)).exp_()
        ramp = torch.stack([side[4] for side in sides], dim=2)
        slope.mul_(softplus_slope(ramp / tau).sub_(softplus_slope(ramp.sub_(1.0).div_(tau))))
        tensor_falloff = isinstance(falloff, Tensor)
        ctx.save_for_backward(dx, dy, dz, weight, direction, view, normal_angle, h_pos, h_neg, radius, atten, slope,
                              *((falloff,) if tensor_falloff else ()))
        ctx.falloff = None if tensor_falloff else falloff
        ctx.cosine, ctx.tau = cosine, tau
        (occ_pos, out_pos), (occ_neg, out_neg) = (side[:2] for side in sides)
        return occ_pos, occ_neg, out_pos, out_neg

    @staticmethod
    def backward(ctx, g_occ_pos, g_occ_neg, g_out_pos, g_out_neg):
        first_order_only("hbao's horizon search")
        (dx, dy, dz, weight, direction, view, normal_angle, h_pos, h_neg, radius, atten, slope,
         *rest) = ctx.saved_tensors
        falloff = rest[0] if rest else ctx.falloff
        grads = _soft_backward((dx, dy, dz), weight, direction, view, normal_angle, (h_pos, h_neg), radius, falloff,
                               ctx.cosine, ctx.tau, (atten, slope), (g_occ_pos, g_occ_neg),
                               (g_out_pos, g_out_neg), ctx.needs_input_grad)
        return (*grads, None, None)


def _per_component(grad: Tensor, parts: tuple[Tensor, Tensor, Tensor]) -> Tensor:
    """``(B, 3, h, W)``: the gradient of a unit vector ``u`` of the slice from that of the
    projections ``delta . u``, ``grad`` and ``parts`` ``(C, B, 2, k, h, W)``."""
    return torch.cat([(grad * p).sum(dim=(0, 2, 3)).unsqueeze(1) for p in parts], dim=1)


def _soft_backward(parts, weight, direction, view, normal_angle, horizons, radius, falloff, cosine, tau, kept,
                   grad_occlusion, grad_horizons, want):
    """The gradients of :func:`horizon_sides_graph` in soft mode with respect to ``parts``
    (three), ``weight``, ``direction``, ``view``, ``normal_angle``, the two ``horizons``,
    ``radius`` and ``falloff`` (None where ``want``, the Function's ``needs_input_grad``,
    is False), both sides at once: the taps split into ``(C, B, 2, k, h, W)`` by a view.
    ``kept``: the forward's attenuations ``(B, 2, k, h, W)`` and attenuation slopes
    ``(C, B, 2, k, h, W)`` (:class:`_HorizonSides`)."""
    atten, slope = kept
    k = weight.shape[2] // 2
    px, py, pz, w = (t.unflatten(2, (2, k)) for t in (*parts, weight))  # (C, B, 2, k, h, W)
    d = [direction[:, i:i + 1].unsqueeze(1) for i in range(3)]  # (B, 1, 1, h, W) each
    v = [view[:, i:i + 1].unsqueeze(1) for i in range(3)]
    signs = torch.tensor(_SIGNS, dtype=w.dtype, device=w.device).view(2, 1, 1, 1)
    n_side = signs * normal_angle.unsqueeze(1)  # (B, 2, 1, h, W)
    tangent = n_side + 0.5 * math.pi
    r, f = per_side(radius), per_side(falloff)
    # The candidates' angles again, the taps' (their soft maximum) and its softmax weights,
    # formed as the forward and autograd form them:
    along_d = dot_view((px, py, pz), d)  # (C, B, 2, k, h, W)
    along_v = dot_view((px, py, pz), v)
    abs_d = along_d.abs()
    diff = torch.atan2(abs_d, along_v).sub_(tangent)  # theta_c - t
    scaled = (tangent + w * diff).div_(tau)  # x_c / tau
    lse = torch.logsumexp(scaled, dim=0)  # (B, 2, k, h, W)
    theta = tau * lse
    share = scaled.sub_(lse).exp_()  # softmax(x / tau)_c
    # The running horizon R_0 .. R_k again (small tensors) and the arcs' slopes there:
    running = [torch.stack(horizons, dim=1)]  # (B, 2, 1, h, W) each
    for j in range(k):
        running.append(-tau * torch.logaddexp(-running[-1] / tau, -theta[:, :, j:j + 1] / tau))
    run = torch.cat(running, dim=2)  # (B, 2, k + 1, h, W)
    before = run[:, :, :-1]
    if cosine:
        sin_n, cos_n = torch.sin(n_side), torch.cos(n_side)
        inner = 2.0 * run - n_side
        sin_inner = torch.sin(inner)
        slope_g = (sin_n + sin_inner) * 0.5  # g'(R), (B, 2, k + 1, h, W)
        g = (cos_n + 2.0 * run * sin_n - torch.cos(inner)) * 0.25
        slope_n = (2.0 * run * cos_n - sin_n - sin_inner) * 0.25  # dg/dn_s
    else:
        slope_g, g = torch.sin(run), -torch.cos(run)
    # The occlusion sum: d/da_j and, telescoped, d/dR_m.
    grad_occ = torch.stack(grad_occlusion, dim=1)  # (B, 2, 1, h, W)
    zero = torch.zeros_like(atten[:, :, :1])
    step = torch.cat((atten, zero), dim=2) - torch.cat((zero, atten), dim=2)  # a_{m+1} - a_m, (B, 2, k + 1, h, W)
    grad_atten = grad_occ * (g[:, :, :-1] - g[:, :, 1:])  # (B, 2, k, h, W)
    grad_run = grad_occ * slope_g * step  # (B, 2, k + 1, h, W)
    grad_n_side = (grad_occ * (slope_n * step).sum(dim=2, keepdim=True)) if cosine else None  # (B, 2, 1, h, W)
    grad_run[:, :, -1:] += torch.stack(grad_horizons, dim=1)
    # The running minimum, from the last step back:
    keep = torch.sigmoid((theta - before) / tau)  # dR_j / dR_{j-1}, (B, 2, k, h, W)
    take = torch.sigmoid((before - theta) / tau)  # dR_j / dtheta_j
    grad_theta = torch.empty_like(theta)
    carry = grad_run[:, :, k]
    for j in range(k - 1, -1, -1):
        grad_theta[:, :, j] = carry * take[:, :, j]
        carry = grad_run[:, :, j] + carry * keep[:, :, j]
    grad_h_pos, grad_h_neg = carry.unsqueeze(1).unbind(2)  # (B, 1, h, W) each: d/dR_0
    # The maximum over candidates, the pull to the tangent and atan2:
    grad_x = share.mul_(grad_theta)  # d/dx_c
    grad_w = grad_x * diff if want[3] else None
    del diff
    pulled = grad_x.mul_(w)  # d/dtheta_c
    grad_tangent = (grad_theta - pulled.sum(dim=0)).sum(dim=2, keepdim=True)  # (B, 2, 1, h, W): sum_c s_c = 1
    grad_angle = pulled.div_(torch.addcmul(abs_d * abs_d, along_v, along_v))  # d/dtheta_c / (p^2 + q^2)
    grad_d = grad_angle * along_v * torch.sign(along_d)  # (C, B, 2, k, h, W)
    grad_v = grad_angle.mul_(abs_d).neg_()
    del abs_d, along_d, along_v
    # The attenuation: d/d|delta|^2 through the kept slopes of the ramp.
    grad_ramp = slope * grad_atten  # (C, B, 2, k, h, W)
    grad_dist2 = grad_ramp / (-(r * r) * f)
    dist2 = squared_length(px, py, pz) if want[9] or want[10] else None
    grad_radius = fit_side((grad_dist2 * dist2).mul_(-2.0 / r), radius) if want[9] else None
    grad_falloff = fit_side(grad_ramp.mul_((1.0 - dist2 / (r * r)) / f).div_(-f), falloff) if want[10] else None
    # The offsets: through both projections and the squared length.
    grad_parts = []
    for i, p in enumerate((px, py, pz)):
        if want[i]:
            g_p = torch.addcmul(torch.addcmul(grad_d * d[i], grad_v, v[i]), grad_dist2, p, value=2.0)
            grad_parts.append(g_p.flatten(2, 3))
        else:
            grad_parts.append(None)
    grad_direction = _per_component(grad_d, (px, py, pz)) if want[4] else None
    grad_view = _per_component(grad_v, (px, py, pz)) if want[5] else None
    grad_n = grad_tangent if grad_n_side is None else grad_tangent + grad_n_side
    grad_normal = (signs * grad_n).sum(dim=1) if want[6] else None  # (B, 1, h, W)
    return (*grad_parts, grad_w.flatten(2, 3) if grad_w is not None else None, grad_direction, grad_view,
            grad_normal, grad_h_pos if want[7] else None, grad_h_neg if want[8] else None, grad_radius,
            grad_falloff)
