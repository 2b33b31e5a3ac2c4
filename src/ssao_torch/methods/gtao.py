"""Ground-truth-based ambient occlusion, GTAO (Jimenez, Wu, Pesce, Jarabo 2016,
"Practical Realtime Strategies for Accurate Indirect Occlusion"), in XeGTAO's structure
(Strugar, McCalla 2021).

The paper's Algorithm 1, per pixel, read top to bottom (slice machinery in
:mod:`ssao_torch.methods.slices` and :mod:`ssao_torch.methods.taps`):

1. for each of the ``slices`` slices (lines 5-6: a rotation ``psi`` about the view vector
   ``v``, jittered per pixel), build the slice direction ``d`` and project the normal into
   the slice: length ``|pn|``, signed angle ``n`` from ``v`` (lines 8-15);
2. march ``steps`` taps along the slice's screen line on both sides (lines 17-24); each tap's
   horizon is the cosine of the angle from ``v`` of the offset to the tap's surface point;
   a tap's falloff weight (``falloff``, 1 near the point, 0 at ``radius``) pulls its cosine
   towards that of the hemisphere's edge ``n +- pi/2`` ("bounding the sampling area",
   sec. 4.3; XeGTAO's ``lerp(lowHorizonCos, shc, weight)``);
3. each side's horizon is the tap closest to ``v`` (the largest cosine), at least the
   hemisphere's edge (line 27; ``ops.maximum``, smooth in soft mode), turned into an angle
   by one ``acos`` per side;
4. the cosine-weighted visible arc between the two horizons has a closed form (eq. 10).

Departures from the paper and from XeGTAO, with reasons:

* the estimate is ``1 - mean over slices of |pn| * (occluded arcs)`` rather than the mean
  of ``|pn| * (visible arc)``: both have the same expectation (an open hemisphere
  integrates to exactly 1 over the slice rotations), but the first is exactly 1 on an
  unoccluded plane at any slice count and has less variance;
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
* by default no depth MIP pyramid (taps read full resolution); ``mip=True`` reads far taps
  from XeGTAO's prefiltered depth levels (:mod:`ssao_torch.methods.depth_mip`). The slice
  and screen-edge departures are those of :mod:`ssao_torch.methods.slices`.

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
from .. import native
from ..ops import Ops
from ..settings import setting
from .common import DENOISE_RANGE
from ..settings import is_plain, setting_tensors
from .bands import over_bands, over_slice, slice_indices
from .falloff import tap_weight
from .gtao_native import applies, native_visibility
from .gtao_sides import candidates, horizon_cosines, running_max
from .recompute import recomputes
from .horizon import QUALITY_PRESETS, HorizonSettings
from .occluders import occluder_in_ball
from .slices import Slice, slices
from .taps import dot_view, recorded, slice_taps, step_jitter, tap_image, tap_source

__all__ = ["GTAOSettings", "gtao_visibility", "gtao_visibility_and_bent_normals"]

_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class GTAOSettings(HorizonSettings):
    """Settings of method ``"gtao"`` (plus :class:`~ssao_torch.methods.horizon.HorizonSettings`).

    Attributes:
        thin_occluder_compensation: XeGTAO's thickness heuristic ``c`` in [0, 1): the
            view-direction component of a tap's offset counts ``1 + c`` times in its
            falloff distance; in [0, 1], 0 = off (default, XeGTAO's default too). Learnable.
        solid_behind: False (default, the paper's and XeGTAO's rule): a tap is its surface
            point, ignored beyond ``radius``. True: a tap is everything behind its surface
            point along its eye ray, the solid of the infinite-thickness screen-space
            reference (:func:`ssao_torch.truth.reference.height_field_ao`); its horizon point is
            where that ray enters the ball of ``radius``, and its falloff distance the ray's
            distance to the point, so ``"gtao"`` converges to that reference, but it scores
            lower against the ray tracer (the solid behind a thin pole darkens the wall
            behind it; ``python benchmarks/gtao_solid_behind.py``, docs/TUNING.md), hence
            the default.

        quality: as in :class:`~ssao_torch.methods.horizon.HorizonSettings`: default
            ``"accurate"`` (8 slices x 8 steps per side).
        nearest_texel: as in :class:`~ssao_torch.methods.horizon.HorizonSettings`, but
            default False (the second candidate per tap costs more than it gains here).
        denoise: as in :class:`~ssao_torch.methods.horizon.HorizonSettings`: default 2.

    Defaults: by the rule of docs/TUNING.md (``python -m benchmarks.tuning``): among the
    points whose low-frequency noise stays below the report's blotch threshold, the cheapest
    within 0.5 dB of the best. One slice per pixel (``quality="fast"``, 1 x 4) is several
    times cheaper but leaves blotches after the blur, which the threshold excludes; it
    remains the choice where speed matters more than the picture (a training loss on large
    batches).
    The other shared defaults (``falloff`` 0, ``sample_power`` 1, ``search_scale`` 1) were
    chosen on the built-in scenes against the ray-traced reference (docs/TUNING.md).
    """

    quality: str = setting("accurate", kind=str, choices=tuple(QUALITY_PRESETS), doc="(slices, steps) preset")
    nearest_texel: bool = setting(False, kind=bool, doc="also read each tap's nearest texel")
    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    thin_occluder_compensation: float | Tensor = setting(0.0, kind=float, range=(0.0, 1.0), learnable=True,
                                                         doc="XeGTAO's thickness heuristic")
    solid_behind: bool = setting(False, kind=bool, doc="a tap is the solid behind its surface point")

    def __post_init__(self) -> None:
        super().__post_init__()
        c = self.thin_occluder_compensation
        if self.solid_behind and (isinstance(c, Tensor) or c != 0.0):  # a rule across two fields
            raise ValueError(f"thin_occluder_compensation must be 0 with solid_behind=True, got {c}")


def _moment_d(h: Tensor, n: Tensor) -> Tensor:
    """Antiderivative of ``sin(t)^2 cos(t - n)``: the ``d`` component of a visible arc."""
    s, c = torch.sin(h), torch.cos(h)
    return torch.cos(n) * s ** 3 / 3.0 + torch.sin(n) * (c ** 3 / 3.0 - c)


def _moment_v(h: Tensor, n: Tensor) -> Tensor:
    """Antiderivative of ``sin(t) cos(t) cos(t - n)``: the ``v`` component of a visible arc."""
    s, c = torch.sin(h), torch.cos(h)
    return -torch.cos(n) * c ** 3 / 3.0 + torch.sin(n) * s ** 3 / 3.0


def _occluded_arcs(h_pos: Tensor, h_neg: Tensor, n: Tensor, sin_n: Tensor) -> Tensor:
    """Eq. 10 for the occluded arcs ``[h_pos, n + pi/2]`` and ``[n - pi/2, h_neg]`` of a slice.

    With ``A(h) = (cos n + 2 h sin n - cos(2 h - n)) / 4``
    (:func:`~ssao_torch.methods.slice_integrals.arc_integral`), the sum ``A(n + pi/2) - A(h_pos) +
    A(n - pi/2) - A(h_neg)`` simplifies (``cos(2 (n +- pi/2) - n) = -cos n``) to
    ``(2 sin n (2 n - h_pos - h_neg) + 2 cos n + cos(2 h_pos - n) + cos(2 h_neg - n)) / 4``:
    one ``cos n`` instead of four ``cos n, sin n`` pairs (tested against the quadrature of
    the slow reference).

    Args:
        h_pos, h_neg, n, sin_n: ``(B, 1, h, W)`` horizons, normal angle and its sine.
    """
    two_n = 2.0 * n
    return (2.0 * sin_n * (two_n - h_pos - h_neg) + 2.0 * torch.cos(n)
            + torch.cos(2.0 * h_pos - n) + torch.cos(2.0 * h_neg - n)) * 0.25


def _gtao_slice(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops, bent: bool, image: Tensor,
                jitter: Tensor, s: int | Tensor, sl: Slice) -> tuple[Tensor, Tensor | None]:
    """One slice's occluded arcs weighted by ``|pn|`` ``(B, 1, h, W)`` (and, if ``bent``, its
    visible minus open first moment ``(B, 3, h, W)``); ``image``: :func:`tap_image` of the
    frame, ``jitter``: :func:`step_jitter` of the slice's rows."""
    c = settings.thin_occluder_compensation
    n = sl.normal_angle  # (B, 1, h, W)
    # Horizons as cosines of their angle from v (XeGTAO's form): they start at the edges,
    # cos(n + pi/2) = -sin n and cos(n - pi/2) = sin n, and rise towards v (cosine 1).
    sin_n = torch.sin(n)
    edge_pos, edge_neg = -sin_n, sin_n  # (B, 1, h, W)
    c_pos, c_neg = edge_pos, edge_neg
    vx, vy, vz = (c.unsqueeze(1) for c in sl.view.unbind(1))  # (B, 1, h, W) each
    # The default taps in soft mode under autograd: the same search with a recomputing backward.
    default_taps = not settings.solid_behind and is_plain(c, 0.0)
    for taps in slice_taps(frame, sl, s, radius, settings.sampling, ops, image, jitter):
        if default_taps and recomputes(ops, *taps.parts, taps.weight, sl.view, c_pos, c_neg, edge_pos, radius,
                                             settings.falloff):
            c_pos, c_neg = horizon_cosines(taps.parts, taps.weight, sl.view, (c_pos, c_neg), (edge_pos, edge_neg),
                                           radius.view(-1, 1, 1, 1), settings.falloff, ops)
            continue
        dx, dy, dz = taps.parts  # (C, B, T, h, W) each
        dist2 = taps.dist2
        if settings.solid_behind:
            # The ray behind the tap's surface: its first point in the ball is the horizon point.
            span = occluder_in_ball(sl, taps, radius, ops, None)
            along, distance = span.front_v, span.near
            cosine = along * torch.rsqrt(span.front_dist2.clamp_min(1e-30))  # (C, B, T, h, W)
        else:
            along = dot_view(taps.parts, (vx, vy, vz))  # (C, B, T, h, W): offset . v
            if isinstance(c, Tensor) or c != 0.0:
                # |delta + c (delta . v) v|^2 = |delta|^2 + (2 c + c^2) (delta . v)^2
                distance = torch.sqrt(dist2 + (2.0 * c + c * c) * along * along)
                cosine = along * torch.rsqrt(dist2)  # (C, B, T, h, W): cosine of the tap's angle from v
            else:
                distance = torch.sqrt(dist2)  # (C, B, T, h, W), > 0 (slice_taps moves a tap off the point)
                cosine = along / distance if recorded(along) else along.div_(distance)
        weight = tap_weight(taps, distance, radius, settings.falloff, ops)  # (C, B, T, h, W)
        k = taps.half
        # A tap's cosine pulled towards the hemisphere's edge by its weight; of its
        # candidates the one further from v (occluding less, the smaller cosine).
        # Both sides at once, the taps split into (side, step) by a view: halves taken by
        # indexing would each cost the backward pass a zeroed buffer of all the taps.
        edges = torch.stack((edge_pos, edge_neg), dim=1)  # (B, 2, 1, h, W)
        sides = torch.lerp(edges, cosine.unflatten(2, (2, k)), weight.unflatten(2, (2, k)))  # (C, B, 2, k, h, W)
        pos, neg = candidates(sides, ops).unbind(1)  # (B, k, h, W) each
        # Algorithm 1, lines 17-27: the horizon closest to v on each side.
        c_pos, c_neg = running_max(c_pos, pos, ops), running_max(c_neg, neg, ops)
    # Back to angles, signed by side. The smooth maximum may pass 1: min(c, 1) = 1 - relu(1 - c)
    # keeps it below smoothly (exactly c in hard mode); the clamp only guards acos' domain.
    lim = 1.0 - 16.0 * torch.finfo(c_pos.dtype).eps
    c_pos, c_neg = (1.0 - ops.relu(1.0 - c) for c in (c_pos, c_neg))
    h_pos = torch.acos(c_pos.clamp(-lim, lim))  # (B, 1, h, W) in [0, n + pi/2]
    h_neg = -torch.acos(c_neg.clamp(-lim, lim))  # in [n - pi/2, 0]
    # Eq. 10: the occluded arcs between each horizon and the hemisphere's edge.
    occluded = sl.normal_length * _occluded_arcs(h_pos, h_neg, n, sin_n)  # (B, 1, h, W)
    if not bent:
        return occluded, None
    # Visible minus open first moments (d and v components) of the slice.
    top, bottom = n + _HALF_PI, n - _HALF_PI  # the hemisphere's edges on the + and - sides
    md = _moment_d(h_pos, n) - _moment_d(top, n) + _moment_d(h_neg, n) - _moment_d(bottom, n)
    mv = _moment_v(h_pos, n) - _moment_v(top, n) + _moment_v(h_neg, n) - _moment_v(bottom, n)
    return occluded, sl.normal_length * (md * sl.direction + mv * sl.view)


def _gtao(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops, bent: bool,
          image: Tensor, rows: tuple[int, int]) -> tuple[Tensor, ...]:
    """Visibility ``(B, 1, h, W)`` (and bent normals ``(B, 3, h, W)`` if ``bent``) of output
    rows ``rows``; ``image``: :func:`tap_image` of the frame."""
    jitter = step_jitter(frame, settings.sampling, rows)  # (1, h, W)
    r0, r1 = rows
    occlusion = torch.zeros_like(frame.depth[:, :, r0:r1])  # (B, 1, h, W)
    moment = torch.zeros_like(frame.points[:, :, r0:r1]) if bent else None  # (B, 3, h, W)
    indices = slice_indices(settings.slice_count, frame.depth)
    args = (frame, radius, settings, ops, bent, image, jitter)
    for s, sl in slices(frame, radius, settings.sampling, ops, rows):
        occluded, slice_moment = over_slice(_gtao_slice, args, s, sl, indices)
        occlusion = occlusion + occluded
        if moment is not None:
            moment = moment + slice_moment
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
    image = tap_source(tap_image(frame), radius, settings.sampling)  # (B, 2, H, W), or its MIP atlas
    return over_bands(frame, radius, settings.sampling, ops, _gtao, (frame, radius, settings, ops, bent, image),
                      tensors=setting_tensors(settings), image=image)


def gtao_visibility(frame: Frame, radius: Tensor, settings: GTAOSettings, ops: Ops) -> Tensor:
    """Method ``"gtao"``: visibility from slice horizons (Jimenez et al. 2016).

    Args:
        frame: the validated views; radius: ``(B,)`` world radius (scene units);
        settings: :class:`GTAOSettings`; ops: the operator set.

    Returns:
        ``(B, 1, H, W)`` visibility (background not yet set to 1; clamped by the caller).

    A call without a gradient (hard mode, or soft mode without straight-through) runs the
    fused native kernel (:mod:`~ssao_torch.methods.gtao_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).
    """
    if native.wanted() and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, radius, settings, ops)
        if vis is not None:
            return vis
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
