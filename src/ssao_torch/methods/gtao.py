"""Ground-truth-based ambient occlusion, GTAO (Jimenez, Wu, Pesce, Jarabo 2016,
"Practical Realtime Strategies for Accurate Indirect Occlusion"), in XeGTAO's structure
(Strugar, McCalla 2021).

The paper's Algorithm 1, per pixel, read top to bottom (slice machinery in
:mod:`ssao_torch.methods.horizon`):

1. for each of the ``slices`` slices (lines 5-6: a rotation ``psi`` about the view vector
   ``v``, jittered per pixel), build the slice direction ``d`` and project the normal into
   the slice: length ``|pn|``, signed angle ``n`` from ``v`` (lines 8-15);
2. march ``steps`` taps along the slice's screen line on both sides (lines 17-24); each tap's
   horizon angle ``theta`` is the angle from ``v`` of the offset to the tap's surface point;
   a tap's falloff weight (``falloff``, 1 near the point, 0 at ``radius``) pulls its angle
   towards the hemisphere's edge ``n +- pi/2`` ("bounding the sampling area", sec. 4.3);
3. each side's horizon is the tap angle closest to ``v``, clamped to the hemisphere around
   the normal (line 27; ``ops.minimum``/``ops.maximum``, smooth in soft mode);
4. the cosine-weighted visible arc between the two horizons has a closed form (eq. 10).

Departures from the paper and from XeGTAO, with reasons:

* the estimate is ``1 - mean over slices of |pn| * (occluded arcs)`` rather than the mean
  of ``|pn| * (visible arc)``: both have the same expectation (an open hemisphere
  integrates to exactly 1 over the slice rotations), but the first is exactly 1 on an
  unoccluded plane at any slice count and has less variance;
* a tap's falloff blends its *angle* towards the hemisphere's edge (XeGTAO blends cosines,
  "more correct but too expensive" in its comments);
* XeGTAO's fudges are left out: the fade for small screen radii, the blend of ``|pn|``
  towards 1, the final power 2.2 (the reference is the physical quantity); ``intensity``
  scales the occlusion instead;
* a tap is its surface point (the paper's rule), not the solid behind it that the
  infinite-thickness screen-space reference sees: that solid reaching into the ball from
  a surface point beyond it (a ridge in front of a crease, a pole before a wall) is
  missed; ``solid_behind=True`` counts it and converges to that reference, at a lower
  score against the ray tracer (see the setting);
* the optional thickness heuristic is XeGTAO's ("thin occluder compensation"): the
  component of a tap's offset along ``v`` counts ``1 + c`` times in its falloff distance,
  so taps far in front of or behind the point fade sooner; off by default (the
  infinite-thickness model is what the screen-space reference computes);
* no depth MIP pyramid (taps read full resolution); the slice and screen-edge departures
  are those of :mod:`ssao_torch.methods.horizon`.

Bent normals (the cosine-weighted mean unoccluded direction, the paper's sec. 5) come from
the closed-form first moments of the visible arcs, with the same control variate: the
bent normal of an unoccluded plane is exactly its normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..frame import Frame
from ..ops import Ops
from .horizon import (
    HorizonSettings,
    check_range,
    arc_integral,
    dot3,
    falloff_weight,
    horizon_angle,
    occluder_in_ball,
    over_bands,
    slice_taps,
    slices,
    step_jitter,
    tap_image,
)

__all__ = ["GTAOSettings", "gtao_visibility", "gtao_visibility_and_bent_normals"]

_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class GTAOSettings(HorizonSettings):
    """Settings of method ``"gtao"`` (plus :class:`~ssao_torch.methods.horizon.HorizonSettings`).

    Attributes:
        thin_occluder_compensation: XeGTAO's thickness heuristic ``c`` in [0, 1): the
            view-direction component of a tap's offset counts ``1 + c`` times in its
            falloff distance; 0 = off (default, XeGTAO's default too). Learnable.
        solid_behind: False (default, the paper's and XeGTAO's rule): a tap is its surface
            point, ignored beyond ``radius``. True: a tap is everything behind its surface
            point along its eye ray, the solid of the infinite-thickness screen-space
            reference (:func:`ssao_torch.reference.height_field_ao`); its horizon point is
            where that ray enters the ball of ``radius``, and its falloff distance the ray's
            distance to the point, so ``"gtao"`` converges to that reference. Measured
            (``python benchmarks/gtao_solid_behind.py``): True is within 0.82 dB of that
            reference on every built-in and held-out scene, but scores 20.8 / 21.2 dB mean
            against the ray tracer (built-in / held-out) where False scores 24.9 / 25.3
            (both without denoise; the solid behind a thin pole darkens the wall behind
            it), hence the default.

    The shared defaults (quality ``"accurate"`` = 8 slices x 8 steps, ``falloff`` 0,
    ``sample_power`` 1, ``search_scale`` 1) were chosen on the seven built-in scenes at
    96 x 128 pixels against the ray-traced reference (mean PSNR 23.5 dB; each field's
    documentation gives the alternatives tried), few enough choices not to fit the scenes.
    """

    thin_occluder_compensation: float | Tensor = 0.0
    solid_behind: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("thin_occluder_compensation", self.thin_occluder_compensation, 0.0, 1.0)
        if not isinstance(self.solid_behind, bool):
            raise TypeError(f"solid_behind must be a bool, got {type(self.solid_behind).__name__}")
        c = self.thin_occluder_compensation
        if self.solid_behind and (isinstance(c, Tensor) or c != 0.0):
            raise ValueError(f"thin_occluder_compensation must be 0 with solid_behind=True, got {c}")


def _moment_d(h: Tensor, n: Tensor) -> Tensor:
    """Antiderivative of ``sin(t)^2 cos(t - n)``: the ``d`` component of a visible arc."""
    s, c = torch.sin(h), torch.cos(h)
    return torch.cos(n) * s ** 3 / 3.0 + torch.sin(n) * (c ** 3 / 3.0 - c)


def _moment_v(h: Tensor, n: Tensor) -> Tensor:
    """Antiderivative of ``sin(t) cos(t) cos(t - n)``: the ``v`` component of a visible arc."""
    s, c = torch.sin(h), torch.cos(h)
    return -torch.cos(n) * c ** 3 / 3.0 + torch.sin(n) * s ** 3 / 3.0


def _gtao(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops, bent: bool,
          image: Tensor, rows: tuple[int, int]) -> tuple[Tensor, ...]:
    """Visibility ``(B, 1, h, W)`` (and bent normals ``(B, 3, h, W)`` if ``bent``) of output
    rows ``rows``; ``image``: :func:`tap_image` of the frame."""
    jitter = step_jitter(frame, settings, rows)  # (1, h, W)
    c = settings.thin_occluder_compensation
    r0, r1 = rows
    occlusion = torch.zeros_like(frame.depth[:, :, r0:r1])  # (B, 1, h, W)
    moment = torch.zeros_like(frame.points[:, :, r0:r1]) if bent else None  # (B, 3, h, W)
    for s, sl in slices(frame, radius, settings, ops, rows):
        n = sl.normal_angle  # (B, 1, h, W)
        top, bottom = n + _HALF_PI, n - _HALF_PI  # hemisphere edges on the + and - sides
        h_pos, h_neg = top, bottom  # (B, 1, h, W) horizons, start at the edges
        for taps in slice_taps(frame, sl, s, radius, settings, ops, image, jitter):
            delta = taps.delta  # (2, B, T, 3, h, W)
            if settings.solid_behind:
                # The ray behind the tap's surface: its first point in the ball is the horizon point.
                delta, _, distance = occluder_in_ball(frame, sl, delta, radius, ops, None)
            elif isinstance(c, Tensor) or c != 0.0:
                view = sl.view.unsqueeze(1)  # (B, 1, 3, h, W)
                delta_falloff = delta + c * dot3(delta, view).unsqueeze(-3) * view
                distance = torch.sqrt(dot3(delta_falloff, delta_falloff))  # (2, B, T, h, W)
            else:
                # |delta| > 0 (slice_taps moves a tap on the point itself away): sqrt has a gradient.
                distance = torch.sqrt(dot3(delta, delta))  # (2, B, T, h, W)
            weight = falloff_weight(distance, radius, settings, ops) * taps.weight  # (2, B, T, h, W)
            theta = horizon_angle(delta, sl, taps.side)  # (2, B, T, h, W)
            k = taps.half
            # A tap's angle pulled towards the hemisphere's edge by its weight; of its two
            # candidates the one further from v (occluding less).
            pos = ops.maximum(top + weight[:, :, :k] * (theta[:, :, :k] - top), dim=0)  # (B, k, h, W)
            neg = ops.minimum(bottom + weight[:, :, k:] * (theta[:, :, k:] - bottom), dim=0)  # (B, k, h, W)
            # Algorithm 1, lines 17-27: the horizon closest to v on each side.
            h_pos = ops.minimum(torch.cat((h_pos, pos), dim=1), dim=1).unsqueeze(1)
            h_neg = ops.maximum(torch.cat((h_neg, neg), dim=1), dim=1).unsqueeze(1)
        # Eq. 10: the occluded arcs between each horizon and the hemisphere's edge.
        occluded = (arc_integral(top, n) - arc_integral(h_pos, n)) + (arc_integral(bottom, n) - arc_integral(h_neg, n))
        occlusion = occlusion + sl.normal_length * occluded
        if moment is not None:
            # Visible minus open first moments (d and v components) of the slice.
            md = _moment_d(h_pos, n) - _moment_d(top, n) + _moment_d(h_neg, n) - _moment_d(bottom, n)
            mv = _moment_v(h_pos, n) - _moment_v(top, n) + _moment_v(h_neg, n) - _moment_v(bottom, n)
            moment = moment + sl.normal_length * (md * sl.direction + mv * sl.view)
    count = settings.slice_count
    vis = 1.0 - settings.intensity * occlusion / count  # (B, 1, h, W)
    if moment is None:
        return (vis,)
    # The open hemisphere's mean cosine-weighted direction is (2/3) N (over all slices).
    bent_normal = (2.0 / 3.0) * frame.normals[:, :, r0:r1] + moment / count  # (B, 3, h, W)
    bent_normal = bent_normal * torch.rsqrt((bent_normal * bent_normal).sum(dim=1, keepdim=True).clamp_min(1e-30))
    return vis, bent_normal


def _gtao_bands(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops, bent: bool) -> tuple[Tensor, ...]:
    """:func:`_gtao` over the whole image, in bands of rows (:func:`over_bands`)."""
    image = tap_image(frame)  # (B, 4, H, W)
    return over_bands(frame, radius, settings, ops, lambda rows: _gtao(frame, radius, settings, ops, bent, image, rows))


def gtao_visibility(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops) -> Tensor:
    """Method ``"gtao"``: visibility from slice horizons (Jimenez et al. 2016).

    Args:
        frame: the validated views; radius: ``(B,)`` world radius (scene units);
        settings: :class:`GTAOSettings`; ops: the operator set.

    Returns:
        ``(B, 1, H, W)`` visibility (background not yet set to 1; clamped by the caller).
    """
    return _gtao_bands(frame, radius, settings, ops, bent=False)[0]


def gtao_visibility_and_bent_normals(frame: Frame, radius: Tensor, settings: GTAOSettings,
                                     ops: Ops) -> tuple[Tensor, Tensor]:
    """:func:`gtao_visibility` and the bent normals of the same horizons.

    The bent normal is the cosine-weighted mean unoccluded direction, normalised, in view
    space (Jimenez et al. 2016, sec. 5).

    Args:
        as :func:`gtao_visibility`.

    Returns:
        ``(B, 1, H, W)`` visibility and ``(B, 3, H, W)`` unit bent normals.
    """
    vis, bent = _gtao_bands(frame, radius, settings, ops, bent=True)
    return vis, bent
