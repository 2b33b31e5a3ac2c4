"""Slices, steps and horizons: the screen-space sampling that ``"gtao"`` and ``"bitmask"`` share.

Both methods (Jimenez, Wu, Pesce, Jarabo 2016, "Practical Realtime Strategies for Accurate
Indirect Occlusion"; Therrien, Levesque, Gilet 2023, "Screen Space Indirect Lighting with
Visibility Bitmask") write the cosine-weighted hemisphere integral in *slice* coordinates.
A slice is a plane through the point ``p`` that contains the view vector ``v`` (from ``p``
towards the eye); in it a direction is its signed angle ``theta`` from ``v`` (positive towards
the slice direction ``d``, ``d`` perpendicular to ``v``), and with the slices' rotation ``psi``
about ``v``::

    V(p) = 1/pi * int_0^pi dpsi  |pn| int cos(theta - n) |sin theta| visible(theta, psi) dtheta

where ``pn`` is the normal projected into the slice (length ``|pn|``, signed angle ``n`` from
``v``) and ``theta`` runs over the hemisphere ``[n - pi/2, n + pi/2]``. Because the plane
contains the eye, its trace on the screen is a line through the pixel: the depth buffer is
sampled at *steps* along that line, on both sides, within the radius.

This module computes, per slice, everything the two methods share: the slice frame, the
screen direction and search radius, the taps and their weights (falloff, screen edge,
background), the horizon angle of a view-space offset, and the closed-form arc integral.

Departures from XeGTAO (Strugar, McCalla 2021, the structure followed here), with reasons:

* slice rotations are uniform about ``v`` in view space (and the screen direction follows
  from the projection), not uniform in screen space: the integral above assumes the former;
  the two agree at the image centre and differ off axis with a wide field of view;
* each tap reads the view-space positions ``frame.points`` twice: bilinearly (exact on
  smooth surfaces, differentiable in the tap position, but across a depth edge a blend of
  the two surfaces: a fictitious skirt in front of the far one, which darkens the wall
  behind a thin pole) and at the nearest texel (a real surface point, as XeGTAO snaps, but
  off the slice plane, which darkens tilted planes). Where the two are more than half a
  radius apart (a depth edge) the method keeps the one that occludes less, elsewhere the
  bilinear one. In soft mode the snapping and that test are smooth steps;
* a tap beyond the outermost texel centres, or on a background pixel, gets weight 0: it
  never occludes (clamp-to-edge addressing would repeat the border's surface, off the
  slice plane);
* the screen search radius is the world radius projected along the slice direction times
  ``search_scale`` (a point within ``radius`` but nearer to the camera projects further out
  than ``radius * f / z``), clamped to ``max_radius_fraction`` of the image; taps whose
  view-space distance exceeds ``radius`` are then faded out by the falloff.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Iterator

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import interleaved_gradient_noise, pixel_noise
from ..ops import Ops
from ..sampling import get_memory_budget, row_chunks, sample_offsets
from ..vec3 import cross3, dot3
from .common import CommonSettings

__all__ = [
    "QUALITY_PRESETS",
    "HorizonSettings",
    "Slice",
    "SliceTaps",
    "slices",
    "slice_taps",
    "horizon_angle",
    "arc_integral",
    "falloff_weight",
    "check_range",
    "tap_image",
    "step_jitter",
    "view_vectors",
    "over_bands",
    "band_bytes",
    "GRAPH_FACTOR",
    "dot3",
    "occluder_in_ball",
]

#: ``quality`` name -> (slices, steps per side). ``"low"`` to ``"ultra"`` are XeGTAO's
#: presets (XeGTAO.h, Strugar & McCalla 2021), meant for a spatio-temporal denoiser after
#: them; ``"accurate"`` is this library's default, chosen against the references (see the
#: settings classes).
QUALITY_PRESETS: dict[str, tuple[int, int]] = {
    "low": (1, 2),
    "medium": (2, 2),
    "high": (3, 3),
    "ultra": (9, 3),
    "accurate": (8, 8),
}

_GOLDEN = 0.6180339887498949  # R1 sequence step (Roberts 2018), decorrelates step jitter
#: An autograd graph up to this many times the memory budget is kept whole (the fastest
#: backward); a larger one is cut into checkpointed bands (:func:`over_bands`).
GRAPH_FACTOR = 16
_SLICE_FLOATS = 48  # floats per pixel a slice keeps besides its taps (frame, angles, screen)
_TAP_FLOATS = 32  # floats per tap candidate inside slice_taps (offsets, reads, margins, masks)
_EDGE_GAP = 0.5  # radii: candidates further apart straddle a depth edge (0.1: -0.3 dB, 0.25: -0.15 dB on 4 scenes)
_ON_TEXEL = 1e-6  # pixels: a tap exactly on an outermost texel centre is on screen


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_range(name: str, value, lo: float, hi: float, *, lo_open: bool = False) -> None:
    """A float or tensor setting within [lo, hi] (or (lo, hi]); ValueError naming it."""
    if isinstance(value, Tensor):
        values = value.detach().reshape(-1)
        if value.dim() > 0 and value.numel() != 1:
            raise ValueError(f"{name} must be a float or a one-element tensor, got shape {tuple(value.shape)}")
        v = float(values[0])
    elif _is_number(value):
        v = float(value)
    else:
        raise TypeError(f"{name} must be a float or a tensor, got {type(value).__name__}")
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ValueError(f"{name} must be in {bracket}{lo}, {hi}], got {v}")


@dataclass(frozen=True)
class HorizonSettings(CommonSettings):
    """Sampling settings shared by ``"gtao"`` and ``"bitmask"`` (plus :class:`CommonSettings`).

    Each method's class re-declares the fields whose tuned default differs and says where
    its defaults came from.

    Attributes:
        quality: a key of :data:`QUALITY_PRESETS` giving (slices, steps); XeGTAO's
            ``"low"`` 1x2, ``"medium"`` 2x2, ``"high"`` 3x3, ``"ultra"`` 9x3, and
            ``"accurate"`` 8x8 (default: for ``"gtao"`` 8x12 scored 0.1 dB lower, 16x8
            0.1 dB higher on two scenes at twice the cost).
        slices: number of slices (int >= 1), overriding the preset; None = the preset's.
        steps: taps per side of a slice (int >= 1), overriding the preset; None = the preset's.
        falloff: fraction of the radius over which a tap's weight fades linearly from 1 (at
            ``(1 - falloff) * radius``) to 0 (at ``radius``); in [0, 1], 0 = a hard cutoff
            (floats only; a tensor must be > 0). Learnable. Default 0: the reference's rays
            stop at the radius (XeGTAO's 0.615 suits its denoiser; 0.1 scored 0.85 dB lower
            than 0 for ``"gtao"`` on the built-in scenes).
        search_scale: screen search radius in units of the radius projected at the pixel;
            > 0. Default 1 (XeGTAO's choice before its radius multiplier; 1.3 and 1.5 scored
            lower: the taps thin out).
        sample_power: tap distribution exponent: step ``j`` of ``steps`` lies at
            ``((j + jitter) / steps) ** sample_power`` of the search radius; > 0. Learnable.
            Default 1 (XeGTAO's "SampleDistributionPower" is 2; 1.5 scored 0.6 dB lower).
        intensity: visibility = 1 - intensity * estimated occlusion; >= 0, 1 = the physical
            estimate. Learnable.
        max_radius_fraction: largest screen search radius as a fraction of the larger image
            side; > 0. Default 0.5 (a sanity bound; 2.0 changed nothing measurable).
        seed: seed of the per-pixel slice rotation and step jitter (int).
        denoise: as in :class:`CommonSettings`, but default 2 (XeGTAO also follows its
            slices with a spatial denoiser): on the built-in scenes radius 2 lifted the mean
            PSNR of ``"gtao"`` from 24.9 to 25.6 dB and of ``"bitmask"`` from 25.0 to 25.5,
            radius 4 less; on the held-out scenes, checked after the choice, 25.3 to 25.9
            and 24.7 to 25.1 (``python benchmarks/denoise_defaults.py``).

    Soft-mode temperature (``DEFAULT_TEMPERATURE`` 0.02): dimensionless; angles are compared
    in radians, distances in units of ``radius``, screen margins in units of the screen
    search radius, texel snapping in pixels, the background mask as a fraction.
    """

    quality: str = "accurate"
    slices: int | None = None
    steps: int | None = None
    falloff: float | Tensor = 0.0
    search_scale: float = 1.0
    sample_power: float | Tensor = 1.0
    intensity: float | Tensor = 1.0
    max_radius_fraction: float = 0.5
    seed: int = 0
    denoise: int = 2

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.quality not in QUALITY_PRESETS:
            raise ValueError(f"quality must be one of {tuple(QUALITY_PRESETS)}, got {self.quality!r}")
        for name in ("slices", "steps", "seed"):
            value = getattr(self, name)
            if value is None and name != "seed":
                continue
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"{name} must be an int, got {type(value).__name__}")
            if name != "seed" and value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        check_range("falloff", self.falloff, 0.0, 1.0, lo_open=isinstance(self.falloff, Tensor))
        check_range("search_scale", self.search_scale, 0.0, math.inf, lo_open=True)
        check_range("sample_power", self.sample_power, 0.0, math.inf, lo_open=True)
        check_range("intensity", self.intensity, 0.0, math.inf)
        check_range("max_radius_fraction", self.max_radius_fraction, 0.0, math.inf, lo_open=True)

    @property
    def slice_count(self) -> int:
        """Slices used: ``slices`` or the preset's."""
        return self.slices if self.slices is not None else QUALITY_PRESETS[self.quality][0]

    @property
    def step_count(self) -> int:
        """Taps per side used: ``steps`` or the preset's."""
        return self.steps if self.steps is not None else QUALITY_PRESETS[self.quality][1]


@dataclass(frozen=True)
class Slice:
    """One slice at every pixel of a band of rows (tensors ``(B, ., h, W)``, view space).

    Attributes:
        rows: ``(start, stop)``: the band of output rows, ``h = stop - start``.
        points: ``(B, 3, h, W)`` the band's view-space positions.
        view: ``(B, 3, H, W)`` unit vector ``v`` from the point towards the eye.
        direction: ``(B, 3, H, W)`` unit slice direction ``d``, perpendicular to ``v``.
        screen: ``(B, H, W, 2)`` unit screen direction (pixels) in which ``d`` projects.
        radius_px: ``(B, 1, H, W)`` screen search radius in pixels along ``screen``.
        normal_angle: ``(B, 1, H, W)`` signed angle ``n`` (radians) from ``v`` to the
            projected normal, in (-pi/2, pi/2).
        normal_length: ``(B, 1, H, W)`` length ``|pn|`` of the projected normal, in [0, 1].
    """

    rows: tuple[int, int]
    points: Tensor
    view: Tensor
    direction: Tensor
    screen: Tensor
    radius_px: Tensor
    normal_angle: Tensor
    normal_length: Tensor


def _unit(x: Tensor) -> Tensor:
    """``x / |x|`` over dimension ``-3`` (``(..., 3, H, W)``)."""
    return x * torch.rsqrt(dot3(x, x).clamp_min(1e-30)).unsqueeze(-3)


def view_vectors(points: Tensor, orthographic: bool) -> Tensor:
    """``(B, 3, H, W)`` unit vectors from each of ``points`` towards the eye (``-z`` orthographic)."""
    if orthographic:
        v = torch.zeros_like(points)
        v[:, 2] = -1.0
        return v
    return _unit(-points)


def _screen_jacobian(points: Tensor, direction: Tensor, K: Tensor, orthographic: bool) -> Tensor:
    """Pixels moved per scene unit of motion along ``direction`` at ``points``.

    Args:
        points, direction: ``(B, 3, H, W)``; K: ``(B, 3, 3)``.

    Returns:
        ``(B, 2, H, W)`` screen velocity ``(du, dv)`` of the projection ``u = K X / Z``.
    """
    fx, skew, fy = (K[:, 0, 0], K[:, 0, 1], K[:, 1, 1])
    fx, skew, fy = (t.view(-1, 1, 1, 1) for t in (fx, skew, fy))
    dx, dy, dz = direction[:, 0:1], direction[:, 1:2], direction[:, 2:3]
    if orthographic:
        return torch.cat((fx * dx + skew * dy, fy * dy), dim=1)
    x, y, z = points[:, 0:1], points[:, 1:2], points[:, 2:3]
    gx = (dx * z - x * dz) / (z * z)  # d(X/Z)
    gy = (dy * z - y * dz) / (z * z)  # d(Y/Z)
    return torch.cat((fx * gx + skew * gy, fy * gy), dim=1)


def slices(frame: Frame, radius: Tensor, settings: HorizonSettings, ops: Ops,
           rows: tuple[int, int] | None = None) -> Iterator[tuple[int, Slice]]:
    """The ``settings.slice_count`` slices of every pixel of a band, one at a time (memory: one slice).

    Slice ``s`` of ``S`` is rotated by ``psi = pi (s + xi) / S`` about ``v`` from a per-pixel
    frame, with ``xi`` the pixel's interleaved gradient noise (Jimenez 2014) for ``seed``: the
    slices are stratified over the half turn (a slice covers both sides).

    Args:
        frame: the views; radius: ``(B,)`` world radius; ops: the operator set.
        rows: ``(start, stop)`` output rows (one of :func:`over_bands`' bands); None = all.
            The noise is that of the whole image, so bands give the image's own values.

    Yields:
        ``(s, Slice)`` with tensors ``(B, ., stop - start, W)``.
    """
    b, _, h, w = frame.shape
    r0, r1 = (0, h) if rows is None else rows
    dtype, device = frame.depth.dtype, frame.depth.device
    points = frame.points[:, :, r0:r1]  # (B, 3, h', W)
    view = view_vectors(points, frame.orthographic)  # (B, 3, h', W)
    # A frame (t1, t2) perpendicular to v: t1 is the x axis made perpendicular (v is never
    # parallel to x for a point in front of a camera with a finite field of view).
    vx = view[:, 0:1]  # (B, 1, h', W): x_axis . v
    t1 = _unit(torch.cat((1.0 - vx * vx, -vx * view[:, 1:]), dim=1))  # (B, 3, h', W): x_axis - (x_axis . v) v
    t2 = cross3(view, t1)  # (B, 3, h', W)
    xi = interleaved_gradient_noise(h, w, seed=settings.seed, dtype=dtype, device=device, rows=(r0, r1))  # (1, h', W)
    radius = radius.view(-1, 1, 1, 1)
    max_px = settings.max_radius_fraction * max(h, w)
    normal = frame.normals[:, :, r0:r1]  # (B, 3, h', W)
    count = settings.slice_count
    for s in range(count):
        psi = (s + xi.unsqueeze(0)) * (math.pi / count)  # (1, 1, h', W)
        d = torch.cos(psi) * t1 + torch.sin(psi) * t2  # (B, 3, h', W)
        velocity = _screen_jacobian(points, d, frame.K, frame.orthographic)  # (B, 2, h', W)
        # (sqrt of the components: norm(dim=1) of a 2-channel tensor was 60 ms at 512 x 400)
        gu, gv = velocity[:, 0:1], velocity[:, 1:2]
        speed = torch.sqrt(gu * gu + gv * gv).clamp_min(1e-12)  # (B, 1, h', W) px per unit
        wanted_px = settings.search_scale * radius * speed  # (B, 1, h', W)
        # min(wanted, max_px) = max_px - relu(max_px - wanted): smooth in soft mode.
        radius_px = max_px - ops.relu(max_px - wanted_px, scale=max_px)
        axis = cross3(d, view)  # (B, 3, h', W) unit: d is perpendicular to v
        projected = normal - dot3(normal, axis).unsqueeze(1) * axis  # (B, 3, h', W)
        # pn . v = N . v > 0 for a normal facing the camera, so n lies in (-pi/2, pi/2).
        n = torch.atan2(dot3(projected, d), dot3(projected, view)).unsqueeze(1)  # (B, 1, h', W)
        length = torch.sqrt(dot3(projected, projected).clamp_min(1e-30)).unsqueeze(1)  # (B, 1, h', W)
        yield s, Slice(rows=(r0, r1), points=points, view=view, direction=d,
                       screen=(velocity / speed).permute(0, 2, 3, 1), radius_px=radius_px, normal_angle=n,
                       normal_length=length)


def band_bytes(frame: Frame, settings: HorizonSettings, per_pixel: int = 3, graph: bool = False) -> int:
    """Estimated bytes per output row of one band: a slice and all its taps (forward), or
    every slice's (``graph``: what autograd keeps for the backward pass).

    Args:
        frame: the views; settings: the sampling; per_pixel: as :func:`slice_taps`'.
    """
    b, _, _, w = frame.shape
    floats = _SLICE_FLOATS + 2 * 2 * settings.step_count * (_TAP_FLOATS + per_pixel)
    if graph:
        floats *= settings.slice_count
    return b * w * floats * frame.depth.element_size()


def over_bands(frame: Frame, radius: Tensor, settings: HorizonSettings, ops: Ops, band, per_pixel: int = 3):
    """Run ``band(rows)`` over bands of output rows sized to the memory budget and join them.

    The bands' results are those of the whole image (every band reads the whole frame), so
    this changes memory, not values. When autograd records the call and the whole image's
    graph would exceed :data:`GRAPH_FACTOR` times the budget
    (:func:`~ssao_torch.sampling.get_memory_budget`; 4 GiB at the default), bands whose
    graph fits the budget are each checkpointed (``torch.utils.checkpoint``): their
    intermediates are recomputed during the backward pass instead of kept, so backward memory grows with the budget, not with the
    image, for about one more forward pass of time. Measured with
    ``python -m benchmarks.probe --method gtao --height 192 --width 256 --backward
    --memory-budget MIB`` (soft forward + backward, peak resident memory, torch included):
    3204 MiB with the whole graph kept (MIB = 1048576), 747 MiB with checkpointed bands at
    64, 781 at 16 (the rest is the frame and allocator noise of about 20 %). Checkpointing
    every graph over the default 256 MiB raised soft forward + backward from about 2.9 to
    4.7 times the soft forward (``ssao-torch bench``, row 6), hence the factor: a graph of
    a few GiB is kept whole, a larger one is bounded.

    Args:
        frame, radius, settings, ops: the method's (read to see whether autograd records);
        per_pixel: as :func:`slice_taps`'.
        band: ``rows -> Tensor`` or a tuple of tensors, each ``(B, C, stop - start, W)``.

    Returns:
        ``band``'s results for all rows, joined along the rows: ``(B, C, H, W)`` each.
    """
    h = frame.shape[2]
    inputs = (frame.points, frame.normals, frame.K, radius, ops.temperature, *vars(settings).values())
    recorded = torch.is_grad_enabled() and any(isinstance(t, Tensor) and t.requires_grad for t in inputs)
    graph_rows = band_bytes(frame, settings, per_pixel, graph=True)
    budget = get_memory_budget()
    if recorded and graph_rows * h > GRAPH_FACTOR * budget:
        chunks = row_chunks(h, graph_rows, budget)
        parts = [torch.utils.checkpoint.checkpoint(band, rows, use_reentrant=False) for rows in chunks]
    else:
        chunks = row_chunks(h, band_bytes(frame, settings, per_pixel), budget)
        parts = [band(rows) for rows in chunks]
    if isinstance(parts[0], Tensor):
        return torch.cat(parts, dim=2)
    return tuple(torch.cat(p, dim=2) for p in zip(*parts))


@dataclass(frozen=True)
class SliceTaps:
    """A chunk of taps of one slice: ``T = 2 k`` taps, the ``k`` steps on the positive side
    (towards ``d``) first, then the same steps on the negative side; each tap has two
    candidates (index 0: bilinear; 1: the nearest texel across a depth edge, the bilinear
    tap again elsewhere). A method takes, per tap, the candidate that occludes less: across
    a depth edge the bilinear one is a fictitious blend of the two surfaces, in front of the
    far one, while on a smooth surface the bilinear one is exact and the nearest one (off
    the slice plane) errs towards occlusion.

    ``H`` below is the height of the slice's band of rows.

    Attributes:
        delta: ``(2, B, T, 3, H, W)`` view-space offset from the point to each tap's surface.
        weight: ``(2, B, T, H, W)`` in [0, 1]: on screen, on a foreground pixel (no falloff).
    """

    delta: Tensor
    weight: Tensor

    @property
    def half(self) -> int:
        """``k``: taps per side in this chunk."""
        return self.delta.shape[2] // 2

    @property
    def side(self) -> Tensor:
        """``(1, T, 1, 1)``: +1 for the first ``k`` taps, -1 for the others."""
        k = self.half
        return torch.cat((torch.ones(k), -torch.ones(k))).to(self.delta).view(1, 2 * k, 1, 1)


def _step_fractions(settings: HorizonSettings, s: int, steps: range, jitter: Tensor) -> Tensor:
    """``(1, k, H, W)`` stratified tap positions ``(j + frac(jitter + R1(j, s))) / steps`` in (0, 1)."""
    count = settings.step_count
    j = torch.tensor(list(steps), dtype=jitter.dtype, device=jitter.device).view(1, -1, 1, 1)
    offset = torch.frac(jitter.unsqueeze(0) + _GOLDEN * (s + count * j))  # (1, k, H, W)
    return (j + offset) / count


def slice_taps(frame: Frame, sl: Slice, s: int, radius: Tensor, settings: HorizonSettings, ops: Ops,
               image: Tensor, jitter: Tensor, per_pixel: int = 3) -> Iterator[SliceTaps]:
    """The taps of slice ``s`` along its screen line, for the slice's band of rows, in
    chunks of steps that fit the memory budget.

    Step ``j`` lies ``((j + jitter_j) / steps) ** sample_power * radius_px`` pixels from the
    pixel on both sides (bilinear taps below a pixel still see the neighbouring texels).
    Taps read the whole image, whatever the band.

    Args:
        frame: the views; sl: the slice (its ``rows`` are the band); s: its index;
        radius: ``(B,)`` world radius; settings, ops: as the method's.
        image: ``(B, 4, H, W)`` positions and the foreground mask (:func:`tap_image`).
        jitter: ``(1, h, W)`` per-pixel step jitter in [0, 1) of the band's rows
            (:func:`step_jitter` with the slice's ``rows``).
        per_pixel: how many tensors of a tap's size the caller keeps per tap (chunk sizing).

    Yields:
        :class:`SliceTaps` chunks covering every step, tensors over the band's rows.
    """
    b, _, h, w = frame.shape
    r0, r1 = sl.rows
    count = settings.step_count
    radius = radius.view(-1, 1, 1, 1, 1)
    per_step = 2 * 2 * b * (r1 - r0) * w * (_TAP_FLOATS + per_pixel) * image.element_size()
    chunk = max(1, get_memory_budget() // per_step)
    u = torch.arange(w, dtype=image.dtype, device=image.device).view(1, 1, 1, w)
    v = torch.arange(r0, r1, dtype=image.dtype, device=image.device).view(1, 1, r1 - r0, 1)
    for start in range(0, count, chunk):
        steps = range(start, min(count, start + chunk))
        frac = _step_fractions(settings, s, steps, jitter)  # (1, k, h', W)
        dist_px = frac ** settings.sample_power * sl.radius_px  # (B, k, h', W)
        dist_px = torch.cat((dist_px, -dist_px), dim=1)  # (B, T, h', W) signed
        offsets = dist_px.unsqueeze(-1) * sl.screen.unsqueeze(1)  # (B, T, h', W, 2)
        t = offsets.shape[1]
        # Two candidates per tap: bilinear (exact on smooth surfaces, but a blend of two
        # surfaces across a depth edge) and the nearest texel (always a real surface
        # point, but off the slice's plane). Both are read in one lookup.
        # Snapping: floor + [frac > 1/2]; in soft mode a smooth step of the fraction (in
        # pixels), rescaled to go exactly from 0 to 1 so that it is continuous at integers.
        whole = torch.floor(offsets)
        ends = ops.step(torch.tensor([-0.5, 0.5], dtype=offsets.dtype, device=offsets.device))
        nearest = whole + (ops.step(offsets - whole - 0.5) - ends[0]) / (ends[1] - ends[0])
        offsets = torch.stack((offsets, nearest))  # (2, B, T, H, W, 2)
        offsets2 = offsets.transpose(0, 1).reshape(b, 2 * t, r1 - r0, w, 2)
        taps = sample_offsets(image, offsets2, rows=(r0, r1))  # (B, 2T, 4, h', W)
        taps = taps.view(b, 2, t, 4, r1 - r0, w).transpose(0, 1)  # (2, B, T, 4, h', W)
        # Distance (pixels) inside the rectangle of texel centres [0, W - 1] x [0, H - 1]:
        # beyond it the clamped lookup reads a point off the slice's plane.
        tu, tv = u + offsets[..., 0], v + offsets[..., 1]  # (2, B, T, H, W)
        margins = torch.stack((tu, w - 1 - tu, tv, h - 1 - tv)) + _ON_TEXEL  # (4, 2, B, T, H, W)
        on_screen = ops.step(ops.minimum(margins, dim=0, scale=sl.radius_px), scale=sl.radius_px)  # (2, B, T, H, W)
        # The nearest candidate counts only across a depth edge (the candidates further apart
        # than EDGE_GAP radii) and when its texel is not the pixel itself (under half a pixel
        # away: the centre texel tells nothing); elsewhere both candidates are the bilinear one.
        away = ops.step((nearest * nearest).sum(dim=-1) - 0.25).unsqueeze(2)  # (B, T, 1, H, W)
        apart = taps[1, :, :, :3] - taps[0, :, :, :3]  # (B, T, 3, H, W)
        gap2 = dot3(apart, apart).unsqueeze(2)  # (B, T, 1, H, W)
        gap = torch.sqrt(gap2 + (1e-12 * radius) ** 2)  # no infinite slope at gap 0
        use = away * ops.step(gap - _EDGE_GAP * radius, scale=radius)  # (B, T, 1, H, W)
        taps = torch.stack((taps[0], taps[0] + use * (taps[1] - taps[0])))
        on_screen = torch.stack((on_screen[0], on_screen[0] + use[:, :, 0] * (on_screen[1] - on_screen[0])))
        foreground = ops.step(taps[:, :, :, 3] - 0.5)  # (2, B, T, H, W)
        delta = taps[:, :, :, :3] - sl.points.unsqueeze(1)  # (2, B, T, 3, h', W)
        # A tap clamped back onto the pixel itself (at the border, or rounded to it) has
        # delta = 0, where norms and angles have no derivative: it is moved behind the
        # point, beyond the radius, without a gradient (it cannot occlude anyway).
        degenerate = dot3(delta, delta).unsqueeze(3) <= (1e-9 * radius) ** 2  # (2, B, T, 1, H, W)
        behind = -2.0 * radius * sl.view.unsqueeze(1)  # (B, 1, 3, H, W)
        delta = torch.where(degenerate, behind, delta)
        yield SliceTaps(delta=delta, weight=on_screen * foreground)


def _smooth_min(a: Tensor, b: Tensor, ops: Ops, scale: Tensor) -> Tensor:
    """``min(a, b) = a - relu(a - b)``: smooth in soft mode (``scale`` in scene units)."""
    return a - ops.relu(a - b, scale=scale)


def occluder_in_ball(frame: Frame, sl: Slice, delta: Tensor, radius: Tensor, ops: Ops,
                     thickness: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """The part inside the ball of ``radius`` of each tap's occluder: the segment from the
    tap's surface point along its own eye ray, ``thickness`` deep in view-space z (the solid
    a depth buffer with that thickness describes), or unbounded (``thickness=None``, the
    infinite-thickness height field's solid).

    With the segment ``surface + t ray``, ``t`` in ``[0, length]``, and ``entry, exit =
    -along -+ root`` where it crosses the sphere, the part inside is ``t`` in ``[max(0, entry),
    min(length, exit)]``; the nearest point to the pixel's point is at ``t = clamp(-along,
    0, length)``. Minima and maxima are smooth in soft mode.

    Args:
        frame: the views; sl: the slice (its band's points); delta: ``(2, B, T, 3, H, W)``
            offsets from the point to the taps' surfaces; radius: ``(B,)``; ops: the set.
        thickness: ``(B, 1, 1, 1)`` scene units of view-space z, or None (unbounded).

    Returns:
        ``front, back``: ``(2, B, T, 3, H, W)`` offsets from the point to the first and last
        points inside the ball (outside it, both near the nearest point), and ``near``:
        ``(2, B, T, H, W)`` the distance from the point to the segment (``>= radius``: the
        occluder misses the ball).
    """
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    point = sl.points.unsqueeze(1) + delta  # (2, B, T, 3, H, W): the tap's surface point
    if frame.orthographic:
        ray = torch.zeros_like(point)
        ray[..., 2, :, :] = 1.0
        length = None if thickness is None else thickness.expand_as(point[..., 2, :, :])  # (2, B, T, H, W)
    else:
        norm2 = dot3(point, point)  # (2, B, T, H, W), > 0: points lie in front of the camera
        ray = point * torch.rsqrt(norm2).unsqueeze(-3)  # (2, B, T, 3, H, W)
        length = None if thickness is None else thickness * torch.sqrt(norm2) / point[..., 2, :, :]
    along = dot3(delta, ray)  # (2, B, T, H, W)
    dist2 = dot3(delta, delta)  # (2, B, T, H, W)
    disc = ops.relu(along * along - dist2 + r * r, scale=r * r)
    root = torch.sqrt(disc.clamp_min(1e-30))  # (2, B, T, H, W)
    end_t = ops.relu(root - along, scale=r)  # the exit, >= 0
    near_t = ops.relu(-along, scale=r)
    if length is not None:
        end_t = _smooth_min(length, end_t, ops, r)  # min(length, exit)
        near_t = _smooth_min(length, near_t, ops, r)
    begin_t = _smooth_min(end_t, ops.relu(-along - root, scale=r), ops, r)  # max(0, entry), <= end
    front = delta + begin_t.unsqueeze(-3) * ray  # (2, B, T, 3, H, W)
    back = delta + end_t.unsqueeze(-3) * ray  # (2, B, T, 3, H, W)
    near = torch.sqrt((dist2 + near_t * (2.0 * along + near_t)).clamp_min(1e-30))  # (2, B, T, H, W)
    return front, back, near


def tap_image(frame: Frame) -> Tensor:
    """``(B, 4, H, W)``: the positions and the foreground mask, sampled together."""
    return torch.cat((frame.points, frame.valid.to(frame.points.dtype)), dim=1)


def step_jitter(frame: Frame, settings: HorizonSettings, rows: tuple[int, int] | None = None) -> Tensor:
    """``(1, H, W)`` white per-pixel noise in [0, 1) for the step jitter (``seed``); with
    ``rows = (start, stop)`` those rows only, ``(1, stop - start, W)``."""
    _, _, h, w = frame.shape
    return pixel_noise(h, w, seed=settings.seed, dtype=frame.depth.dtype, device=frame.depth.device, rows=rows)


def horizon_angle(delta: Tensor, sl: Slice, side: Tensor) -> Tensor:
    """Signed angle (radians) from ``v`` of view-space offsets on a given side of the slice.

    The angle is ``side * atan2(|delta . d|, delta . v)``: a tap belongs to the side it was
    taken on, so that the angle is continuous (no branch cut at ``-v``) even for a tap off
    the slice plane or clamped at the screen's border.

    Args:
        delta: ``(..., B, T, 3, H, W)`` offsets (their component off the slice plane is
            ignored); side: ``(1, T, 1, 1)`` +1 or -1 per tap (:attr:`SliceTaps.side`).

    Returns:
        ``(..., B, T, H, W)`` in [-pi, pi].
    """
    along_d = dot3(delta, sl.direction.unsqueeze(1))  # (..., B, T, H, W)
    along_v = dot3(delta, sl.view.unsqueeze(1))  # (..., B, T, H, W)
    return side * torch.atan2(along_d.abs(), along_v)


def falloff_weight(distance: Tensor, radius: Tensor, settings: HorizonSettings, ops: Ops) -> Tensor:
    """Weight of a tap at view-space ``distance``: 1 within ``(1 - falloff) radius``, linear to
    0 at ``radius`` (XeGTAO's "EffectFalloffRange"), a step at ``radius`` for falloff 0.

    Args:
        distance: ``(..., B, T, H, W)`` scene units; radius: ``(B,)``.

    Returns:
        ``(..., B, T, H, W)`` in [0, 1] (soft mode: smooth, about it).
    """
    inside = 1.0 - distance / radius.view(-1, 1, 1, 1)  # (..., B, T, H, W): 1 at the point, 0 at radius
    f = settings.falloff
    if not isinstance(f, Tensor) and float(f) == 0.0:
        return ops.step(inside)
    return ops.clamp(inside, 0.0, f) / f


def arc_integral(h: Tensor, n: Tensor) -> Tensor:
    """``int_0^h cos(theta - n) |sin theta| dtheta`` for ``h >= 0``, and the same integral
    from ``h`` to 0 for ``h <= 0`` (Jimenez et al. 2016, eq. 10): ``(cos n + 2 h sin n -
    cos(2 h - n)) / 4``. Both halves of an open hemisphere sum to 1 at ``n = 0``.

    Args:
        h, n: broadcastable tensors of angles in radians.
    """
    return (torch.cos(n) + 2.0 * h * torch.sin(n) - torch.cos(2.0 * h - n)) * 0.25
