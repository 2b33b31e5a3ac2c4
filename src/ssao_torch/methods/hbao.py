"""Horizon-based AO (L. Bavoil, M. Sainz, R. Dimitrov, 2008, "Image-Space Horizon-Based
Ambient Occlusion", SIGGRAPH talk and ShaderX7), with the HBAO+ per-sample form (NVIDIA,
2013, "HBAO+", GameWorks; L. Bavoil, 2014, "Deinterleaved Texturing for Cache-Efficient
Interleaved Sampling", whose sample shader it follows) as ``form="per_sample"``.

**Horizon form** (the paper), read top to bottom:

1. per pixel, ``directions`` slices through the view vector ``v`` (the paper's screen
   directions: a slice's screen line is a line through the pixel), rotated by per-pixel
   noise; each slice is marched on both of its sides, ``2 * directions`` paper directions;
2. along each side, ``steps`` taps out to the world radius ``R`` projected on screen; each
   reads the view-space point ``S``; its angle ``theta`` from ``v`` in the slice is the
   paper's elevation ``alpha = pi/2 - theta`` above the view plane;
3. the horizon starts at the tangent angle ``t`` (from the normal projected into the slice)
   raised by the angle ``bias``; each tap that rises above the running horizon adds
   ``W(r) (sin h_new - sin h_old)``, the paper's per-sample attenuation (section 3.2) with
   ``W(r) = 1 - r^2 / R^2``, ``r = |S - P|``;
4. occlusion is the mean over the directions; visibility
   ``= max(0, 1 - strength * occlusion) ^ power``.

**Per-sample form** (HBAO+): ``directions`` screen directions, ``steps`` taps each; every
tap adds ``max(0, n . v/|v| - bias) / (1 - bias) * W(r)``; occlusion is twice their mean
(the sample shader's ``1 - 2 AO``), then the same visibility as above.

Which quantity it estimates, and departures, each with its reason:

* ``weighting="uniform"`` is the paper's ``sin h - sin t``: occluded *solid angle* in slices
  about ``v``. The project's reference is *cosine-weighted* visibility about the normal;
  ``weighting="cosine"`` (the default) keeps the paper's horizon search and per-sample
  attenuation but measures each horizon increment with the cosine-weighted slice integral
  ``2 |pn| int cos(theta - n) |sin theta| dtheta`` of Jimenez et al. (2016, eq. 10;
  :func:`~ssao_torch.methods.slice_integrals.arc_integral`), which integrates to the reference's
  quantity over the slices. Measured on the built-in scenes, the uniform form is too dark.
* The slices, their screen directions and search radius and the taps (evenly spaced with a
  per-pixel jitter; each read bilinearly and at the nearest texel, HBAO+'s snapping, and the
  candidate that occludes less taken; off-screen and background taps pulled to the tangent,
  never occluding) come from :mod:`ssao_torch.methods.slices` and :mod:`ssao_torch.methods.taps`, shared with ``"gtao"`` and
  ``"bitmask"``. Slices are uniform about ``v`` in view space, the measure the slice
  integral needs; the paper spaces directions evenly on screen (the same at the image
  centre).
* ``falloff`` generalises the attenuation to ``W = clamp((1 - r^2/R^2) / falloff, 0, 1)``:
  ``falloff = 1`` is the paper's ``1 - r^2``; smaller values tend to the reference's binary
  "occluder within R" (a hard cut at ``r = R``).
* Like the paper, occluders are infinitely thick (the horizon hides everything below it):
  thin objects in front of a receiver darken it where rays would pass behind them.
* Per-sample form: taps are read at their exact (fractional) positions with bilinear
  filtering (differentiable in the radius), out to ``search * R_px``; a tap off screen is
  dropped (whether it is on screen depends on the pixel grid alone, so that mask is not a
  soft comparison); background taps read the far fill
  (:func:`ssao_torch.camera.fill_background`), far behind the receiver, and never occlude.

Soft mode: the running horizon is ``ops.minimum`` of angles (a log-sum-exp), the bias and
attenuation clamps are ``ops`` clamps; the temperature is in radians for the horizon form and
in units of the elevation sine for the per-sample form (both dimensionless); default 0.005.
Under autograd the horizon form's search over each chunk of taps is one
:func:`~ssao_torch.methods.hbao_sides.horizon_sides`: the same values, and a backward pass
that recomputes the search instead of keeping its graph (docs/BENCHMARKS.md, row 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import pixel_noise
from .. import native
from ..ops import Ops
from ..sampling import row_chunks, sample_offsets
from ..vec3 import dot3
from ..settings import setting, setting_tensors
from .common import COUNT_RANGE, DENOISE_RANGE, SEED_RANGE, CommonSettings
from .depth_mip import MipSettings
from .screen_taps import on_screen
from .shaping import safe_power
from .bands import over_bands, over_slice, slice_indices
from .hbao_native import applies, native_visibility
from .hbao_sides import horizon_sides
from .slices import Slice, SliceSampling, slices
from .taps import slice_taps, step_jitter, tap_image, tap_source

__all__ = ["HBAOSettings", "hbao_visibility", "FORMS", "WEIGHTINGS"]

#: ``"horizon"`` (Bavoil et al. 2008) or ``"per_sample"`` (HBAO+, NVIDIA 2013)
FORMS = ("horizon", "per_sample")
#: ``"cosine"`` (the reference's cosine-weighted visibility) or ``"uniform"`` (the paper's solid angle)
WEIGHTINGS = ("cosine", "uniform")

_EPS_DISTANCE = 1e-4  # guard of |v| in units of the radius (a tap on the pixel itself)
_PER_SAMPLE_FLOATS = 24  # floats per tap of one row band of the per-sample form (offsets, reads, products)


@dataclass(frozen=True)
class HBAOSettings(MipSettings):
    """Settings of method ``"hbao"`` (plus :class:`~ssao_torch.methods.depth_mip.MipSettings`:
    ``mip``, ``mip_levels``, ``mip_offset``, the horizon form only, and :class:`CommonSettings`).

    Attributes:
        form: ``"horizon"`` (the paper's horizon integral with per-sample attenuation) or
            ``"per_sample"`` (HBAO+'s sum over taps). Default ``"horizon"``: the paper.
        weighting: horizon form only: ``"cosine"`` (cosine-weighted slice integral: the
            reference's quantity) or ``"uniform"`` (the paper's ``sin h - sin t``, solid
            angle). Default ``"cosine"``, the quantity the project measures.
        directions: horizon form: slices, each marched on both sides (``2 * directions``
            paper directions); per-sample form: screen directions. An int in [1, 1024]. Default 4
            (8 paper directions, as in HBAO+'s ``NUM_DIRECTIONS = 8``).
        steps: taps per direction, an int in [1, 1024]. Default 8 (the paper uses 8 to 16,
            HBAO+ 4; on the built-in scenes more taps score lower: they find more thin
            occluders that the reference's rays pass behind; docs/TUNING.md).
        bias: the horizon form's angle bias in radians above the tangent plane (the paper's
            "angle bias"), the per-sample form's bias on ``n . v/|v|`` (HBAO+'s
            ``NDotVBias``); in [0, 0.999] (learnable). Default 0.0 (tuned: the scenes'
            reconstructed normals need none; the paper suggests up to 30 degrees for coarse
            tessellation, HBAO+ 0.1).
        falloff: attenuation ``W = clamp((1 - r^2/R^2) / falloff, 0, 1)``, in (0, 1]
            (learnable). 1 is the paper's ``1 - r^2``; default 0.1, tuned against the
            ray-traced reference on the built-in scenes (docs/TUNING.md): near the
            reference's hard cut at ``R``.
        strength: occlusion multiplier, unit-less, in [0, 100] (learnable). Default 1.0
            (the estimate itself).
        power: exponent on the visibility (HBAO+'s ``PowerExponent``), in (0, 100]
            (learnable). Default 1.0 (no contrast change).
        search: screen search radius in units of the radius projected at the pixel, in
            (0, 8] (points nearer the camera than the pixel project further out). Default 1.0.
        seed: seed of the per-pixel rotation and jitter noise, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, but default 2: the paper follows HBAO with a
            cross-bilateral blur of the AO (8 directions leave per-pixel noise; docs/TUNING.md).

    ``temperature`` (soft mode) is dimensionless: radians (horizon form) or the elevation
    sine (per-sample form); default 0.005. Each soft running minimum of two equal angles
    lowers the horizon by ``tau log 2``, so on a plane (every tap on the tangent) the
    default keeps the soft image within about 0.01 of the hard one; 0.02 would darken a
    plane by ~0.04.
    """

    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    form: str = setting("horizon", kind=str, choices=FORMS, doc="horizon integral or HBAO+ per-sample sum")
    weighting: str = setting("cosine", kind=str, choices=WEIGHTINGS, doc="slice measure of the horizon form")
    directions: int = setting(4, kind=int, range=COUNT_RANGE, doc="slices or screen directions")
    steps: int = setting(8, kind=int, range=COUNT_RANGE, doc="taps per direction")
    bias: float | Tensor = setting(0.0, kind=float, range=(0.0, 0.999), learnable=True,
                                   doc="angle bias (radians) or n.v bias")
    falloff: float | Tensor = setting(0.1, kind=float, range=(0.0, 1.0), open_low=True, learnable=True,
                                      doc="attenuation ramp, fraction of 1 - r^2/R^2")
    strength: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                       doc="occlusion multiplier")
    power: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), open_low=True, learnable=True,
                                    doc="visibility exponent")
    search: float = setting(1.0, kind=float, range=(0.0, 8.0), open_low=True,
                            doc="screen search radius, projected radii")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.005

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mip and self.form != "horizon":  # a rule across two fields: only the slices' taps read levels
            raise ValueError(f"mip=True needs form='horizon' (the per-sample taps read full resolution), got form={self.form!r}")


def _horizon_slice(frame: Frame, radius: Tensor, settings: HBAOSettings, ops: Ops, sampling: SliceSampling,
                   image: Tensor, jitter: Tensor, s: int | Tensor, sl: Slice) -> tuple[Tensor, Tensor]:
    """One slice's occlusion of the positive and of the negative side, ``(B, 1, h, W)`` each (:func:`_horizon_occlusion`);
    ``image``: :func:`tap_image` of the frame, ``jitter``: :func:`step_jitter` of the slice's rows."""
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    cosine = settings.weighting == "cosine"
    # (B, 1, h, W) each: the tangent plane's angle from v on each side, raised by the paper's angle bias
    horizons = tuple((sign * sl.normal_angle + 0.5 * math.pi) - settings.bias for sign in (1.0, -1.0))
    occ = (torch.zeros_like(sl.normal_angle), torch.zeros_like(sl.normal_angle))
    for taps in slice_taps(frame, sl, s, radius, sampling, ops, image, jitter):
        gains, horizons = horizon_sides(taps.parts, taps.weight, sl.direction, sl.view, sl.normal_angle, horizons,
                                        r, settings.falloff, cosine, ops)
        occ = tuple(total + gain for total, gain in zip(occ, gains))
    return tuple(2.0 * sl.normal_length * total if cosine else total for total in occ)


def _horizon_band(frame: Frame, radius: Tensor, settings: HBAOSettings, ops: Ops, sampling: SliceSampling,
                  image: Tensor, rows: tuple[int, int]) -> Tensor:
    """Occlusion ``(B, 1, h, W)`` of output rows ``rows`` (:func:`_horizon_occlusion`);
    ``image``: :func:`tap_image` of the frame."""
    jitter = step_jitter(frame, sampling, rows)  # (1, h, W)
    total = torch.zeros_like(frame.depth[:, :, rows[0]:rows[1]])  # (B, 1, h, W)
    indices = slice_indices(sampling.slice_count, frame.depth)
    for s, sl in slices(frame, radius, sampling, ops, rows):
        for side in over_slice(_horizon_slice, (frame, radius, settings, ops, sampling, image, jitter), s, sl, indices):
            total = total + side
    return total / (2 * settings.directions)


def _sampling(settings: HBAOSettings) -> SliceSampling:
    """The horizon form's slice layout, the paper's: evenly stratified taps (sample power 1),
    each read bilinearly and at its nearest texel (HBAO+'s snapping), the screen radius capped
    at half the image."""
    return SliceSampling(slice_count=settings.directions, step_count=settings.steps, search_scale=settings.search,
                         max_radius_fraction=0.5, seed=settings.seed, sample_power=1.0, nearest_texel=True,
                         mip=settings.mip, mip_levels=settings.mip_levels, mip_offset=settings.mip_offset)


def _horizon_occlusion(frame: Frame, radius: Tensor, settings: HBAOSettings, ops: Ops) -> Tensor:
    """The paper's horizon integral, in slices through the view vector (section 3).

    For each slice side, the running horizon angle ``theta_h`` (from the view vector ``v``,
    decreasing as it rises) starts at the tangent ``n_s + pi/2 - bias``; each tap that
    rises above it adds ``W(r) (g(theta_old) - g(theta_new))`` with ``g(theta) = -cos theta``
    (``sin h - sin t`` in the paper's elevations, ``weighting="uniform"``) or ``g`` the
    cosine-weighted arc ``2 |pn| int_0^theta cos(t - n_s) sin t dt``
    (:func:`~ssao_torch.methods.slice_integrals.arc_integral`, ``weighting="cosine"``).

    Returns:
        ``(B, 1, H, W)`` occlusion, the mean over the ``2 * directions`` slice sides.
    """
    sampling = _sampling(settings)
    image = tap_source(tap_image(frame), radius, sampling)  # (B, 2, H, W), or its MIP atlas
    return over_bands(frame, radius, sampling, ops, _horizon_band, (frame, radius, settings, ops, sampling, image),
                      tensors=setting_tensors(settings), image=image)


def _per_sample_occlusion(frame: Frame, radius: Tensor, settings: HBAOSettings, ops: Ops) -> Tensor:
    """HBAO+'s per-sample form: ``2 mean(clamp(n . v/|v| - bias) / (1 - bias) * W(r))``.

    ``directions`` evenly spaced screen directions rotated per pixel, ``steps`` taps each
    at ``(j + jitter) / steps * search * R_px`` pixels.

    Returns:
        ``(B, 1, H, W)`` occlusion.
    """
    b, _, h, w = frame.shape
    dtype, device = frame.depth.dtype, frame.depth.device
    nd, ns = settings.directions, settings.steps
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    r2 = r * r
    j = torch.arange(ns, dtype=dtype, device=device).view(1, ns, 1, 1)
    parts = []
    # Bands of rows, so that memory does not grow with taps x pixels (each band's taps read
    # the whole frame: the bands give the image's own values).
    for r0, r1 in row_chunks(h, b * ns * w * _PER_SAMPLE_FLOATS * frame.depth.element_size()):
        rows = (r0, r1)
        radius_px = r * frame.pixels_per_unit[:, :, r0:r1]  # (B, 1, h, W)
        rotation, jitter = pixel_noise(h, w, channels=2, seed=settings.seed, dtype=dtype, device=device,
                                       rows=rows)  # (h, W) each
        distance_px = (j + jitter) / ns * settings.search * radius_px  # (B, Ns, h, W)
        p = frame.points[:, :, r0:r1].unsqueeze(1)  # (B, 1, 3, h, W)
        n = frame.normals[:, :, r0:r1].unsqueeze(1)  # (B, 1, 3, h, W)
        total = torch.zeros_like(frame.depth[:, :, r0:r1])  # (B, 1, h, W)
        for d in range(nd):
            theta = 2.0 * math.pi * (d + rotation) / nd  # (h, W)
            direction = torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)  # (h, W, 2)
            offsets = distance_px.unsqueeze(-1) * direction  # (B, Ns, h, W, 2)
            inside = on_screen(offsets, h, w, rows).to(dtype)  # (B, Ns, h, W)
            v = sample_offsets(frame.points, offsets, rows=rows) - p  # (B, Ns, 3, h, W)
            vv = dot3(v, v)  # (B, Ns, h, W)
            sine = dot3(v, n) * torch.rsqrt(vv + (_EPS_DISTANCE ** 2) * r2)  # (B, Ns, h, W)
            atten = ops.clamp((1.0 - vv / r2) / settings.falloff, 0.0, 1.0)  # (B, Ns, h, W)
            per_tap = ops.relu((sine - settings.bias) / (1.0 - settings.bias)) * atten * inside
            total = total + 2.0 * per_tap.mean(dim=1, keepdim=True)  # HBAO+'s 1 - 2 AO
        parts.append(total / nd)
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)


def hbao_visibility(frame: Frame, radius: Tensor, settings: HBAOSettings, ops: Ops) -> Tensor:
    """Method ``"hbao"``: horizon-based AO (Bavoil et al. 2008) or HBAO+'s per-sample form.

    Args:
        frame: the validated views.
        radius: ``(B,)`` world radius in scene units (may require grad).
        settings: :class:`HBAOSettings`; ops: the operator set (temperature: radians for
            the horizon form, the elevation sine for the per-sample form).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    A hard call of the horizon form without a gradient runs the fused native kernel
    (:mod:`~ssao_torch.methods.hbao_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).
    """
    if native.wanted() and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, radius, settings, _sampling(settings))  # the horizon form, fused in C
        if vis is not None:
            return vis
    if settings.form == "horizon":
        occlusion = _horizon_occlusion(frame, radius, settings, ops)
    else:
        occlusion = _per_sample_occlusion(frame, radius, settings, ops)
    vis = ops.relu(1.0 - settings.strength * occlusion)  # (B, 1, H, W): occlusion >= 0, so at most 1
    return safe_power(vis, settings.power)
